"""CIR-level diagnosis: measured CIRs against CIRs simulated for the same setup.

The residual-level diagnosis (:mod:`uwbml.diagnosis.loop`) asks what the
simulator lacks in the *ranges*; this module asks what it lacks in the *channel
impulse responses* (issue 3, "CIR level"):

1. :func:`cir_level_features` reduces every CIR (measured or simulated, the
   same code path) to six scale-free shape features, :data:`CIR_LEVEL_FEATURES`,
   and thirteen receiver-level ones (:data:`CIR_ALL_FEATURES` is both);
2. :func:`simulate_matching` simulates, for every measured row, a CIR for the
   same device, geometry and condition;
3. :func:`compare_cir_features` measures how far the two feature distributions
   are apart: a 1-D Wasserstein distance per feature, normalised by the
   measured feature's IQR, their mean as the headline ``distance``, and the
   cross-validated AUC of a classifier that tries to tell the two apart
   (0.5: indistinguishable; folds of whole sessions,
   :mod:`uwbml.diagnosis.cir_twosample`);
4. :func:`cir_sensitivity` perturbs channel, obstacle, geometry and device
   parameters (:data:`DEFAULT_PARAMETERS`) one at a time and ranks them by how
   much they move that distance;
5. :func:`fit_cir_configuration` searches the top-ranked parameters by
   coordinate descent on one half of the sessions and reports the distance
   before and after on the other (held-out) half;
6. the CIR-level loop (:func:`~uwbml.diagnosis.cir_loop.run_cir_loop`,
   issue 13 item 5) starts from that fit: the classifier's most important
   feature is traced to candidate simulator effects
   (:mod:`uwbml.diagnosis.cir_effects`), the best fitted one is added, and so
   on, every step reported on the held-out sessions;
7. :func:`cir_level_report` runs it all and returns the JSON-able
   ``"cir_level"`` section of the diagnosis report.

A configuration is a :class:`CirSetup` (channel config, obstacle materials,
condition mapping, device profile, default node height); a change to it is a
flat mapping of *override keys* to values (see :meth:`CirSetup.with_overrides`),
so fitted configurations are plain JSON.  The features live in
:mod:`uwbml.features.cir_shape`, the setup, :func:`simulate_matching` and the
parameter list in :mod:`uwbml.diagnosis.cir_setup` (re-exported here).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from ..errors import InvalidValueError
from ..features.cir_shape import (
    CIR_ALL_FEATURES,
    CIR_LEVEL_FEATURES,
    check_cir_frame,
    cir_level_features,
)
from ..reporting import jsonable
from ..rng import RNGLike, as_generator
from .cir_loop import resolve_overrides, run_cir_loop, sampling_floor
from .cir_setup import (
    DEFAULT_CONDITION_MAP,
    DEFAULT_PARAMETERS,
    CirParameter,
    CirSetup,
    sim_conditions,
    simulate_matching,
)
from .cir_twosample import classifier_test, wasserstein_table

__all__ = [
    "CIR_ALL_FEATURES",
    "CIR_LEVEL_FEATURES",
    "DEFAULT_CONDITION_MAP",
    "DEFAULT_PARAMETERS",
    "CirParameter",
    "CirSetup",
    "cir_level_features",
    "compare_cir_features",
    "simulate_matching",
    "cir_sensitivity",
    "fit_cir_configuration",
    "split_sessions",
    "cir_level_report",
]

# ---------------------------------------------------------------------------
# two-sample comparison
# ---------------------------------------------------------------------------
def compare_cir_features(
    measured_feats: pd.DataFrame,
    simulated_feats: pd.DataFrame,
    *,
    features: Sequence[str] = CIR_ALL_FEATURES,
    classifier: bool = True,
    per_condition: bool = True,
    rng: RNGLike = 0,
    row_folds: bool = True,
) -> dict:
    """Two-sample distances between measured and simulated CIR features.

    Parameters
    ----------
    measured_feats, simulated_feats : DataFrame
        Outputs of :func:`cir_level_features`.
    features : sequence of str
    classifier : bool
        Also fit the classifier two-sample test (slower).
    per_condition : bool
        Repeat everything per ``condition`` present in both frames.
    rng : Generator, int or None
        Seeds the cross-validation split and the classifier.
    row_folds : bool
        Also the row-fold AUC (``auc_rows``; not repeated per condition).

    Returns
    -------
    dict
        ``n_measured``, ``n_simulated``; ``wasserstein`` (per feature, in the
        feature's unit); ``wasserstein_normalised`` (divided by the measured
        feature's IQR, the pooled IQR or std where that is 0:
        :func:`~uwbml.diagnosis.cir_twosample.wasserstein_table`); ``scale`` (that divisor);
        ``distance`` (mean of the normalised distances: 0 identical, ~1 shifted
        by an IQR); ``auc`` (5-fold cross-validated ROC AUC of a gradient-
        boosted classifier telling measured from simulated rows, folds of
        whole sessions when the frames have a ``session`` column -- see
        :mod:`uwbml.diagnosis.cir_twosample` for why: 0.5 means
        indistinguishable, 1 perfectly separable; NaN if not computed or fewer
        than 10 rows a side); ``auc_rows`` (the same with folds of random
        rows, which a static channel per session inflates towards 1);
        ``per_condition`` (the same per condition);
        ``condition_distance`` (mean of the per-condition distances, each
        normalised by that condition's IQRs; ``distance`` where there are no
        conditions).  Pooling the conditions can hide a mismatch (a simulated
        LOS set that looks like measured NLOS still matches the pooled
        distribution), so :func:`cir_sensitivity` and
        :func:`fit_cir_configuration` score ``condition_distance``.
    """
    missing = [f for f in features if f not in measured_feats.columns or f not in simulated_feats.columns]
    if missing:
        raise InvalidValueError(f"features {missing} are not columns of both frames; compute them with cir_level_features")
    seed = int(as_generator(rng).integers(2**31 - 1))
    out: dict[str, Any] = {"n_measured": int(len(measured_feats)), "n_simulated": int(len(simulated_feats))}
    out.update(wasserstein_table(measured_feats, simulated_feats, features))
    test = classifier_test(measured_feats, simulated_feats, features, seed=seed, row_folds=row_folds) if classifier else {}
    out["auc"] = test.get("auc", float("nan"))
    out["auc_rows"] = test.get("auc_rows", float("nan"))
    if per_condition and "condition" in measured_feats.columns and "condition" in simulated_feats.columns:
        out["per_condition"] = {}
        for cond in sorted(set(measured_feats["condition"]) & set(simulated_feats["condition"])):
            m = measured_feats[measured_feats["condition"] == cond]
            s = simulated_feats[simulated_feats["condition"] == cond]
            out["per_condition"][str(cond)] = compare_cir_features(
                m, s, features=features, classifier=classifier, per_condition=False, rng=seed, row_folds=False
            )
        d = [v["distance"] for v in out["per_condition"].values() if np.isfinite(v["distance"])]
        out["condition_distance"] = float(np.mean(d)) if d else out["distance"]
    else:
        out["condition_distance"] = out["distance"]
    return out


def _distance(meas_feats, frame, setup, rng, classifier=False, range_errors=False, features=CIR_ALL_FEATURES):
    """:func:`compare_cir_features` of ``frame`` against its simulation under ``setup``
    (with ``range_errors``, also the range errors of the same simulation)."""
    sim = simulate_matching(frame, setup=setup, rng=rng)
    out = compare_cir_features(meas_feats, cir_level_features(sim), features=features, classifier=classifier, rng=rng)
    if range_errors:
        out["range_error"] = range_error_comparison(frame, sim)
    return out


def range_error_comparison(measured: pd.DataFrame, simulated: pd.DataFrame) -> dict:
    """Measured vs simulated range error (``measured - true``, m) per condition.

    Per condition: the median of each, and the 1-D Wasserstein distance between the
    two error distributions (m); ``"all"`` pools the rows.  The simulated rows are
    :func:`simulate_matching`'s (same geometry and condition label).
    """
    from scipy.stats import wasserstein_distance

    def err(f):
        return pd.to_numeric(f["measured_distance_m"], errors="coerce").to_numpy(float) - \
            pd.to_numeric(f["true_distance_m"], errors="coerce").to_numpy(float)

    em, es = err(measured), err(simulated)
    cm = measured["condition"].astype(str).to_numpy() if "condition" in measured.columns else np.full(len(em), "all")
    cs = simulated["condition"].astype(str).to_numpy() if "condition" in simulated.columns else np.full(len(es), "all")
    out = {}
    for c in [*sorted(set(cm)), "all"]:
        a = em[np.isfinite(em) & ((cm == c) | (c == "all"))]
        b = es[np.isfinite(es) & ((cs == c) | (c == "all"))]
        if a.size and b.size:
            out[c] = {"measured_median_m": float(np.median(a)), "simulated_median_m": float(np.median(b)),
                      "wasserstein_m": float(wasserstein_distance(a, b)), "n_measured": int(a.size), "n_simulated": int(b.size)}
    return out


def _score(meas_feats, frame, setup, rng) -> float:
    """The objective of the sensitivity and the fit: the per-condition distance of the six
    channel-shape features (the receiver-level ones are the CIR-level loop's)."""
    return _distance(meas_feats, frame, setup, rng, features=CIR_LEVEL_FEATURES)["condition_distance"]


def _applicable(params, setup, frame) -> list[CirParameter]:
    conds = set(sim_conditions(frame))
    out = []
    for p in params:
        if (".@nlos" in p.key or p.key == "condition_map.nlos") and "nlos" not in conds:
            continue
        if p.key.startswith("material.ndp") and "ndp" not in set(setup.condition_map.get(c, c) for c in conds):
            continue
        out.append(p)
    return out


def _frame_device(frame) -> str | None:
    return str(frame["device"].iloc[0]) if "device" in frame.columns else None


def cir_sensitivity(
    frame: pd.DataFrame,
    *,
    parameters: Sequence[CirParameter] | None = None,
    setup: CirSetup | None = None,
    rng: RNGLike = 0,
    progress: bool | None = None,
) -> list[dict]:
    """Rank channel/device parameters by how much they move the CIR distance.

    Each parameter is set to each of its perturbed values
    (:meth:`CirParameter.values`) with everything else at ``setup``, and
    scored by the ``condition_distance`` of :func:`compare_cir_features`; the
    simulation is redrawn with the *same* seed for every value (common random
    numbers), so the differences are the parameter's, not the noise's.

    Parameters
    ----------
    frame : DataFrame
        Measured data-contract rows with CIRs.
    parameters : sequence of CirParameter, optional
        Default :data:`DEFAULT_PARAMETERS` (those that apply to the frame's
        conditions).
    setup : CirSetup, optional
        The configuration perturbed (default: :class:`CirSetup`).
    rng : Generator, int or None
    progress : bool or None
        tqdm progress bar (None: only on a terminal).

    Returns
    -------
    list of dict, most influential first
        ``parameter``, ``base_value``, ``base_distance``, ``values``,
        ``distances`` (one per value), ``effect`` (largest ``|distance -
        base_distance|``), ``best_value`` / ``best_distance`` (lowest
        distance, base included), ``improvement`` (``base_distance -
        best_distance``) and ``note``.  Sorted by ``improvement`` (how much
        the parameter moves the distance towards the measurement), ties by
        ``effect``.
    """
    from tqdm.auto import tqdm

    setup = setup or CirSetup()
    seed = int(as_generator(rng).integers(2**31 - 1))
    meas = cir_level_features(frame)
    dev_id = _frame_device(frame)
    params = _applicable(parameters or DEFAULT_PARAMETERS, setup, frame)
    base = _score(meas, frame, setup, seed)
    results = []
    for p in tqdm(params, desc="CIR sensitivity", disable=None if progress is None else not progress, leave=False):
        current = setup.get(p.key, dev_id)
        values = p.values(current)
        dists = [_score(meas, frame, setup.with_overrides({p.key: v}, dev_id), seed) for v in values]
        d = np.array(dists, dtype=float)
        best = int(np.nanargmin(d)) if np.isfinite(d).any() else None
        improves = best is not None and d[best] < base
        results.append({
            "parameter": p.key,
            "base_value": _plain(current),
            "base_distance": float(base),
            "values": [_plain(v) for v in values],
            "distances": [float(x) for x in d],
            "effect": float(np.nanmax(np.abs(d - base))) if np.isfinite(d).any() else float("nan"),
            "best_value": _plain(values[best]) if improves else _plain(current),
            "best_distance": float(d[best]) if improves else float(base),
            "improvement": float(base - d[best]) if improves else 0.0,
            "note": p.note,
        })
    # rank by how far the parameter moves the distance *towards* the measurement, then by how
    # far it moves it at all (a parameter that only makes things worse is not the diagnosis)
    results.sort(key=lambda r: (-r["improvement"], -r["effect"] if np.isfinite(r["effect"]) else np.inf))
    return results


def _plain(v):
    if isinstance(v, (np.floating, float)):
        return float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    return v


def split_sessions(frame: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks (fit, held-out) splitting the sessions of each condition in two.

    Sessions (one static geometry each in Kolakowski 2018) are sorted within
    their condition and dealt alternately to the two halves, so both halves see
    every condition and no geometry is in both.  With fewer than two sessions
    in a condition, its rows go to both halves.
    """
    sess = frame["session"].astype(str).to_numpy() if "session" in frame.columns else np.full(len(frame), "s")
    cond = sim_conditions(frame)
    first = pd.DataFrame({"s": sess, "c": cond}).drop_duplicates("s")
    fit_s, test_s = set(), set()
    for _, g in first.groupby("c"):
        names = sorted(g["s"])
        if len(names) < 2:
            fit_s.update(names)
            test_s.update(names)
            continue
        fit_s.update(names[0::2])
        test_s.update(names[1::2])
    return np.isin(sess, list(fit_s)), np.isin(sess, list(test_s))


def fit_cir_configuration(
    frame: pd.DataFrame,
    *,
    parameters: Sequence[CirParameter] | None = None,
    setup: CirSetup | None = None,
    sensitivity: list[dict] | None = None,
    top_k: int = 4,
    rounds: int = 2,
    holdout: bool = True,
    rng: RNGLike = 0,
    progress: bool | None = None,
) -> dict:
    """Coordinate descent over the most influential parameters, scored on held-out sessions.

    The search runs on the fit half of :func:`split_sessions` (all rows if
    ``holdout=False``): the ``top_k`` parameters of the sensitivity ranking
    are visited in rank order, each set to the best of its candidate values
    (its perturbed values around the current setting; the step is halved in
    later rounds) if that lowers the ``condition_distance``; ``rounds``
    sweeps.  The
    before/after comparison is then made on the held-out half.

    Returns
    -------
    dict
        ``overrides`` (key -> value, JSON-able), ``history`` (accepted
        steps), ``fit_distance_before``/``fit_distance_after``,
        ``fit_sessions``/``test_sessions``, ``before``/``after``
        (:func:`compare_cir_features` on the held-out rows) and
        ``sensitivity`` (the ranking used).
    """
    from tqdm.auto import tqdm

    setup = setup or CirSetup()
    seed = int(as_generator(rng).integers(2**31 - 1))
    dev_id = _frame_device(frame)
    fit_m, test_m = split_sessions(frame) if holdout else (np.ones(len(frame), bool), np.ones(len(frame), bool))
    fit_f, test_f = frame[fit_m], frame[test_m]
    if sensitivity is None:
        sensitivity = cir_sensitivity(fit_f, parameters=parameters, setup=setup, rng=seed, progress=progress)
    by_key = {p.key: p for p in (parameters or DEFAULT_PARAMETERS)}
    # the top_k by improvement (what lowers the distance most) and the top_k by effect (what
    # moves it most: one that only worsens it alone may still help in combination)
    ranked = [r for r in sensitivity if r["parameter"] in by_key and r["effect"] > 0]
    gain = [r["parameter"] for r in ranked if r.get("improvement", 0.0) > 0][:top_k]
    moves = [r["parameter"] for r in sorted(ranked, key=lambda r: -r["effect"])][:top_k]
    keys = list(dict.fromkeys(gain + moves))
    top = [by_key[k] for k in keys]
    meas_fit = cir_level_features(fit_f)
    overrides: dict[str, Any] = {}
    current = setup
    best = _score(meas_fit, fit_f, current, seed)
    start = best
    history = []
    steps = [(r, p) for r in range(rounds) for p in top]
    for r, p in tqdm(steps, desc="CIR fit", disable=None if progress is None else not progress, leave=False):
        now = current.get(p.key, dev_id)
        for v in p.candidates(now, fine=r > 0):
            cand = current.with_overrides({p.key: v}, dev_id)
            d = _score(meas_fit, fit_f, cand, seed)
            if d < best - 1e-9:
                best, now_best = d, v
                current, overrides[p.key] = cand, _plain(v)
                history.append({"round": r, "parameter": p.key, "value": _plain(now_best), "distance": float(d)})
    setup_after = setup.with_overrides(overrides, dev_id)
    meas_test = cir_level_features(test_f)
    before = _distance(meas_test, test_f, setup, seed + 1, classifier=True, range_errors=True)
    after = _distance(meas_test, test_f, setup_after, seed + 1, classifier=True, range_errors=True)
    sess = frame["session"].astype(str) if "session" in frame.columns else pd.Series(["s"] * len(frame))
    return {
        "overrides": overrides,
        "history": history,
        "fit_distance_before": float(start),
        "fit_distance_after": float(best),
        "fit_sessions": sorted(set(sess[fit_m])),
        "test_sessions": sorted(set(sess[test_m])),
        "before": before,
        "after": after,
        "sensitivity": sensitivity,
    }


# ---------------------------------------------------------------------------
# the report section
# ---------------------------------------------------------------------------
def _subsample(frame: pd.DataFrame, n: int, rng: np.random.Generator) -> pd.DataFrame:
    """About ``n`` rows: each row kept with probability ``n / len(frame)``, so every session
    keeps (in expectation) the same share of its rows and no geometry drops out."""
    if len(frame) <= n:
        return frame
    keep = rng.random(len(frame)) < n / len(frame)
    return frame[keep]


#: loop settings of the report: quick (the test suite, well under a minute on two cores) and full
_QUICK_LOOP = {"max_steps": 4, "top_features": 1, "importance_repeats": 1, "folds": 3, "fallback": False}
_FULL_LOOP = {"max_steps": 16, "top_features": 3, "importance_repeats": 3, "folds": 5, "fallback": True}


def cir_level_report(
    frame: pd.DataFrame,
    *,
    quick: bool = False,
    rng: RNGLike = 0,
    setup: CirSetup | None = None,
    parameters: Sequence[CirParameter] | None = None,
    max_rows: int | None = None,
    progress: bool | None = None,
) -> dict:
    """The ``"cir_level"`` section of the diagnosis report.

    Parameters
    ----------
    frame : DataFrame
        Measured data-contract rows with CIRs.
    quick : bool
        Subsample to ~900 rows, fit the top 3 parameters in one sweep and run
        at most 4 loop steps tracing the top feature only (well under a minute
        on two cores); otherwise all rows, top 5, two sweeps, up to 16 loop
        steps tracing the top 3 features (about 10 minutes on Kolakowski 2018).
    rng : Generator, int or None
    setup : CirSetup, optional
        Starting configuration (the simulator's defaults).
    parameters : sequence of CirParameter, optional
    max_rows : int, optional
        Override the row budget.
    progress : bool or None

    Returns
    -------
    dict (JSON-able; NaN written as None)
        ``n_measured``, ``n_simulated``, ``device``, ``features``
        (:data:`CIR_ALL_FEATURES`), ``condition_map``, ``before`` / ``after``
        (held-out comparison of the starting setup and of the loop's final
        setup: ``wasserstein``, ``wasserstein_normalised``, ``distance``,
        ``auc`` (session folds), ``auc_rows``, ``per_condition``,
        ``range_error``), ``after_fit`` (the same after the one-parameter fit
        alone), ``sensitivity`` (ranking), ``fit`` (its history),
        ``fit_overrides``, ``overrides`` (the fit's and the loop's: with
        ``condition_map`` they reproduce the final setup from
        :class:`CirSetup`), ``loop`` (:func:`~uwbml.diagnosis.cir_loop.run_cir_loop`'s
        ``steps``, ``goal``, ``features``, ``stop_reason``, and
        ``sampling_floor``: :func:`~uwbml.diagnosis.cir_loop.sampling_floor`
        of the final setup on the held-out rows), ``runtime_s``.

    Raises
    ------
    ValueError
        The frame has no CIR columns.
    """
    t0 = time.perf_counter()
    check_cir_frame(frame)
    gen = as_generator(rng)
    seed = int(gen.integers(2**31 - 1))
    budget = max_rows if max_rows is not None else (900 if quick else len(frame))
    sub = _subsample(frame.reset_index(drop=True), budget, np.random.default_rng(seed))
    setup = setup or CirSetup()
    dev_id = _frame_device(sub)
    fit = fit_cir_configuration(
        sub, parameters=parameters, setup=setup, top_k=3 if quick else 5, rounds=1 if quick else 2, rng=seed,
        progress=progress,
    )
    # the CIR-level loop (issue 13 item 5) starts where the one-parameter fit ended, on the
    # same split; its final setup is the report's "after"
    fit_m, test_m = split_sessions(sub)
    start_ov = resolve_overrides(setup, fit["overrides"], dev_id)
    loop = run_cir_loop(
        sub, fit_mask=fit_m, test_mask=test_m, setup=setup.with_overrides(start_ov, dev_id), rng=seed,
        progress=progress, **(_QUICK_LOOP if quick else _FULL_LOOP),
    )
    overrides = dict(start_ov)
    for key, value in loop["overrides"].items():
        overrides.pop(key, None)
        overrides[key] = value
    test_f = sub[test_m]
    after = _distance(cir_level_features(test_f), test_f, loop["setup"], seed + 1, classifier=True, range_errors=True)
    floor = sampling_floor(test_f, loop["setup"], draws=1 if quick else 2, rng=seed)
    devices = sorted(set(sub["device"].astype(str))) if "device" in sub.columns else []
    strip = ("n_measured", "n_simulated")
    out = {
        "n_measured": fit["before"]["n_measured"],
        "n_simulated": fit["before"]["n_simulated"],
        "n_rows_used": int(len(sub)),
        "device": devices[0] if len(devices) == 1 else devices,
        "features": list(CIR_ALL_FEATURES),
        "condition_map": dict(setup.condition_map),
        "quick": bool(quick),
        "heldout_sessions": fit["test_sessions"],
        "fit_sessions": fit["fit_sessions"],
        "before": {k: v for k, v in fit["before"].items() if k not in strip},
        "sensitivity": [{k: r[k] for k in ("parameter", "improvement", "effect", "base_value", "best_value",
                                           "base_distance", "best_distance", "note")}
                        for r in fit["sensitivity"]],
        "overrides": overrides,
        "fit": {k: fit[k] for k in ("history", "fit_distance_before", "fit_distance_after")},
        "fit_overrides": start_ov,
        "after_fit": {k: v for k, v in fit["after"].items() if k not in strip},
        "after": {k: v for k, v in after.items() if k not in strip},
        "n_simulated_after": after["n_simulated"],
        "loop": {k: loop[k] for k in ("steps", "goal", "features", "stop_reason")} | {"sampling_floor": floor},
    }
    out["runtime_s"] = float(time.perf_counter() - t0)
    return jsonable(out)
