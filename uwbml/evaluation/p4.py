"""P4 end to end: self-labelling, the self-trained classifier, NLOS mitigation (issue 4).

For one measurement database (:mod:`uwbml.evaluation.p4_data`) and each anchor
count N, :func:`run_p4` reproduces P4's pipeline on three independent scenes of
the 9 x 20 m area (fresh NLOS assignments and database draws each):

1. *development* scene (Q = 30 % and 50 %), with ground truth: the KDE bandwidth
   is chosen there (:func:`uwbml.labeling.choose_bandwidth`) and frozen;
2. *training* scene (Q = 0, 30 %, 50 %): all-subset residuals, KDE labels
   (P4 TABLE II from these), then a random forest on the six P4 CIR features of
   the self-labelled measurements of Q = 30 % and 50 % -- never on ground truth --
   with hyper-parameters by stratified 4-fold CV; its accuracy is measured on the
   ambiguous measurements of this scene (P4's protocol) and on
3. a *held-out* scene drawn from the other half of the database (whole recording
   groups on each side), where the localization methods are compared (P4 TABLE III
   layout) beside the position error bound of the LOS anchors.

Beyond P4 (method names of ours): ``selftrain`` -- one self-training round in which the
forest's confident predictions (probability >= 0.8 either way) on the ambiguous
measurements join the self-labels (P4 sec. VI's future work); ``p4_selftrain`` -- P4
Algorithm 1 driven by that forest; ``selftrain_rfreg`` -- a random-forest regressor of
the NLOS range error, trained on self-supervised targets (the residual of each
self-labelled NLOS anchor against the LOS-only position of its epoch), subtracts the
predicted error from NLOS-classified ranges, which then enter one weighted
localization with every anchor.  ``cir_resid`` / ``p4_cir_resid`` -- the forest fed the CIR features *and* two
constant-cost range features of the epoch (the all-anchor residual of the range and
that residual minus the epoch's median), trained on the same self-labels.
``cir_resid_rfreg`` -- that forest's NLOS decisions corrected by a regressor fed the
same features (CIR + residual), then one weighted localization with every anchor.
``*_oracle`` rows use the true conditions (an upper
reference, not a method).

Everything stochastic is seeded from ``seed``; the tables carry P4's numbers in
adjacent fields.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..labeling import LABEL_AMBIGUOUS, LABEL_NLOS, choose_bandwidth, kde_labels, labelling_scores
from ..localization import position_error_bound, subset_residuals
from ..metrics import error_stats
from ..mitigation.nlos import chen_weighted, los_only, no_mitigation, p4_mitigation
from ..rng import as_generator
from .p4_data import MeasurementDatabase, p4_anchors, p4_grid, sample_links
from .reference import P4_TABLE_II, P4_TABLE_III

__all__ = ["run_p4", "p4_markdown", "p4_figures", "train_classifier", "QS", "NS"]

NS = (5, 6, 7, 8, 9)
QS = (0.0, 0.3, 0.5)


def train_classifier(x: np.ndarray, y: np.ndarray, *, seed: int = 0, quick: bool = False):
    """Random forest on (self-)labelled CIR features, hyper-parameters by stratified 4-fold CV.

    Grid: ``max_depth`` in {None, 12} x ``min_samples_leaf`` in {1, 5} (100 trees;
    quick: 60 trees, ``min_samples_leaf`` only), scored by balanced accuracy.
    """
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.model_selection import GridSearchCV, StratifiedKFold

    grid = {"min_samples_leaf": [1, 5]} if quick else {"max_depth": [None, 12], "min_samples_leaf": [1, 5]}
    rf = RandomForestClassifier(n_estimators=60 if quick else 100, random_state=seed, n_jobs=1)
    search = GridSearchCV(rf, grid, cv=StratifiedKFold(4, shuffle=True, random_state=seed),
                          scoring="balanced_accuracy", n_jobs=1)
    search.fit(x, y)
    return search.best_estimator_, {"best_params": search.best_params_, "cv_balanced_accuracy": float(search.best_score_)}


#: pseudo-label confidence of the self-training round (ours, P4 sec. VI "future work")
SELF_TRAIN_CONFIDENCE = 0.8


def self_train(clf, x_lab: np.ndarray, y_lab: np.ndarray, x_amb: np.ndarray, *, seed: int = 0,
               confidence: float = SELF_TRAIN_CONFIDENCE):
    """One self-training round: the classifier's confident predictions on the ambiguous
    measurements join the self-labelled set and the forest is refitted with the same
    hyper-parameters.  Returns ``(classifier, info)``."""
    from sklearn.base import clone

    if len(x_amb) == 0:
        return clf, {"added": 0}
    proba = clf.predict_proba(x_amb)[:, list(clf.classes_).index(True)]
    sure = (proba >= confidence) | (proba <= 1.0 - confidence)
    x = np.concatenate([x_lab, x_amb[sure]])
    y = np.concatenate([y_lab, proba[sure] >= 0.5])
    new = clone(clf).set_params(random_state=seed).fit(x, y)
    return new, {"added": int(sure.sum()), "of": int(len(x_amb)), "added_nlos_share": float(np.mean(proba[sure] >= 0.5)) if sure.any() else None}


def nlos_error_targets(anchors: np.ndarray, ranges: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Self-supervised NLOS range-error targets (ours): in epochs whose self-labels leave at
    least D+1 LOS anchors, the residual ``d_i - ||a_i - x_LOS||`` of every anchor labelled
    NLOS against the LOS-only position.  Returns ``(mask (E, N), target_m (E, N))``."""
    from ..localization import localize

    d = anchors.shape[1]
    los = labels == 0
    nl = labels == 1
    sol = localize(anchors, ranges, mask=los)
    ok = (sol.status == "ok") & (los.sum(axis=1) >= d + 1)
    dist = np.linalg.norm(anchors[None, :, :] - sol.position[:, None, :], axis=2)
    target = ranges - dist
    return nl & ok[:, None] & np.isfinite(target), target


def rf_regressor(x: np.ndarray, y: np.ndarray, *, seed: int = 0, quick: bool = False):
    """Random-forest regressor of the NLOS range error from the CIR features (ours)."""
    from sklearn.ensemble import RandomForestRegressor

    return RandomForestRegressor(n_estimators=60 if quick else 100, min_samples_leaf=5, random_state=seed, n_jobs=1).fit(x, y)


def corrected_localization(anchors, ranges, nlos, error_pred, *, nlos_std_m: float, los_std_m: float):
    """Ours: subtract the regressor's NLOS error from the NLOS-classified ranges and locate
    with every anchor, NLOS ranges weighted by the regressor's residual spread."""
    from ..localization import localize

    corrected = np.where(nlos, ranges - error_pred, ranges)
    std = np.where(nlos, nlos_std_m, los_std_m)
    sol = localize(anchors, corrected, range_std_m=std)
    return sol.position, sol.status


def residual_features(anchors: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    """Constant-cost range features of every anchor-tag range (ours): the residual of the
    all-anchor position (eq. 6 with every anchor) and that residual minus the epoch's
    median residual.  Shape ``(E, N, 2)``; NaN where the epoch cannot be located."""
    from ..localization import localize

    r = localize(anchors, ranges).residuals
    return np.stack([r, r - np.nanmedian(r, axis=1, keepdims=True)], axis=2)


def _acc(pred: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    pred, truth = np.asarray(pred, bool), np.asarray(truth, bool)
    los = float(np.mean(~pred[~truth])) * 100 if (~truth).any() else float("nan")
    nl = float(np.mean(pred[truth])) * 100 if truth.any() else float("nan")
    return {"acc_los": los, "acc_nlos": nl, "acc_balanced": float(np.nanmean([los, nl])), "n": int(truth.size)}


def _stats(err: np.ndarray) -> dict[str, float]:
    return error_stats(err, ("mean_m", "std_m", "p95_m", "n", "failed"))


def _p4_anchor_count(job: dict[str, Any], unit) -> dict[str, Any]:
    """Steps 1-3 of :func:`run_p4` for one anchor count ``n`` on its drawn scenes
    (``unit = (n, dev_scenes, train_scenes, held_scenes)``): everything else is seeded by
    ``seed`` and ``n``, so the anchor counts are independent units."""
    n, dev_scenes, train_scenes, held_scenes = unit
    db_train, db_test, grid, sigma = job["db_train"], job["db_test"], job["grid"], job["sigma"]
    qs, seed, quick = job["qs"], job["seed"], job["quick"]
    labelling, rf_rows, loc_rows = [], [], []
    anchors = p4_anchors(n)
    # 1. development scene -> h
    dev = []
    for s in dev_scenes:
        dev.append((subset_residuals(anchors, s["ranges_m"]).anchor_residual, s["nlos"]))
    choice = choose_bandwidth(dev)
    h = choice.h
    bandwidth = {"h": h, "score": choice.score,
                 "curve": [{"h": t["h"], "score": t["score"],
                            "acc_balanced": [p["acc_balanced"] for p in t["per_set"]],
                            "classified_pct": [p["classified_pct"] for p in t["per_set"]]} for t in choice.table]}
    # 2. training scene: labels (TABLE II) and the self-labelled training set
    xs, ys, amb_x, amb_t, reg_x, reg_y, xr, amb_xr, reg_xr = [], [], [], [], [], [], [], [], []
    protocol = []  # (q, sample, ambiguous-epoch mask, features with residuals) of P4's test set
    for q, s in zip(qs, train_scenes, strict=True):
        an = subset_residuals(anchors, s["ranges_m"])
        labels, _ = kde_labels(an.anchor_residual, h)
        sc = labelling_scores(labels, s["nlos"])
        ref = P4_TABLE_II.get((n, int(round(q * 100))))
        labelling.append({"N": n, "Q": q, **sc, "h": h,
                          **({"p4_acc_los": ref[0], "p4_acc_nlos": ref[1], "p4_acc_balanced": ref[2],
                              "p4_classified_pct": ref[3]} if ref else {})})
        if q == 0.0:
            continue
        feats = db_train.features[s["db_index"]]
        featr = np.concatenate([feats, residual_features(anchors, s["ranges_m"])], axis=2)
        tmask, target = nlos_error_targets(anchors, s["ranges_m"], labels)
        reg_x.append(feats[tmask])
        reg_xr.append(featr[tmask])
        reg_y.append(target[tmask])
        done = labels != LABEL_AMBIGUOUS
        protocol.append((q, s, ~done.all(axis=1), featr))
        xs.append(feats[done])
        xr.append(featr[done])
        ys.append(labels[done] == LABEL_NLOS)
        amb_x.append(feats[~done])
        amb_xr.append(featr[~done])
        amb_t.append(s["nlos"][~done])
    x, y = np.concatenate(xs), np.concatenate(ys)
    if y.all() or not y.any():
        raise RuntimeError(f"N={n}: the self-labelled training set has one class only ({y.size} rows)")
    clf, info = train_classifier(x, y, seed=seed + n, quick=quick)
    rf_info = {**info, "n_train": int(y.size), "nlos_share": float(y.mean())}
    ax, at = np.concatenate(amb_x), np.concatenate(amb_t)
    rf_rows.append({"N": n, "eval": "ambiguous", "model": "p4", **_acc(clf.predict(ax), at)})
    clf2, st_info = self_train(clf, x, y, ax, seed=seed + 100 + n)
    rf_info["self_training"] = st_info
    rf_rows.append({"N": n, "eval": "ambiguous", "model": "selftrain", **_acc(clf2.predict(ax), at)})
    x3 = np.nan_to_num(np.concatenate(xr))
    clf3, info3 = train_classifier(x3, y, seed=seed + 300 + n, quick=quick)
    rf_info["cir_resid"] = info3
    rf_rows.append({"N": n, "eval": "ambiguous", "model": "cir_resid",
                    **_acc(clf3.predict(np.nan_to_num(np.concatenate(amb_xr))), at)})
    for q, s, amb, featr in protocol:  # P4's protocol: localization on the ambiguous epochs
        if not amb.any():
            continue
        rng_a, nl_a, fa = s["ranges_m"][amb], s["nlos"][amb], featr[amb]
        p1 = clf.predict(fa[..., :x.shape[1]].reshape(-1, x.shape[1])).reshape(nl_a.shape).astype(bool)
        p3 = clf3.predict(np.nan_to_num(fa.reshape(-1, fa.shape[2]))).reshape(nl_a.shape).astype(bool)
        ref = P4_TABLE_III.get((n, int(round(q * 100))), {})
        peb = position_error_bound(anchors, grid[amb], sigma, mask=~nl_a)
        for name, pos in (("none", no_mitigation(anchors, rng_a)[0]), ("p4", p4_mitigation(anchors, rng_a, p1)[0]),
                          ("p4_cir_resid", p4_mitigation(anchors, rng_a, p3)[0])):
            row = {"N": n, "Q": q, "method": name, "eval": "p4_protocol",
                   **_stats(np.linalg.norm(pos - grid[amb], axis=1)), "peb_m": float(np.mean(peb[np.isfinite(peb)]))}
            if name in ref:
                row["p4_mean_m"], row["p4_std_m"] = ref[name]
            loc_rows.append(row)
    rx, ry = np.concatenate(reg_x), np.concatenate(reg_y)
    reg = rf_regressor(rx, ry, seed=seed + 200 + n, quick=quick) if len(ry) >= 20 else None
    nlos_std = float(np.std(ry - reg.predict(rx))) if reg is not None else 1.0
    rf_info["regressor"] = {"n_train": int(len(ry)), "target_mean_m": float(ry.mean()) if len(ry) else None,
                               "in_sample_std_m": nlos_std}
    rxr = np.nan_to_num(np.concatenate(reg_xr))
    reg3 = rf_regressor(rxr, ry, seed=seed + 400 + n, quick=quick) if len(ry) >= 20 else None
    nlos_std3 = float(np.std(ry - reg3.predict(rxr))) if reg3 is not None else 1.0
    # 3. held-out scene (other database half): classifier accuracy and localization
    held_truth, held_pred, held_pred2, held_pred3 = [], [], [], []
    for q, s in zip(qs, held_scenes, strict=True):
        ft = db_test.features[s["db_index"]]
        fx = ft.reshape(-1, x.shape[1])
        pred = clf.predict(fx).reshape(s["nlos"].shape).astype(bool)
        pred2 = clf2.predict(fx).reshape(s["nlos"].shape).astype(bool)
        fr = np.concatenate([ft, residual_features(anchors, s["ranges_m"])], axis=2)
        pred3 = clf3.predict(np.nan_to_num(fr.reshape(-1, fr.shape[2]))).reshape(s["nlos"].shape).astype(bool)
        held_pred3.append(pred3.ravel())
        flat_r = np.nan_to_num(fr.reshape(-1, fr.shape[2]))
        err3 = reg3.predict(flat_r).reshape(s["nlos"].shape) if reg3 is not None else np.zeros(s["nlos"].shape)
        err_pred = reg.predict(fx).reshape(s["nlos"].shape) if reg is not None else np.zeros(s["nlos"].shape)
        held_truth.append(s["nlos"].ravel())
        held_pred.append(pred.ravel())
        held_pred2.append(pred2.ravel())
        an = subset_residuals(anchors, s["ranges_m"])
        peb = position_error_bound(anchors, grid, sigma, mask=~s["nlos"])
        tags = grid
        methods = {
            "none": no_mitigation(anchors, s["ranges_m"])[0],
            "los_only": los_only(anchors, s["ranges_m"], pred)[0],
            "los_only_oracle": los_only(anchors, s["ranges_m"], s["nlos"])[0],
            "chen": chen_weighted(anchors, s["ranges_m"], analysis=an)[0],
            "p4": p4_mitigation(anchors, s["ranges_m"], pred, analysis=an)[0],
            "p4_oracle": p4_mitigation(anchors, s["ranges_m"], s["nlos"], analysis=an)[0],
            "p4_selftrain": p4_mitigation(anchors, s["ranges_m"], pred2, analysis=an)[0],
            "p4_cir_resid": p4_mitigation(anchors, s["ranges_m"], pred3, analysis=an)[0],
            "cir_resid_rfreg": corrected_localization(anchors, s["ranges_m"], pred3, err3,
                                                      nlos_std_m=max(nlos_std3, sigma), los_std_m=sigma)[0],
            "selftrain_rfreg": corrected_localization(anchors, s["ranges_m"], pred2, err_pred,
                                                      nlos_std_m=max(nlos_std, sigma), los_std_m=sigma)[0],
        }
        ref = P4_TABLE_III.get((n, int(round(q * 100))), {})
        for name, pos in methods.items():
            err = np.linalg.norm(pos - tags, axis=1)
            row = {"N": n, "Q": q, "method": name, "eval": "heldout_scene", **_stats(err),
                   "peb_m": float(np.mean(peb[np.isfinite(peb)]))}
            if name in ref:
                row["p4_mean_m"], row["p4_std_m"] = ref[name]
            loc_rows.append(row)
    truth_all = np.concatenate(held_truth)
    rf_rows.append({"N": n, "eval": "heldout_scene", "model": "p4", **_acc(np.concatenate(held_pred), truth_all)})
    rf_rows.append({"N": n, "eval": "heldout_scene", "model": "selftrain", **_acc(np.concatenate(held_pred2), truth_all)})
    rf_rows.append({"N": n, "eval": "heldout_scene", "model": "cir_resid", **_acc(np.concatenate(held_pred3), truth_all)})
    return {"labelling": labelling, "rf": rf_rows, "localization": loc_rows, "bandwidth": bandwidth,
            "rf_training": rf_info}


def run_p4(db: MeasurementDatabase, *, ns=NS, qs=QS, grid_spacing_m: float = 0.33, seed: int = 0,
           quick: bool = False, progress: bool | None = None, scheduler=None) -> dict[str, Any]:
    """The P4 experiment on one database; returns the report section of that database.

    ``scheduler`` (None, ``"local"``, an address or a dask Client; :mod:`uwbml.distributed`)
    runs the anchor counts as units on a dask cluster: the same section but ``runtime_s``.

    Returns
    -------
    dict
        ``labelling`` [{N, Q, acc_los, acc_nlos, acc_balanced, classified_pct, h, p4_*}],
        ``rf`` [{N, model (p4 | selftrain | cir_resid), eval (ambiguous | heldout_scene), acc_los, acc_nlos, acc_balanced}],
        ``localization`` [{N, Q, method, eval, mean_m, std_m, p95_m, peb_m, p4_mean_m, p4_std_m}]
        (``eval``: ``heldout_scene``, or ``p4_protocol`` -- P4's test set, the epochs of the
        training scene whose residuals were ambiguous, for none / p4 / p4_cir_resid),
        ``database`` (summary), ``bandwidths``, ``runtime_s``.
    """
    from ..distributed import map_units

    t0 = time.time()
    gen = as_generator(seed)
    db_train, db_test = db.split(gen)
    grid = p4_grid(grid_spacing_m)
    sigma = db.los_std_m
    # the scenes of every N, drawn from the one generator in the order of the serial loop
    # (development, training, held-out; cheap): the rest of an N depends on them and on fixed
    # seeds only, so each N is a unit (uwbml.distributed) with the serial run's numbers
    units = []
    for n in ns:
        anchors = p4_anchors(n)
        dev = [sample_links(db_train, anchors, grid, q, gen) for q in (0.3, 0.5)]
        train = [sample_links(db_train, anchors, grid, q, gen) for q in qs]
        held = [sample_links(db_test, anchors, grid, q, gen) for q in qs]
        units.append((n, dev, train, held))
    job = {"db_train": db_train, "db_test": db_test, "grid": grid, "sigma": sigma, "qs": tuple(qs), "seed": seed,
           "quick": quick}
    parts = map_units(_p4_anchor_count, units, scheduler=scheduler, shared=job, progress=progress,
                      desc=f"P4 {db.name}", unit="N")
    labelling = [r for part in parts for r in part["labelling"]]
    rf_rows = [r for part in parts for r in part["rf"]]
    loc_rows = [r for part in parts for r in part["localization"]]
    bandwidths = {u[0]: part["bandwidth"] for u, part in zip(units, parts, strict=True)}
    rf_info = {u[0]: part["rf_training"] for u, part in zip(units, parts, strict=True)}
    return {
        "database": {**db.summary(), "train_half": int(len(db_train)), "test_half": int(len(db_test))},
        "grid_points": int(len(grid)),
        "los_std_m": sigma,
        "bandwidths": bandwidths,
        "rf_training": rf_info,
        "labelling": labelling,
        "rf": rf_rows,
        "localization": loc_rows,
        "runtime_s": round(time.time() - t0, 1),
    }


def _f(v, nd=1):
    return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{nd}f}"


def p4_markdown(key: str, r: dict) -> str:
    """Markdown tables of one database's :func:`run_p4` section, P4's numbers beside ours."""
    from .reference import P4_RF_ACCURACY_PCT

    L: list[str] = []
    if "skipped" in r:
        L += [f"## {key}", "", f"Skipped: {r['skipped']}", ""]
        return "\n".join(L)
    db = r["database"]
    L += [f"## {key}", "", f"Database: {db['n']} measurements (calibration offset {db['calibration_offset_m']:.3f} m; "
          f"LOS std {r['los_std_m']:.3f} m); grid {r['grid_points']} locations; bandwidths "
          + ", ".join(f"N={n}: {b['h']:.2f}" for n, b in r["bandwidths"].items()) + " m (P4: 0.04, N=9: 0.03).", "",
          "### Residual-based labelling (P4 TABLE II)", "",
          "| N | Q % | LOS % | (P4) | NLOS % | (P4) | balanced % | (P4) | classified % | (P4) |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for x in r["labelling"]:
        L.append(f"| {x['N']} | {x['Q'] * 100:.0f} | {_f(x['acc_los'])} | {_f(x.get('p4_acc_los'))} | {_f(x['acc_nlos'])} | "
                 f"{_f(x.get('p4_acc_nlos'))} | {_f(x['acc_balanced'])} | {_f(x.get('p4_acc_balanced'))} | "
                 f"{_f(x['classified_pct'])} | {_f(x.get('p4_classified_pct'))} |")
    L += ["", f"### Self-trained random forest (P4 Fig. 7: NLOS > {P4_RF_ACCURACY_PCT['nlos_min']:.0f} %, "
          f"LOS > {P4_RF_ACCURACY_PCT['los_min']:.0f} % for every N)", "",
          "| N | model | evaluated on | LOS % | NLOS % | balanced % | n |", "|---|---|---|---|---|---|---|"]
    for x in r["rf"]:
        L.append(f"| {x['N']} | {x.get('model', 'p4')} | {x['eval']} | {_f(x['acc_los'])} | {_f(x['acc_nlos'])} | {_f(x['acc_balanced'])} | {x['n']} |")
    L += ["", "### Localization error (P4 TABLE III), m", "",
          "| N | Q % | evaluated on | method | mean | (P4) | std | (P4) | P95 | PEB |", "|---|---|---|---|---|---|---|---|---|---|"]
    for x in sorted(r["localization"], key=lambda x: (x["N"], x["Q"], x.get("eval", "heldout_scene") != "p4_protocol")):
        L.append(f"| {x['N']} | {x['Q'] * 100:.0f} | {x.get('eval', 'heldout_scene')} | {x['method']} | {_f(x['mean_m'], 3)} | {_f(x.get('p4_mean_m'), 2)} | "
                 f"{_f(x['std_m'], 3)} | {_f(x.get('p4_std_m'), 2)} | {_f(x['p95_m'], 3)} | {_f(x['peb_m'], 3)} |")
    L.append("")
    return "\n".join(L)


def p4_figures(key: str, r: dict, out_dir) -> list[str]:
    """Figures of one database's section: the bandwidth choice (P4 Fig. 6), the forests'
    accuracy per N (P4 Fig. 7) and the localization error per method beside the PEB.
    Returns the written paths (relative to ``out_dir``)."""
    from pathlib import Path

    from ..reporting import subplots

    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    paths: list[str] = []
    if "skipped" in r:
        return paths

    def save(fig, tag: str) -> str:
        fig.tight_layout()
        name = f"figures/{key}_{tag}.png"
        fig.savefig(out / name, dpi=90)
        return name
    fig, axes = subplots(1, 2, figsize=(10, 3.5), sharex=True)
    for n, b in r["bandwidths"].items():
        hs = [c["h"] for c in b["curve"]]
        axes[0].plot(hs, [np.mean(c["acc_balanced"]) for c in b["curve"]], label=f"N={n}")
        axes[1].plot(hs, [np.mean(c["classified_pct"]) for c in b["curve"]], label=f"N={n}")
    axes[0].set_ylabel("balanced accuracy % (Q 30/50 mean)")
    axes[1].set_ylabel("classified epochs %")
    for ax in axes:
        ax.set_xlabel("KDE bandwidth h (m)")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7)
    fig.suptitle(f"{key}: residual self-labelling vs bandwidth (P4 Fig. 6)")
    paths.append(save(fig, "bandwidth"))

    fig, ax = subplots(figsize=(8, 3.5))
    ns = sorted({x["N"] for x in r["rf"]})
    combos = [("p4", "ambiguous"), ("p4", "heldout_scene"), ("cir_resid", "heldout_scene")]
    w = 0.13
    for k, (model, ev) in enumerate(combos):
        rows = {x["N"]: x for x in r["rf"] if x.get("model", "p4") == model and x["eval"] == ev}
        xs = np.arange(len(ns)) + (k - 1) * 2 * w
        ax.bar(xs - w / 2, [rows[n]["acc_los"] for n in ns], w, label=f"{model} {ev} LOS")
        ax.bar(xs + w / 2, [rows[n]["acc_nlos"] for n in ns], w, label=f"{model} {ev} NLOS", alpha=0.7)
    ax.axhline(95, color="k", lw=0.8, ls="--")
    ax.axhline(90, color="k", lw=0.8, ls=":")
    ax.set_xticks(np.arange(len(ns)), [f"N={n}" for n in ns])
    ax.set_ylabel("accuracy %")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=6, ncol=3)
    ax.set_title(f"{key}: self-trained forest (P4 Fig. 7: LOS > 95 %, NLOS > 90 %)")
    paths.append(save(fig, "rf_accuracy"))

    fig, axes = subplots(1, 3, figsize=(12, 3.5), sharey=True)
    methods = ["none", "chen", "p4", "p4_cir_resid", "p4_oracle"]
    for ax, q in zip(axes, (0.0, 0.3, 0.5), strict=True):
        rows = [x for x in r["localization"] if x["Q"] == q and x.get("eval", "heldout_scene") == "heldout_scene"]
        for m in methods:
            pts = sorted((x["N"], x["mean_m"]) for x in rows if x["method"] == m)
            if pts:
                ax.plot(*zip(*pts, strict=True), marker="o", label=m)
        peb = sorted({(x["N"], x["peb_m"]) for x in rows})
        ax.plot(*zip(*peb, strict=True), "k--", label="PEB")
        ax.set_title(f"Q = {q * 100:.0f} %")
        ax.set_xlabel("anchors N")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean position error (m)")
    axes[-1].legend(fontsize=7)
    fig.suptitle(f"{key}: localization on the held-out scene")
    paths.append(save(fig, "localization"))
    return paths
