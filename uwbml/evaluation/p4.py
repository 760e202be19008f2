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

Everything stochastic is seeded from ``seed``; the tables carry P4's numbers in
adjacent fields.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..labeling import LABEL_AMBIGUOUS, LABEL_NLOS, choose_bandwidth, kde_labels, labelling_scores
from ..localization import position_error_bound, subset_residuals
from ..mitigation.nlos import chen_weighted, los_only, no_mitigation, p4_mitigation
from ..rng import as_generator
from .p4_data import MeasurementDatabase, p4_anchors, p4_grid, sample_links
from .reference import P4_TABLE_II, P4_TABLE_III

__all__ = ["run_p4", "train_classifier", "QS", "NS"]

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


def _acc(pred: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    pred, truth = np.asarray(pred, bool), np.asarray(truth, bool)
    los = float(np.mean(~pred[~truth])) * 100 if (~truth).any() else float("nan")
    nl = float(np.mean(pred[truth])) * 100 if truth.any() else float("nan")
    return {"acc_los": los, "acc_nlos": nl, "acc_balanced": float(np.nanmean([los, nl])), "n": int(truth.size)}


def _stats(err: np.ndarray) -> dict[str, float]:
    e = err[np.isfinite(err)]
    return {"mean_m": float(e.mean()), "std_m": float(e.std()), "p95_m": float(np.quantile(e, 0.95)),
            "n": int(e.size), "failed": int((~np.isfinite(err)).sum())}


def run_p4(db: MeasurementDatabase, *, ns=NS, qs=QS, grid_spacing_m: float = 0.33, seed: int = 0,
           quick: bool = False, progress: bool | None = None) -> dict[str, Any]:
    """The P4 experiment on one database; returns the report section of that database.

    Returns
    -------
    dict
        ``labelling`` [{N, Q, acc_los, acc_nlos, acc_balanced, classified_pct, h, p4_*}],
        ``rf`` [{N, acc_los, acc_nlos, acc_balanced, eval, ...}],
        ``localization`` [{N, Q, method, mean_m, std_m, p95_m, peb_m, p4_mean_m, p4_std_m}],
        ``database`` (summary), ``bandwidths``, ``runtime_s``.
    """
    from tqdm.auto import tqdm

    t0 = time.time()
    gen = as_generator(seed)
    db_train, db_test = db.split(gen)
    grid = p4_grid(grid_spacing_m)
    sigma = db.los_std_m
    labelling, rf_rows, loc_rows, bandwidths, rf_info = [], [], [], {}, {}
    for n in tqdm(ns, desc=f"P4 {db.name}", disable=None if progress is None else not progress, leave=False):
        anchors = p4_anchors(n)
        # 1. development scene -> h
        dev = []
        for q in (0.3, 0.5):
            s = sample_links(db_train, anchors, grid, q, gen)
            dev.append((subset_residuals(anchors, s["ranges_m"]).anchor_residual, s["nlos"]))
        choice = choose_bandwidth(dev)
        h = choice.h
        bandwidths[n] = {"h": h, "score": choice.score}
        # 2. training scene: labels (TABLE II) and the self-labelled training set
        xs, ys, amb_x, amb_t = [], [], [], []
        for q in qs:
            s = sample_links(db_train, anchors, grid, q, gen)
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
            done = labels != LABEL_AMBIGUOUS
            xs.append(feats[done])
            ys.append(labels[done] == LABEL_NLOS)
            amb_x.append(feats[~done])
            amb_t.append(s["nlos"][~done])
        x, y = np.concatenate(xs), np.concatenate(ys)
        if y.all() or not y.any():
            raise RuntimeError(f"N={n}: the self-labelled training set has one class only ({y.size} rows)")
        clf, info = train_classifier(x, y, seed=seed + n, quick=quick)
        rf_info[n] = {**info, "n_train": int(y.size), "nlos_share": float(y.mean())}
        ax, at = np.concatenate(amb_x), np.concatenate(amb_t)
        rf_rows.append({"N": n, "eval": "ambiguous", **_acc(clf.predict(ax), at)})
        # 3. held-out scene (other database half): classifier accuracy and localization
        held_truth, held_pred = [], []
        for q in qs:
            s = sample_links(db_test, anchors, grid, q, gen)
            pred = clf.predict(db_test.features[s["db_index"]].reshape(-1, x.shape[1])).reshape(s["nlos"].shape).astype(bool)
            held_truth.append(s["nlos"].ravel())
            held_pred.append(pred.ravel())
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
            }
            ref = P4_TABLE_III.get((n, int(round(q * 100))), {})
            for name, pos in methods.items():
                err = np.linalg.norm(pos - tags, axis=1)
                row = {"N": n, "Q": q, "method": name, **_stats(err), "peb_m": float(np.mean(peb[np.isfinite(peb)]))}
                if name in ref:
                    row["p4_mean_m"], row["p4_std_m"] = ref[name]
                loc_rows.append(row)
        rf_rows.append({"N": n, "eval": "heldout_scene", **_acc(np.concatenate(held_pred), np.concatenate(held_truth))})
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
