"""The closed diagnosis loop (issue 3, section 2 steps 3-4): find, trace, add, repeat.

:func:`diagnose` starts from the geometry-only model (predicted = true distance),
so the residual is ``measured - true``.  Each step

1. ranks the candidate covariates of the current residual
   (:func:`uwbml.diagnosis.structure.rank_covariates`) and stops when none
   ``explains`` a significant share;
2. fits the library effects (:func:`uwbml.diagnosis.attribution.fit_best_effect`)
   with the top explaining covariates, and stops when the chosen fit does not
   lower the group-CV RMSE below the zero-offset baseline;
3. scores the step out of sample: the chosen effect is refitted on the training
   groups of every fold (the same :func:`cv_groups` groups, never random rows) and
   predicts the held-out groups; the step's metrics are those of ``measured - true``
   minus the sum of every step's held-out predictions so far;
4. subtracts the full-data fit's prediction from the residual and repeats.

Rows without ground truth (or without a measurement) are counted in
``report["excluded_rows"]`` and left out of the residual analysis.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
from sklearn.model_selection import GroupKFold

from uwbml.io.derived import range_error_m
from uwbml.rng import RNGLike, as_generator

from .attribution import (
    GROUND_GAMMAS,
    EffectFit,
    _column,
    _fit_flexible,
    _ground_shift_m,
    _library,
    _predict_flexible,
    _prepare,
    fit_best_effect,
)
from .structure import candidate_covariates, cv_groups, rank_covariates

__all__ = ["diagnose", "metrics", "model_effects", "TOP_COVARIATES", "REMAINING_TOP"]

#: explaining covariates handed to fit_best_effect per step
TOP_COVARIATES = 3
#: rows of ``remaining_structure``
REMAINING_TOP = 10


def metrics(err: np.ndarray) -> dict[str, float]:
    """RMSE, MAE and 95th percentile of |err| (m)."""
    e = np.asarray(err, dtype=float)
    return {
        "rmse_m": float(np.sqrt(np.mean(e**2))),
        "mae_m": float(np.mean(np.abs(e))),
        "p95_abs_m": float(np.quantile(np.abs(e), 0.95)),
    }


def _cv_predict(df: pd.DataFrame, y: np.ndarray, fit: EffectFit, folds) -> np.ndarray:
    """Held-out predictions of ``fit``'s effect, refitted on each fold's training groups."""
    pred = np.zeros(len(y))
    if fit.effect.startswith("flexible:"):
        x = _column(df, fit.effect.split(":", 1)[1])
        for tr, te in folds:
            pred[te] = _predict_flexible(_fit_flexible(x, y, tr), x)[te]
        return pred
    f = _prepare(df)
    shifts = {g: _ground_shift_m(f, g) for g in GROUND_GAMMAS} if fit.effect == "ground_two_ray" else {}
    for effect, covs, fit_fn, predict in _library(f, shifts):
        if effect == fit.effect and list(covs) == list(fit.covariates):
            for tr, te in folds:
                pred[te] = np.asarray(predict(fit_fn(f, y, tr), f), dtype=float)[te]
            return pred
    raise RuntimeError(f"effect {fit.effect!r} with covariates {fit.covariates} is not in the library")


_OFFSET_KEYS = {"anchor_id": "per_anchor_m", "tag_id": "per_tag_m", "device": "per_device_m"}


def model_effects(steps: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Steps as simulator effect-registry entries (``{"name", "params"}``) where a mapping exists.

    ``constant_offset`` (global / per anchor / tag / device) maps to the registry's
    ``constant_offset`` and a global ``range_scale`` ``k`` to ``scale_error`` with
    ``factor = 1 + k``; anything else is ``{"name": effect, "unmapped": True, "params": ...}``.
    """
    out: list[dict[str, Any]] = []
    for s in steps:
        eff, covs, p = s["effect"], s["covariates"], s["params"]
        if eff == "constant_offset" and not covs and "offset" in p:
            out.append({"name": "constant_offset", "params": {"offset_m": float(p["offset"])}})
        elif eff == "constant_offset" and len(covs) == 1 and covs[0] in _OFFSET_KEYS and "offsets" in p:
            out.append(
                {"name": "constant_offset",
                 "params": {_OFFSET_KEYS[covs[0]]: {str(k): float(v) for k, v in p["offsets"].items()}}}
            )
        elif eff == "range_scale" and "k_per_level" not in p:
            out.append({"name": "scale_error", "params": {"factor": 1.0 + float(p["k"])}})
        else:
            out.append({"name": eff, "unmapped": True, "params": p})
    return out


def _remaining(ranked: pd.DataFrame | None) -> list[dict[str, Any]]:
    if ranked is None or ranked.empty:
        return []
    top = ranked.sort_values("r2_oos", ascending=False).head(REMAINING_TOP)
    return [
        {"covariate": str(r.covariate), "score": float(r.r2_oos), "explains": bool(r.explains)}
        for r in top.itertuples()
    ]


def _excluded(df: pd.DataFrame, y: np.ndarray) -> dict[str, Any]:
    meas = pd.to_numeric(df["measured_distance_m"], errors="coerce").to_numpy(float)
    no_meas = ~np.isfinite(meas)
    no_truth = ~np.isfinite(y) & ~no_meas
    reasons = {}
    if no_truth.any():
        reasons["no ground truth (true_distance_m and positions unknown)"] = int(no_truth.sum())
    if no_meas.any():
        reasons["no measured_distance_m"] = int(no_meas.sum())
    return {"count": int((no_truth | no_meas).sum()), "reasons": reasons}


def _with_session_time(df: pd.DataFrame) -> pd.DataFrame:
    """Add ``time_in_session_s`` (time since the session's first row) when sessions differ.

    Absolute ``time_s`` of a held-out session lies outside the training sessions'
    range, so a drift that restarts with every session cannot be found by session CV
    from ``time_s`` alone.
    """
    if "time_s" not in df.columns or "session" not in df.columns or df["session"].nunique() < 2:
        return df
    t = pd.to_numeric(df["time_s"], errors="coerce")
    return df.assign(time_in_session_s=t - t.groupby(df["session"].astype(str)).transform("min"))


def diagnose(
    df: pd.DataFrame,
    *,
    max_steps: int = 5,
    groups: str | None = None,
    rng: RNGLike = 0,
    penalty_m: float = 0.002,
    n_permutations: int = 20,
    n_splits: int = 5,
) -> dict[str, Any]:
    """Run the find-trace-add loop on measured ranges with ground truth.

    Parameters
    ----------
    df : pandas.DataFrame
        Data-contract rows (``measured_distance_m`` plus ``true_distance_m`` or
        anchor/tag positions; any extra columns are candidate covariates).
    max_steps : int
        Most effects added.
    groups : str or None
        CV group column (:func:`cv_groups`); ``None``: ``session``, else tag geometry.
    rng : Generator, int or None
        Seeds the rankings' permutations and subsamples.
    penalty_m : float
        Parsimony penalty per parameter passed to :func:`fit_best_effect`.
    n_permutations, n_splits : int
        Permutations of the ranking's null and GroupKFold folds.

    Returns
    -------
    dict
        The ``report.json`` shape of issue 3: ``n_rows``, ``target``
        (``"range_error_m"``), ``baseline``, ``steps`` (effect, covariates, params,
        explained, rmse_m, mae_m, p95_abs_m, plus cv/r2 diagnostics), ``final``,
        ``remaining_structure`` ({covariate, score = r2_oos}), and also
        ``excluded_rows``, ``model_effects``, ``stop_reason``, ``cv_groups``.
        Key ``_trace`` (not JSON; dropped by the report writer) holds the kept
        row index and the residual before each step and after the last, for figures.

    Raises
    ------
    ValueError
        No ``measured_distance_m``, no row with ground truth, every covariate
        constant, or fewer than 2 CV groups.
    """
    if max_steps < 0:
        raise ValueError(f"max_steps must be >= 0, got {max_steps}")
    if "measured_distance_m" not in df.columns:
        raise ValueError("diagnose needs a measured_distance_m column (data contract)")
    gen = as_generator(rng)
    y_all = range_error_m(df)
    ok = np.isfinite(y_all)
    excluded = _excluded(df, y_all)
    if not ok.any():
        raise ValueError(
            f"no row has both a measurement and ground truth ({len(df)} rows, "
            f"excluded: {excluded['reasons']}); fill true_distance_m or anchor/tag positions"
        )
    work = _with_session_time(df.loc[ok])
    y = y_all[ok]
    cands, _ = candidate_covariates(work.assign(range_error_m=y))
    if cands.shape[1] == 0:
        raise ValueError(
            f"every covariate is constant over the {len(work)} rows with ground truth: nothing can "
            "explain the residual (need varying anchors, tags, sessions, geometry, power or time)"
        )
    gcol = groups or "session"
    codes, how = cv_groups(work, gcol)
    n_groups = np.unique(codes).size
    folds = list(GroupKFold(n_splits=min(n_splits, n_groups)).split(y, groups=codes))

    baseline = metrics(y)
    resid = y.copy()
    oos_total = np.zeros(len(y))
    trace = [resid.copy()]
    steps: list[dict[str, Any]] = []
    ranked = None
    stop = f"max_steps={max_steps} reached"
    for _ in range(max_steps):
        ranked = rank_covariates(work.assign(range_error_m=resid), groups=gcol, rng=gen,
                                 n_permutations=n_permutations, n_splits=n_splits)
        expl = ranked[ranked["explains"]]
        if expl.empty:
            stop = "no remaining covariate explains a significant share of the residual"
            break
        top = [str(c) for c in expl["covariate"].head(TOP_COVARIATES)]
        fit = fit_best_effect(work, resid, groups=groups, top_covariates=top, penalty_m=penalty_m,
                              rng=gen, n_splits=n_splits)
        if not fit.cv_rmse_m < fit.baseline_cv_rmse_m:
            stop = (f"best fit ({fit.effect}) does not lower the CV RMSE "
                    f"({fit.cv_rmse_m:.4g} >= {fit.baseline_cv_rmse_m:.4g} m)")
            break  # the ranking above is still the remaining structure
        oos_total += _cv_predict(work, resid, fit, folds)
        resid = resid - fit.predict(work)
        trace.append(resid.copy())
        steps.append(
            {"effect": fit.effect, "covariates": list(fit.covariates), "params": fit.params,
             "explained": fit.explained, **metrics(y - oos_total),
             "top_covariate": top[0], "top_r2_oos": float(expl["r2_oos"].iloc[0]),
             "cv_rmse_m": fit.cv_rmse_m, "cv_rmse_before_m": fit.baseline_cv_rmse_m,
             "n_params": fit.n_params}
        )
    else:
        if max_steps > 0:
            ranked = rank_covariates(work.assign(range_error_m=resid), groups=gcol, rng=gen,
                                     n_permutations=n_permutations, n_splits=n_splits)
    if ranked is None:  # max_steps == 0
        ranked = rank_covariates(work.assign(range_error_m=resid), groups=gcol, rng=gen,
                                 n_permutations=n_permutations, n_splits=n_splits)

    final = {k: steps[-1][k] for k in ("rmse_m", "mae_m", "p95_abs_m")} if steps else dict(baseline)
    return {
        "n_rows": int(len(work)),
        "target": "range_error_m",
        "baseline": baseline,
        "steps": steps,
        "final": final,
        "remaining_structure": _remaining(ranked),
        "excluded_rows": excluded,
        "model_effects": model_effects(steps),
        "stop_reason": stop,
        "cv_groups": how,
        "_trace": {"index": work.index, "residuals": trace},
    }
