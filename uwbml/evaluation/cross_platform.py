"""Cross-platform evaluation harness (issue 5): train on one UWB device, test on every device.

P3 (Flueratoru et al., WiNTECH'22, sec. 4) trained a range-error network on the CIRs of
one device and applied it to other devices measured *at the same locations*: on its own
device it removed 22-27 % of the mean absolute error, on the others the corrected error
was 3-8x the uncorrected one.  :func:`run_evaluation` reproduces that experiment on the
simulated multi-device campaign of :mod:`uwbml.evaluation.cross_platform_data` for every
configured *pipeline* (a representation from :func:`uwbml.features.representation.make_representation`,
an estimator from :func:`uwbml.models.estimators.make_estimator` and an optional LOS
calibration), and adds:

* the train-device x test-device matrix of P3's metrics per pipeline: ``mu_init`` =
  mean ``|e|``, ``mu_corr`` = mean ``|e - e_hat|`` over the test rows of all splits
  (P3's aggregation), their std and P95, and ``reduction = 1 - mu_corr / mu_init``;
  NLOS classifiers (balanced accuracy, AUC) where the pipeline has one;
* leave-one-environment-out: train on the locations of all environments but one,
  test on the held-out one (thesis sec. 4.1.1: models degrade in a new place);
* leave-one-device-out: one model trained on the training locations of three devices,
  tested on the fourth (the device-agnostic use case: a chip nobody trained on);
* sim-to-real: a model trained only on simulated DW1000 data applied to the real
  Kolakowski 2018 DW1000 ranges (skipped with the reason when the data root is absent).

Calibration (``calibration: los_offset``)
-----------------------------------------
Every UWB deployment calibrates the antenna delay: a constant range offset measured at a
known LOS distance (P2 appendix A; Decawave APS014).  With ``los_offset`` the regressor
learns ``e - c_train`` and predicts ``e_hat = f(x) + c_test``, where ``c_dev`` is the
median LOS error of device ``dev`` on its own calibration set (simulated devices:
:func:`~uwbml.evaluation.cross_platform_data.los_calibration_offsets`, LOS links at known
distances outside the campaign; real data: the LOS recordings set aside for calibration,
never evaluated).  ``mu_init`` is always the raw (uncalibrated) error, as in P3; the
calibration-only baseline ``mu_cal`` = mean ``|e - c_test|`` is reported next to it so
the share of the reduction that the model adds beyond the calibration is visible
(``reduction_vs_calibrated = 1 - mu_corr / mu_cal``).

The representation ``agnostic_link_features`` holds this calibration itself (per-device
LOS offset and link budget, learnt from the calibration rows): the harness fits it with
``calibration_frame=`` and its offsets equal the ones above, so a harness model saved as a
:class:`uwbml.models.predictor.Predictor` predicts the same errors (``correction_scale``
of the representation included).

Splits are always by location (never random rows) and identical for every device; the
validation locations serve early stopping only; nothing is tuned on test locations.
"""

from __future__ import annotations

import json
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InvalidValueError
from ..features.link_budget_features import LinkBudgetFeatures
from ..metrics import correction_stats
from ..reporting import Report, jsonable
from ..rng import child_seed
from .cross_platform_config import (
    VISIBLE_ATTENUATION_DB,
    CrossPlatformConfig,
    LodoSpec,
    LoeoSpec,
    PipelineSpec,
    SimToRealSpec,
    SplitSpec,
    load_cross_platform_config,
)
from .cross_platform_data import (
    calibration_frame,
    check_splits,
    kolakowski_calibrated_setup,
    load_kolakowski,
    load_or_generate_campaign,
    location_splits,
    range_error,
    simulate_campaign,
)
from .cross_platform_report import heatmaps, markdown

__all__ = [
    "PipelineSpec",
    "SplitSpec",
    "SimToRealSpec",
    "LoeoSpec",
    "LodoSpec",
    "CrossPlatformConfig",
    "load_cross_platform_config",
    "range_metrics",
    "classifier_metrics",
    "run_evaluation",
]


# ---------------------------------------------------------------------------
# metrics
# ---------------------------------------------------------------------------
def range_metrics(e: np.ndarray, e_hat: np.ndarray, offset_m: float | None = None) -> dict[str, float]:
    """P3's metrics of a correction (metres).

    Parameters
    ----------
    e : ndarray (n,)
        Range errors, measured - true.
    e_hat : ndarray (n,)
        Predicted errors; corrected error = ``e - e_hat``.
    offset_m : float, optional
        LOS calibration offset of the test device: adds the calibration-only
        baseline ``mu_cal_m`` = mean ``|e - offset|``.

    Returns
    -------
    dict
        ``n``, ``mu_init_m`` (mean ``|e|``), ``mu_corr_m`` (mean ``|e - e_hat|``),
        ``std_init_m`` / ``std_corr_m`` (std of the signed errors), ``p95_init_m`` /
        ``p95_corr_m`` (95th percentile of the absolute errors), ``reduction``
        (``1 - mu_corr / mu_init``), ``corr_over_init`` (P3's "x times larger").
    """
    e = np.asarray(e, float)
    out = correction_stats(e, e_hat, ("n", "mu_init_m", "mu_corr_m", "std_init_m", "std_corr_m", "p95_init_m",
                                      "p95_corr_m", "reduction", "corr_over_init"))
    mi, mc = out["mu_init_m"], out["mu_corr_m"]
    if offset_m is not None:
        mcal = float(np.mean(np.abs(e - offset_m)))
        out["mu_cal_m"] = mcal
        out["reduction_calibration_only"] = float(1.0 - mcal / mi) if mi > 0 else float("nan")
        out["reduction_vs_calibrated"] = float(1.0 - mc / mcal) if mcal > 0 else float("nan")
    return out


def classifier_metrics(y: np.ndarray, p: np.ndarray) -> dict[str, float | None]:
    """Balanced accuracy (threshold 0.5) and ROC AUC of NLOS probabilities ``p`` for labels ``y``."""
    from sklearn.metrics import balanced_accuracy_score, roc_auc_score

    y = np.asarray(y, bool)
    p = np.asarray(p, float)
    both = 0 < y.sum() < y.size
    return {
        "n": int(y.size), "nlos_share": float(y.mean()),
        "balanced_accuracy": float(balanced_accuracy_score(y, p >= 0.5)) if both else None,
        "auc": float(roc_auc_score(y, p)) if both else None,
    }


# ---------------------------------------------------------------------------
# fitting one pipeline
# ---------------------------------------------------------------------------
class _Features:
    """Representation outputs per (data source, fitted state), reused across splits.

    The agnostic representations need no fit, so their state -- and their features --
    are the same in every split and are computed once per device; the naive min-max
    state changes with the training locations and is recomputed for each split.
    """

    def __init__(self, frames: dict[str, pd.DataFrame], budget: dict | None = None,
                 calibration_frame: pd.DataFrame | None = None):
        self.frames = frames
        self.budget = budget
        self.calibration_frame = calibration_frame  # LOS rows at known distances, per device
        self._cache: dict[tuple[str, str], np.ndarray] = {}

    def get(self, rep, source: str) -> np.ndarray:
        key = (source, json.dumps(rep.get_state(), sort_keys=True, default=str))
        if key not in self._cache:
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[key] = np.asarray(rep.transform(self.frames[source]), dtype=np.float32)
        return self._cache[key]


class _Dropped:
    """A representation without some of its columns (``PipelineSpec.drop_features``)."""

    def __init__(self, base, drop: tuple[str, ...]):
        names = list(base.feature_names)
        unknown = sorted(set(drop) - set(names))
        if unknown:
            raise InvalidValueError(f"drop_features {unknown} not produced by {base.name!r}; it has {names}")
        self.base, self.drop = base, tuple(drop)
        self.keep = [i for i, n in enumerate(names) if n not in drop]
        self.name, self.kind = base.name, getattr(base, "kind", "vector")

    @property
    def feature_names(self) -> list[str]:
        names = list(self.base.feature_names)
        return [names[i] for i in self.keep]

    def fit(self, frame, y=None):  # noqa: ARG002
        self.base.fit(frame)
        return self

    def transform(self, frame) -> np.ndarray:
        return np.asarray(self.base.transform(frame))[:, self.keep]

    def get_state(self) -> dict:
        return {"base": self.base.get_state(), "drop": list(self.drop)}


def _make_rep(p: PipelineSpec, budget: dict | None = None):
    from ..features.representation import make_representation

    rep = make_representation(p.representation, **p.representation_params)
    if p.augment == "link_budget":
        if budget is None:
            raise InvalidValueError(f"pipeline {p.name!r}: augment link_budget needs a LOS calibration")
        rep = LinkBudgetFeatures(rep, budget)
    return _Dropped(rep, p.drop_features) if p.drop_features else rep


def _fit_rep(p: PipelineSpec, feats: _Features, fit_frame: pd.DataFrame):
    """The pipeline's representation fitted on ``fit_frame``; a calibrated one
    (``agnostic_link_features``) takes its per-device LOS calibration from the separate
    calibration rows, never from the campaign."""
    rep = _make_rep(p, feats.budget)
    if hasattr(rep, "add_calibration"):
        if feats.calibration_frame is None:
            raise InvalidValueError(f"pipeline {p.name!r}: {p.representation} needs LOS calibration rows")
        return rep.fit(fit_frame, calibration_frame=feats.calibration_frame)
    return rep.fit(fit_frame)


def _make_est(p: PipelineSpec, task: str, seed: int):
    from ..models.estimators import make_estimator

    params = dict(p.params if task == "regress" else p.classifier_params)
    if p.model in ("mlp", "cnn"):
        params.setdefault("device", "cpu")
        params.setdefault("n_threads", 1)
    return make_estimator(p.model, task, seed=seed, **params)


def _fit_est(est, X, y, Xv, yv):
    import inspect

    if "eval_set" in inspect.signature(est.fit).parameters and len(Xv):
        return est.fit(X, y, eval_set=(Xv, yv))  # early stopping on the validation *locations*
    return est.fit(X, y)  # trees: the validation locations are not needed


class _Fitted:
    """A fitted pipeline: representation, regressor (and classifier), training offset."""

    def __init__(self, p: PipelineSpec, rep, reg, clf, offset_train: float):
        self.p, self.rep, self.reg, self.clf, self.offset_train = p, rep, reg, clf, offset_train

    def predict_error(self, X: np.ndarray, offset_test: float) -> np.ndarray:
        e_hat = np.asarray(self.reg.predict(X), float).ravel() * float(getattr(self.rep, "correction_scale", 1.0))
        return e_hat + offset_test if self.p.calibration == "los_offset" else e_hat

    def nlos_prob(self, X: np.ndarray) -> np.ndarray | None:
        return None if self.clf is None else np.asarray(self.clf.predict_proba(X), float)[:, 1]


def _fit_pipeline(p: PipelineSpec, feats: _Features, fit_rows: dict[str, np.ndarray], train: tuple[str, np.ndarray],
                  val: tuple[str, np.ndarray], offset_train: float, seed: int) -> tuple[_Fitted, np.ndarray]:
    """Fit the representation on ``fit_rows`` (source -> row positions; P3's per-device
    min-max uses every device's *training* rows, never test rows), the estimator on the
    ``train`` rows of one source, early-stopped on its ``val`` rows."""
    rep = _fit_rep(p, feats, pd.concat([feats.frames[s].iloc[i] for s, i in fit_rows.items()], ignore_index=True))
    src, tr = train
    vsrc, va = val
    Xall, Xvall = feats.get(rep, src), feats.get(rep, vsrc)
    e_tr, e_va = feats.frames[src]["_error"].to_numpy()[tr], feats.frames[vsrc]["_error"].to_numpy()[va]
    off = offset_train if p.calibration == "los_offset" else 0.0
    reg = _fit_est(_make_est(p, "regress", seed), Xall[tr], e_tr - off, Xvall[va], e_va - off)
    clf = None
    if p.classify:
        y_tr = ~feats.frames[src]["los"].to_numpy(bool)[tr]
        y_va = ~feats.frames[vsrc]["los"].to_numpy(bool)[va]
        if 0 < y_tr.sum() < y_tr.size:
            clf = _fit_est(_make_est(p, "classify", seed + 1), Xall[tr], y_tr.astype(int), Xvall[va], y_va.astype(int))
    return _Fitted(p, rep, reg, clf, offset_train), Xall


# ---------------------------------------------------------------------------
# the three experiments
# ---------------------------------------------------------------------------
def _rows_by_location(frame: pd.DataFrame) -> dict[str, np.ndarray]:
    return {str(k): np.asarray(v) for k, v in frame.groupby("session", sort=True).indices.items()}


def _pick(index: dict[str, np.ndarray], locations) -> np.ndarray:
    parts = [index[loc] for loc in locations if loc in index]
    return np.sort(np.concatenate(parts)) if parts else np.zeros(0, dtype=np.int64)


def _seed(cfg_seed: int, *keys) -> int:
    return int(np.random.default_rng(child_seed(cfg_seed, *map(str, keys))).integers(2**31 - 1))


def _cell(p: PipelineSpec, train: str, test: str, e, e_hat, offset, per_split) -> dict:
    m = range_metrics(np.concatenate(e), np.concatenate(e_hat), offset)
    red = np.array(per_split, float)
    return {"pipeline": p.name, "model": p.model, "representation": p.representation, "calibration": p.calibration,
            "train": train, "test": test, **m,
            "reduction_split_mean": float(np.nanmean(red)), "reduction_split_std": float(np.nanstd(red)),
            "n_splits": int(red.size)}


class _Grid:
    """What every fit of the grids shares (sent once to each dask worker): the campaign's
    features per device, their rows by location, the LOS offsets and the config's seed."""

    def __init__(self, feats: _Features, index: dict, offsets: dict, devices: list, seed: int):
        self.feats, self.index, self.offsets, self.devices, self.seed = feats, index, offsets, devices, seed


def _one_core():
    """One core per fit on a dask worker (the client's run holds the same limit for the serial loop)."""
    import contextlib

    from ..distributed import worker_threads

    if worker_threads() is None:
        return contextlib.nullcontext()
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1)


def _matrix_fit(g: _Grid, unit) -> list:
    """One fit of the matrix: pipeline ``p`` on device ``d1``'s training locations of split ``s``;
    per test device, (device, errors, predictions, split reduction, NLOS labels, NLOS probabilities)."""
    p, s, d1 = unit
    with _one_core():
        feats, index = g.feats, g.index
        fit_rows = {d: _pick(index[d], s.train) for d in g.devices}
        seed = _seed(g.seed, "matrix", p.name, d1, s.index)
        fitted, _ = _fit_pipeline(p, feats, fit_rows, (d1, fit_rows[d1]), (d1, _pick(index[d1], s.val)), g.offsets[d1], seed)
        out = []
        for d2 in g.devices:
            te = _pick(index[d2], s.test)
            if te.size == 0:
                continue
            X = feats.get(fitted.rep, d2)[te]
            e = feats.frames[d2]["_error"].to_numpy()[te]
            h = fitted.predict_error(X, g.offsets[d2])
            prob = fitted.nlos_prob(X)
            y = None if prob is None else ~feats.frames[d2]["los"].to_numpy(bool)[te]
            out.append((d2, e, h, 1 - np.mean(np.abs(e - h)) / np.mean(np.abs(e)), y, prob))
        return out


def _matrix(ex, g: _Grid, pipelines, splits, progress) -> tuple[list, list]:
    plan = [(p, s, d1) for p in pipelines for s in splits for d1 in g.devices]
    fits = ex.map(_matrix_fit, plan, shared=g, progress=progress, desc="cross-platform fits", unit="fit")
    acc = defaultdict(lambda: {"e": [], "h": [], "s": []})
    cacc = defaultdict(lambda: {"y": [], "p": []})
    for (p, _, d1), cells in zip(plan, fits, strict=True):  # plan order: the serial loop's aggregation
        for d2, e, h, red, y, prob in cells:
            a = acc[(p.name, d1, d2)]
            a["e"].append(e)
            a["h"].append(h)
            a["s"].append(red)
            if prob is not None:
                cacc[(p.name, d1, d2)]["y"].append(y)
                cacc[(p.name, d1, d2)]["p"].append(prob)
    by_name = {p.name: p for p in pipelines}
    offsets = g.offsets
    matrix = [_cell(by_name[n], d1, d2, a["e"], a["h"], offsets[d2], a["s"]) for (n, d1, d2), a in acc.items()]
    cls = [{"pipeline": n, "model": by_name[n].model, "representation": by_name[n].representation, "train": d1, "test": d2,
            **classifier_metrics(np.concatenate(c["y"]), np.concatenate(c["p"]))} for (n, d1, d2), c in cacc.items()]
    return matrix, cls


def visible_conditions(conditions) -> dict[str, str]:
    """Map each condition to itself when its material leaves a CIR trace, else to ``"faint"``.

    A material is *visible* when it blocks the direct path or attenuates it by at least
    :data:`VISIBLE_ATTENUATION_DB`; ``los`` and the materials below that are pooled in
    ``"faint"`` (their CIRs look alike: the excess delay of a slab shifts every path).
    Unknown conditions count as visible.
    """
    from ..channel.obstacles import load_materials

    mats = load_materials()
    out = {}
    for c in conditions:
        m = mats.get(str(c))
        vis = str(c) != "los" and (m is None or m.blocks_direct or m.direct_attenuation_db.mean >= VISIBLE_ATTENUATION_DB)
        out[str(c)] = str(c) if vis else "faint"
    return out


def _information_bounds(cfg, frames, index, splits, offsets) -> list:
    """What a correction could reach on each device if it knew the obstruction (upper bounds).

    Per split and device, the correction of a test row is the median training error (same
    device, training locations) of the rows with the same *true* condition
    (``condition_oracle``), or of the same ``visible_conditions`` group (``visible_condition``:
    perfect detection of the obstructions that leave a trace in the CIR, none of the
    others).  No model in the matrix sees the true condition, so these bound what the CIR
    can tell about the error; a cross-device model is in addition limited by the test
    device's own diagonal.  Reductions pool the test rows of all splits like the matrix.
    """
    out = []
    for d in cfg.campaign.devices:
        fr = frames[d]
        cond = fr["condition"].astype(str).to_numpy()
        vis_map = visible_conditions(sorted(set(cond)))
        groups = {"condition_oracle": cond, "visible_condition": np.array([vis_map[c] for c in cond])}
        err = fr["_error"].to_numpy()
        for name, g in groups.items():
            es, hs = [], []
            for s in splits:
                tr, te = _pick(index[d], s.train), _pick(index[d], s.test)
                if te.size == 0 or tr.size == 0:
                    continue
                med = pd.Series(err[tr]).groupby(g[tr]).median()
                h = pd.Series(g[te]).map(med).to_numpy(dtype=float)
                h = np.where(np.isfinite(h), h, offsets[d])  # a condition absent from training: calibration only
                es.append(err[te])
                hs.append(h)
            if es:
                e, h = np.concatenate(es), np.concatenate(hs)
                out.append({"bound": name, "device": d, "mu_init_m": float(np.mean(np.abs(e))),
                            "mu_corr_m": float(np.mean(np.abs(e - h))),
                            "reduction": float(1 - np.mean(np.abs(e - h)) / np.mean(np.abs(e))),
                            "groups": sorted(set(g.tolist()))})
    return out


def _loeo_fit(g: _Grid, unit) -> list:
    """One fit of leave-one-environment-out: pipeline ``p`` on device ``d1``, every environment but
    ``env``; one cell per test device."""
    p, env, d1, train, val, test, train_envs = unit
    with _one_core():
        feats, index = g.feats, g.index
        fit_rows = {d: _pick(index[d], train) for d in g.devices}
        seed = _seed(g.seed, "loeo", p.name, d1, env)
        fitted, _ = _fit_pipeline(p, feats, fit_rows, (d1, fit_rows[d1]), (d1, _pick(index[d1], val)), g.offsets[d1], seed)
        out = []
        for d2 in g.devices:
            te = _pick(index[d2], test)
            X = feats.get(fitted.rep, d2)[te]
            e = feats.frames[d2]["_error"].to_numpy()[te]
            h = fitted.predict_error(X, g.offsets[d2])
            cell = _cell(p, d1, d2, [e], [h], g.offsets[d2], [1 - np.mean(np.abs(e - h)) / np.mean(np.abs(e))])
            out.append({"held_out_environment": env, "train_environments": train_envs, **cell})
        return out


def _loeo(ex, g: _Grid, cfg, pipelines, progress) -> list:
    envs = list(cfg.campaign.environments)
    if len(envs) < 2:
        return []
    plan = []
    for p in pipelines:
        for env in envs:
            locs = [loc for loc in cfg.campaign.locations if not loc.startswith(env + "/")]
            gen = np.random.default_rng(child_seed(cfg.seed, "loeo-val", env))
            val = [str(x) for x in gen.choice(locs, size=min(cfg.leave_one_environment_out.n_val, len(locs) - 1), replace=False)]
            train = [x for x in locs if x not in val]
            test = [loc for loc in cfg.campaign.locations if loc.startswith(env + "/")]
            train_envs = sorted({t.split('/')[0] for t in locs})
            plan += [(p, env, d1, train, val, test, train_envs) for d1 in g.devices]
    fits = ex.map(_loeo_fit, plan, shared=g, progress=progress, desc="leave-one-environment-out", unit="fit")
    return [cell for cells in fits for cell in cells]


def _stack_sources(p, feats, rep, rows: dict[str, np.ndarray], offsets) -> tuple[np.ndarray, np.ndarray]:
    """Features and regression targets (``e - c_dev`` with ``los_offset``) of several sources."""
    X = np.vstack([feats.get(rep, d)[i] for d, i in rows.items()])
    y = np.concatenate([feats.frames[d]["_error"].to_numpy()[i] - (offsets[d] if p.calibration == "los_offset" else 0.0)
                        for d, i in rows.items()])
    return X, y


def _lodo_fit(g: _Grid, unit) -> tuple[np.ndarray, np.ndarray, float]:
    """One fit of leave-one-device-out: pipeline ``p`` on every device but ``held``, split ``s``;
    the held-out device's test errors, predictions and the split's reduction."""
    p, held, s = unit
    with _one_core():
        feats, index, offsets = g.feats, g.index, g.offsets
        src = [d for d in g.devices if d != held]
        fit_rows = {d: _pick(index[d], s.train) for d in src}
        val_rows = {d: _pick(index[d], s.val) for d in src}
        rep = _fit_rep(p, feats, pd.concat([feats.frames[d].iloc[i] for d, i in fit_rows.items()], ignore_index=True))

        (X, y), (Xv, yv) = (_stack_sources(p, feats, rep, r, offsets) for r in (fit_rows, val_rows))
        reg = _fit_est(_make_est(p, "regress", _seed(g.seed, "lodo", p.name, held, s.index)), X, y, Xv, yv)
        fitted = _Fitted(p, rep, reg, None, 0.0)
        te = _pick(index[held], s.test)
        e = feats.frames[held]["_error"].to_numpy()[te]
        h = fitted.predict_error(feats.get(rep, held)[te], offsets[held])
        return e, h, 1 - np.mean(np.abs(e - h)) / np.mean(np.abs(e))


def _lodo(ex, g: _Grid, pipelines, splits, progress) -> list:
    """Leave one device out: the device-agnostic use case (a model for a chip nobody trained on).

    Per split, one regressor is trained on the training locations of every device but
    ``held_out`` (targets ``e - c_dev`` of each row's own chip with ``los_offset``),
    early-stopped on their validation locations, and tested on the held-out device's
    test locations (the same location splits as the matrix).
    """
    devices = g.devices
    if len(devices) < 2:
        return []
    plan = [(p, held, s) for p in pipelines for held in devices for s in splits]
    fits = iter(ex.map(_lodo_fit, plan, shared=g, progress=progress, desc="leave-one-device-out", unit="fit"))
    out = []
    for p in pipelines:
        for held in devices:
            src = [d for d in devices if d != held]
            e_all, h_all, per_split = zip(*(next(fits) for _ in splits), strict=True)
            cell = _cell(p, "+".join(src), held, list(e_all), list(h_all), g.offsets[held], list(per_split))
            out.append({"held_out_device": held, "train_devices": src, **cell})
    return out


@dataclass
class _SimToReal:
    """What the sim-to-real fits of one training set share."""

    ts: str
    seed: int
    frame: pd.DataFrame
    sim_feats: _Features
    real_feats: _Features
    tr: np.ndarray
    va: np.ndarray
    off_sim: float
    real_offset: float
    cal_rows: pd.DataFrame
    e_real: np.ndarray
    cond: np.ndarray
    y_real: np.ndarray


def _sim_to_real_fit(j: _SimToReal, p: PipelineSpec) -> dict:
    """Pipeline ``p`` trained on the simulated training set ``j.ts``, tested on the real rows."""
    with _one_core():
        seed = _seed(j.seed, "sim-to-real", p.name, j.ts)
        # naive min-max: fitted on the simulated training rows; the real chip is a dw1000
        # too, so its rows are scaled with the simulated dw1000's min / max (the naive deployment)
        fitted, _ = _fit_pipeline(p, j.sim_feats, {"sim": j.tr}, ("sim", j.tr), ("sim", j.va), j.off_sim, seed)
        rep = fitted.rep
        if hasattr(rep, "add_calibration"):  # the same model, calibrated on the real chip's LOS rows
            rep = type(rep).from_state(rep.get_state()).add_calibration(j.cal_rows)
        elif j.real_feats.budget is not None:  # the same model, with the real chip's LOS link budget
            rep = _make_rep(p, j.real_feats.budget)
            rep.fit(j.frame.iloc[j.tr])
        X = j.real_feats.get(rep, "real")
        h = fitted.predict_error(X, j.real_offset)
        e_real, cond = j.e_real, j.cond
        m = range_metrics(e_real, h, j.real_offset)
        per_cond = {c: range_metrics(e_real[cond == c], h[cond == c], j.real_offset) for c in sorted(set(cond))}
        r = {"pipeline": p.name, "model": p.model, "representation": p.representation, "calibration": p.calibration,
             "training_set": j.ts, **m, "per_condition": per_cond}
        prob = fitted.nlos_prob(X)
        if prob is not None:
            r["classifier"] = classifier_metrics(j.y_real, prob)
        return r


def _sim_to_real(ex, cfg, pipelines, feats, offsets, progress) -> dict:
    """Train on simulated DW1000 only, test on the real Kolakowski 2018 DW1000 rows.

    The real chip's antenna-delay offset (and LOS link budget) come from
    ``calibration_sessions`` LOS recordings, which are then left out of the evaluation.
    """
    s2r = cfg.sim_to_real
    real, reason = load_kolakowski(s2r.data_root)
    if real is None:
        return {"status": "skipped", "reason": reason}
    real = real.copy()
    real["_error"] = range_error(real)
    dev = s2r.train_device
    los_sessions = sorted(real.loc[real["condition"] == "los", "session"].astype(str).unique())
    gen = np.random.default_rng(child_seed(cfg.seed, "sim-to-real-calibration"))
    cal_sessions = sorted(str(x) for x in gen.choice(los_sessions, size=min(s2r.calibration_sessions, len(los_sessions) - 1), replace=False))
    is_cal = real["session"].astype(str).isin(cal_sessions).to_numpy()
    cal_rows = real[is_cal & (real["condition"] == "los").to_numpy()]
    real_offset = float(np.median(cal_rows["_error"]))
    need_budget = any(p.augment == "link_budget" for p in pipelines)
    real_budget = LinkBudgetFeatures.calibrate(cal_rows)[dev] if need_budget else None
    ev = np.flatnonzero(~is_cal)
    real_eval = real.iloc[ev].reset_index(drop=True)
    cond = real_eval["condition"].astype(str).to_numpy()
    e_real = real_eval["_error"].to_numpy()
    y_real = cond != "los"

    locs = list(cfg.campaign.locations)
    gen = np.random.default_rng(child_seed(cfg.seed, "sim-to-real-val"))
    val = [str(x) for x in gen.choice(locs, size=s2r.n_val, replace=False)]
    train = [x for x in locs if x not in val]
    results, training_sets = [], {}
    for ts in s2r.training_sets:
        t0 = time.perf_counter()
        if ts == "stock":
            frame = feats.frames[dev]
            off_sim = offsets[dev]
            budget = feats.budget
            cal = feats.calibration_frame
        else:
            setup, _ = kolakowski_calibrated_setup()
            frame = simulate_campaign(cfg.campaign, devices=[setup.device.id], setup=setup, progress=progress)
            frame["_error"] = range_error(frame)
            frame = frame.reset_index(drop=True)
            cal = calibration_frame(cfg.campaign, setup.device, setup=setup)
            off_sim = float(np.median(range_error(cal)))
            budget = LinkBudgetFeatures.calibrate(cal) if need_budget else None
        training_sets[ts] = {"rows": int(len(frame)), "calibration_offset_m": off_sim,
                             "simulate_s": round(time.perf_counter() - t0, 2)}
        if ts != "stock":
            training_sets[ts]["config"] = "configs/fitted/kolakowski2018_channel.yaml"
        idx = _rows_by_location(frame)
        shared = _SimToReal(ts=ts, seed=cfg.seed, frame=frame, sim_feats=_Features({"sim": frame}, budget, cal),
                            real_feats=_Features({"real": real_eval}, None if budget is None else {**budget, dev: real_budget}),
                            tr=_pick(idx, train), va=_pick(idx, val), off_sim=off_sim, real_offset=real_offset,
                            cal_rows=cal_rows, e_real=e_real, cond=cond, y_real=y_real)
        results += ex.map(_sim_to_real_fit, pipelines, shared=shared, progress=progress, desc=f"sim-to-real {ts}",
                          unit="fit")
    return {"status": "ok", "reason": reason, "train_device": dev, "n_eval_rows": int(ev.size),
            "eval_sessions": int(real_eval["session"].nunique()), "calibration_sessions": cal_sessions,
            "real_calibration_offset_m": real_offset, "real_link_budget_db": real_budget, "training_sets": training_sets,
            "conditions": {c: int((cond == c).sum()) for c in sorted(set(cond))}, "results": results}


# ---------------------------------------------------------------------------
# claims, report, figures
# ---------------------------------------------------------------------------
def _claims(matrix: list, cfg) -> dict:
    out = {}
    by = defaultdict(list)
    for c in matrix:
        by[c["pipeline"]].append(c)
    for name, cells in by.items():
        diag = [c["reduction"] for c in cells if c["train"] == c["test"]]
        off = [c for c in cells if c["train"] != c["test"]]
        out[name] = {
            "diagonal_reduction_mean": float(np.mean(diag)) if diag else None,
            "diagonal_reduction_range": [float(np.min(diag)), float(np.max(diag))] if diag else None,
            "off_diagonal_reduction_mean": float(np.mean([c["reduction"] for c in off])) if off else None,
            "off_diagonal_reduction_min": float(np.min([c["reduction"] for c in off])) if off else None,
            "off_diagonal_worse_than_uncorrected": int(sum(c["reduction"] < 0 for c in off)),
            "off_diagonal_corr_over_init_range": [float(min(c["corr_over_init"] for c in off)),
                                                 float(max(c["corr_over_init"] for c in off))] if off else None,
            "off_diagonal_pairs": len(off),
            "off_diagonal_all_at_least_15pct": bool(off) and all(c["reduction"] >= 0.15 for c in off),
        }
    return out


def run_evaluation(config_path: str | Path, out_dir: str | Path, *, quick: bool = False, progress: bool = True,
                   scheduler=None) -> dict:
    """Run the cross-platform evaluation and write ``report.json``, ``report.md`` and heatmaps.

    Parameters
    ----------
    config_path : path
        Experiment YAML (``configs/experiments/cross_platform.yaml``).
    out_dir : path
        Report directory; the generated campaign is cached under
        ``cache_dir`` of the config (relative to ``out_dir`` when relative, default
        ``out_dir/cache``).
    quick : bool
        Apply the config's ``quick`` overrides (small campaign, few splits, short training).
    progress : bool
        tqdm progress bars.
    scheduler : None, "local", "local:N", address or distributed.Client
        Where the fits run (:mod:`uwbml.distributed`): None in this process; otherwise each
        fit of the matrix, leave-one-environment-out, leave-one-device-out and sim-to-real is
        a unit on a dask cluster (seeded by its own key: the same report but ``runtime_s``).

    Returns
    -------
    dict
        The report (what ``report.json`` holds): ``matrix`` (one cell per pipeline and
        (train, test) device pair: ``model``, ``representation``, ``train``, ``test``,
        ``mu_init_m``, ``mu_corr_m``, ``reduction`` and more), ``classifiers``,
        ``claims``, ``leave_one_environment_out``, ``sim_to_real``, ``campaign``,
        ``splits``, ``runtime_s``.
    """
    from threadpoolctl import threadpool_limits

    # one core per fit (OpenMP / BLAS of the tree models and numpy): the harness is meant to
    # run beside other jobs, and spinning OpenMP teams on a shared machine are ~100x slower
    with threadpool_limits(limits=1):
        return _run(config_path, out_dir, quick=quick, progress=progress, scheduler=scheduler)


def _run(config_path, out_dir, *, quick: bool, progress: bool, scheduler=None) -> dict:
    from ..distributed import executor

    t_start = time.perf_counter()
    cfg = load_cross_platform_config(config_path)
    if quick:
        cfg = cfg.quick_version()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(cfg.cache_dir) if cfg.cache_dir else Path("cache")
    cache = cache if cache.is_absolute() else out / cache

    frame, meta = load_or_generate_campaign(cfg.campaign, cache, progress=progress)
    t_sim = time.perf_counter() - t_start
    frame["_error"] = range_error(frame)
    devices = list(cfg.campaign.devices)
    frames = {d: frame[frame["device"] == d].reset_index(drop=True) for d in devices}
    need_budget = any(p.augment == "link_budget" for p in cfg.pipelines)
    feats = _Features(frames, LinkBudgetFeatures.calibrate(meta["calibration_frame"]) if need_budget else None,
                      meta["calibration_frame"])
    index = {d: _rows_by_location(frames[d]) for d in devices}
    offsets = {d: float(meta["calibration_offsets_m"][d]) for d in devices}
    splits = location_splits(cfg.campaign.locations, cfg.splits.n_splits, n_test=cfg.splits.n_test,
                             n_val=cfg.splits.n_val, seed=cfg.seed)
    check_splits(splits)
    grid = _Grid(feats, index, offsets, devices, cfg.seed)

    with executor(scheduler) as ex:
        t0 = time.perf_counter()
        matrix, cls = _matrix(ex, grid, cfg.pipelines, splits, progress)
        t_matrix = time.perf_counter() - t0

        bounds = _information_bounds(cfg, frames, index, splits, offsets)

        t0 = time.perf_counter()
        lo_cfg = cfg.leave_one_environment_out
        loeo = _loeo(ex, grid, cfg, _select(cfg, lo_cfg.pipelines), progress) if lo_cfg.enabled else []
        t_loeo = time.perf_counter() - t0

        t0 = time.perf_counter()
        ld_cfg = cfg.leave_one_device_out
        lodo = _lodo(ex, grid, _select(cfg, ld_cfg.pipelines), splits, progress) if ld_cfg.enabled else []
        t_lodo = time.perf_counter() - t0

        t0 = time.perf_counter()
        s2r = (_sim_to_real(ex, cfg, _select(cfg, cfg.sim_to_real.pipelines), feats, offsets, progress)
               if cfg.sim_to_real.enabled else {"status": "skipped", "reason": "disabled in the config"})
        t_s2r = time.perf_counter() - t0

    report = {
        "name": cfg.name, "quick": quick, "config": str(config_path),
        "matrix": matrix, "classifiers": cls, "claims": _claims(matrix, cfg), "information_bounds": bounds,
        "leave_one_environment_out": loeo, "leave_one_device_out": lodo, "sim_to_real": s2r,
        "campaign": {"environments": list(cfg.campaign.environments), "n_locations": len(cfg.campaign.locations),
                     "links_per_location": cfg.campaign.links_per_location, "repeats": cfg.campaign.repeats,
                     "rows": meta["rows"], "calibration_offsets_m": offsets, "fingerprint": meta["fingerprint"],
                     "cached": meta["cached"], "parquet_bytes": meta.get("bytes"),
                     "conditions": {d: frames[d]["condition"].value_counts().to_dict() for d in devices},
                     "mean_abs_error_m": {d: float(np.mean(np.abs(frames[d]["_error"]))) for d in devices}},
        "splits": {**cfg.splits.model_dump(), "splits": [{"train": list(s.train), "val": list(s.val), "test": list(s.test)} for s in splits]},
        "pipelines": [p.model_dump(mode="json") for p in cfg.pipelines],
        "runtime_s": {"simulate": t_sim, "matrix": t_matrix, "loeo": t_loeo, "lodo": t_lodo, "sim_to_real": t_s2r},
    }
    figs = heatmaps(matrix, devices, out / "figures")
    report["figures"] = figs
    report["runtime_s"]["total"] = time.perf_counter() - t_start
    report = jsonable(report)
    Report("cross_platform", report, markdown(report, devices)).write(out)
    return report


def _select(cfg: CrossPlatformConfig, names) -> list[PipelineSpec]:
    return [p for p in cfg.pipelines if names is None or p.name in names]

