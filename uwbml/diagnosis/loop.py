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

from .attribution import fit_best_effect
from .model import RangeModel, effect_spec, model_covariates, predict_offsets, simulated_errors
from .structure import candidate_covariates, cv_groups, rank_covariates

__all__ = ["diagnose", "metrics", "model_effects", "TOP_COVARIATES", "REMAINING_TOP"]

#: explaining covariates handed to fit_best_effect per step
TOP_COVARIATES = 3
#: rows of ``remaining_structure``
REMAINING_TOP = 10
#: when no single covariate explains, a library effect is still added if it lowers the
#: group-CV RMSE by at least this fraction (structure in a combination of covariates,
#: e.g. the ground two-ray term of heights and distance)
LIBRARY_MIN_GAIN = 0.03
#: every step must lower the group-CV RMSE of the residual by at least this fraction
#: (i.e. explain about 4 % of the remaining variance): the parsimony floor that stops
#: the loop adding ever smaller tabulated corrections
MIN_STEP_GAIN = 0.02


def metrics(err: np.ndarray) -> dict[str, float]:
    """RMSE, MAE and 95th percentile of |err| (m)."""
    e = np.asarray(err, dtype=float)
    return {
        "rmse_m": float(np.sqrt(np.mean(e**2))),
        "mae_m": float(np.mean(np.abs(e))),
        "p95_abs_m": float(np.quantile(np.abs(e), 0.95)),
    }


def model_effects(model: RangeModel) -> list[dict[str, Any]]:
    """The model's effects list (registry specs), as written to ``model.yaml``."""
    return [dict(e) for e in model.effects]


def _label(model: RangeModel, name: str) -> str:
    labels = set(model.labels)
    if name not in labels:
        return name
    k = 2
    while f"{name}_{k}" in labels:
        k += 1
    return f"{name}_{k}"


#: rows used by :func:`confounders`
CONFOUNDER_ROWS = 5000


def confounders(cands: pd.DataFrame, name: str, *, codes: np.ndarray | None = None, exclude=(), top: int = 3,
                rng: RNGLike = 0) -> dict[str, Any]:
    """How much of covariate ``name`` the other candidates determine.

    A flexible (unexplained) fit of a covariate may stand for another one it moves
    with: recording time stands for distance when a campaign sweeps distance in
    order.  Per other candidate: ``|Spearman rho|`` (numeric) or the correlation
    ratio ``eta`` (categorical) with ``name``, over at most :data:`CONFOUNDER_ROWS`
    rows; plus the 3-fold CV R^2 of a gradient-boosted model of ``name`` from all
    the others (``joint_r2``; near 1: ``name`` is a function of the others).
    With CV group ``codes``, ``within_group_share`` is the share of the variance of
    ``name`` inside the groups (near 0: a group-level covariate, whose flexible fit
    interpolates between neighbouring groups).  Columns in ``exclude`` (e.g. the
    group column itself) are not candidates.

    Returns
    -------
    dict
        ``{"covariate", "joint_r2", "within_group_share", "top": [{"covariate", "association"}, ...]}``.
    """
    from sklearn.ensemble import HistGradientBoostingRegressor
    from sklearn.model_selection import KFold, cross_val_predict

    gen = as_generator(rng)
    if name not in cands.columns:
        return {"covariate": name, "joint_r2": None, "within_group_share": None, "top": []}
    within = None
    full = cands[name]
    if codes is not None and pd.api.types.is_numeric_dtype(full.dtype) and not pd.api.types.is_bool_dtype(full.dtype):
        xf = full.astype(float).to_numpy()
        ok = np.isfinite(xf)
        tot = float(np.var(xf[ok])) if ok.sum() > 1 else 0.0
        if tot > 0:
            gm = pd.Series(xf[ok]).groupby(np.asarray(codes)[ok]).transform("mean").to_numpy()
            within = float(np.mean((xf[ok] - gm) ** 2) / tot)
    cands = cands.drop(columns=[e for e in exclude if e in cands.columns and e != name])
    c = cands if len(cands) <= CONFOUNDER_ROWS else cands.iloc[np.sort(gen.choice(len(cands), CONFOUNDER_ROWS, replace=False))]
    x = c[name]
    if not pd.api.types.is_numeric_dtype(x.dtype) or pd.api.types.is_bool_dtype(x.dtype):
        xv = pd.Series(pd.factorize(x.astype(str))[0].astype(float), index=x.index)
    else:
        xv = x.astype(float)
    assoc = []
    others = [o for o in c.columns if o != name]
    for o in others:
        col = c[o]
        ok = xv.notna() & col.notna()
        if ok.sum() < 10:
            continue
        if pd.api.types.is_numeric_dtype(col.dtype) and not pd.api.types.is_bool_dtype(col.dtype):
            r = pd.Series(xv[ok].rank().to_numpy()).corr(pd.Series(col[ok].astype(float).rank().to_numpy()))
            a = abs(float(r)) if np.isfinite(r) else 0.0
        else:
            g = xv[ok].groupby(col[ok].astype(str))
            tot = float(((xv[ok] - xv[ok].mean()) ** 2).sum())
            a = float(np.sqrt((g.count() * (g.mean() - xv[ok].mean()) ** 2).sum() / tot)) if tot > 0 else 0.0
        if not (name.startswith("time") and o.startswith("time")) and o != "epoch":
            assoc.append({"covariate": o, "association": a})
    assoc.sort(key=lambda r: -r["association"])
    feats = [o for o in others if not o.startswith("time") and o != "epoch"]
    joint = None
    if feats and xv.notna().sum() >= 30:
        X = pd.DataFrame({o: (c[o].astype(float) if pd.api.types.is_numeric_dtype(c[o].dtype)
                              and not pd.api.types.is_bool_dtype(c[o].dtype)
                              else pd.Series(pd.factorize(c[o].astype(str))[0], index=c.index).astype(float))
                          for o in feats})
        ok = xv.notna().to_numpy()
        yv = xv.to_numpy(float)[ok]
        pred = cross_val_predict(HistGradientBoostingRegressor(max_iter=100, random_state=0), X.to_numpy()[ok], yv,
                                 cv=KFold(3, shuffle=True, random_state=0))
        var = float(np.var(yv))
        joint = float(1.0 - np.mean((yv - pred) ** 2) / var) if var > 0 else None
    return {"covariate": name, "joint_r2": joint, "within_group_share": within, "top": assoc[:top]}


def level_reference(params: dict[str, Any], devices: np.ndarray) -> dict[str, Any] | None:
    """A fitted level-bias curve beside the registered APS011 table (``rsl_bias``) of the device.

    Only when every row is one registered device that ``rsl_bias`` covers; the
    comparison removes each curve's mean (a constant is an antenna-delay offset,
    not a level effect).  Returns ``None`` otherwise.
    """
    from uwbml.devices import get_device
    from uwbml.sim.effects import RslBias, load_range_bias_table, rsl_range_bias_m

    uniq = np.unique(np.asarray(devices).astype(str))
    if uniq.size != 1:
        return None
    try:
        dev = get_device(str(uniq[0]))
        key = RslBias().row_key(dev)
        table = load_range_bias_table()
        knots = np.asarray(params["knots_dbm"], float)
        ref = rsl_range_bias_m(knots, table.rsl_dbm, table.row_m(key))
    except Exception:  # device not covered by APS011
        return None
    fit = np.asarray(params["values_m"], float)
    diff = (fit - fit.mean()) - (ref - ref.mean())
    return {"table": f"APS011 {key} (configs/effects/aps011_range_bias.yaml)", "device": dev.id,
            "knots_dbm": knots.tolist(), "aps011_m": ref.tolist(), "fitted_m": fit.tolist(),
            "shape_rms_diff_m": float(np.sqrt(np.mean(diff**2))),
            "fitted_span_m": float(np.ptp(fit)), "aps011_span_m": float(np.ptp(ref))}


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
    model: RangeModel | None = None,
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
    model : RangeModel or None
        The starting model (:func:`uwbml.diagnosis.model.load_range_model`);
        ``None``: geometry only (predicted = true distance).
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
        (``"range_error_m"``), ``baseline`` (the starting model's error),
        ``steps`` (effect, covariates, params, explained, rmse_m, mae_m,
        p95_abs_m, plus the registered ``model_effect`` it became and cv/r2
        diagnostics), ``final``, ``remaining_structure`` ({covariate, score =
        r2_oos}), and also ``geometry_only`` (error of predicted = true distance),
        ``excluded_rows``, ``model_effects`` (the updated model's effects list),
        ``stop_reason``, ``cv_groups``, ``notes``.  Key ``_model`` holds the updated
        :class:`RangeModel` and ``_trace`` the kept row index and the residual
        before each step and after the last (neither is JSON; the report writer
        writes ``model.yaml`` and the figures from them).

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
    model = RangeModel() if model is None else model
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
    y_geom = y_all[ok]
    cands, _ = candidate_covariates(work.assign(range_error_m=y_geom))
    if cands.shape[1] == 0:
        raise ValueError(
            f"every covariate is constant over the {len(work)} rows with ground truth: nothing can "
            "explain the residual (need varying anchors, tags, sessions, geometry, power or time)"
        )
    gcol = groups or "session"
    codes, how = cv_groups(work, gcol)
    n_groups = np.unique(codes).size
    folds = list(GroupKFold(n_splits=min(n_splits, n_groups)).split(y_geom, groups=codes))

    cov = model_covariates(work)
    simulated = None if model.simulate is None else simulated_errors(model.simulate, work)
    start_off, notes = predict_offsets(model, work, covariates=cov, simulated=simulated)
    y = y_geom - start_off  # measured - predicted by the starting model
    baseline = metrics(y)
    resid = y.copy()
    oos_total = np.zeros(len(y))
    trace = [resid.copy()]
    steps: list[dict[str, Any]] = []
    ranked = None
    stop = f"max_steps={max_steps} reached"

    def rank(r):
        return rank_covariates(work.assign(range_error_m=r), groups=gcol, rng=gen,
                               n_permutations=n_permutations, n_splits=n_splits)

    for _ in range(max_steps):
        ranked = rank(resid)
        expl = ranked[ranked["explains"]]
        if expl.empty:
            # no single covariate: a library effect of several (heights x distance, ...) may still fit
            fit = fit_best_effect(work, resid, groups=groups, penalty_m=penalty_m, rng=gen,
                                  n_splits=n_splits, flexible=False)
            if not fit.cv_rmse_m < (1.0 - LIBRARY_MIN_GAIN) * fit.baseline_cv_rmse_m:
                stop = ("no remaining covariate explains a significant share of the residual, and no library "
                        f"effect lowers the CV RMSE by {LIBRARY_MIN_GAIN:.0%} (best: {fit.effect}, "
                        f"{fit.cv_rmse_m:.4g} vs {fit.baseline_cv_rmse_m:.4g} m)")
                break
            top = [c for c in fit.covariates if c] or [str(ranked["covariate"].iloc[0])]
            top_r2 = float("nan")
        else:
            top = [str(c) for c in expl["covariate"].head(TOP_COVARIATES)]
            top_r2 = float(expl["r2_oos"].iloc[0])
            fit = fit_best_effect(work, resid, groups=groups, top_covariates=top, penalty_m=penalty_m,
                                  rng=gen, n_splits=n_splits)
        if not fit.cv_rmse_m < (1.0 - MIN_STEP_GAIN) * fit.baseline_cv_rmse_m:
            stop = (f"best fit ({fit.effect}) does not lower the CV RMSE by {MIN_STEP_GAIN:.0%} "
                    f"({fit.cv_rmse_m:.4g} vs {fit.baseline_cv_rmse_m:.4g} m)")
            break  # the ranking above is still the remaining structure
        oos_total += fit.cv_predict(work, resid, folds)
        spec = effect_spec(fit, work)
        label = _label(model, spec["name"])
        if label != spec["name"]:
            spec["label"] = label
        expected = resid - fit.predict(work)
        model = model.with_effect(spec)
        off, step_notes = predict_offsets(model, work, covariates=cov, simulated=simulated)
        resid = y_geom - off  # the residual of the written config itself
        mismatch = float(np.max(np.abs(resid - expected))) if len(resid) else 0.0
        notes.extend(n for n in step_notes if n not in notes)
        trace.append(resid.copy())
        if fit.explained == "unexplained":
            conf = (confounders(cands, fit.covariates[0], codes=codes, exclude=(gcol,), rng=gen)
                    if fit.covariates else None)
            if (conf is not None and conf["joint_r2"] is not None and conf["joint_r2"] > 0.9
                    and conf["within_group_share"] is not None and conf["within_group_share"] < 0.05):
                notes.append(
                    f"step {len(steps) + 1}: {fit.covariates[0]} hardly varies inside a CV group "
                    f"({conf['within_group_share']:.1%} of its variance) and is {conf['joint_r2']:.0%} determined by "
                    f"the other covariates (most associated: {', '.join(r['covariate'] for r in conf['top'])}); its "
                    "flexible fit interpolates between neighbouring groups and may stand for them"
                )
        else:
            conf = None
        ref = level_reference(fit.params, work["device"].to_numpy()) if (
            fit.effect == "level_bias" and "device" in work.columns) else None
        steps.append(
            {"effect": fit.effect, "covariates": list(fit.covariates), "params": fit.params,
             "explained": fit.explained, **metrics(y - oos_total),
             "model_effect": spec, "config_vs_fit_max_abs_m": mismatch,
             "top_covariate": top[0], "top_r2_oos": top_r2,
             "cv_rmse_m": fit.cv_rmse_m, "cv_rmse_before_m": fit.baseline_cv_rmse_m,
             "n_params": fit.n_params, **({"confounders": conf} if conf is not None else {}),
             **({"reference": ref} if ref is not None else {})}
        )
    else:
        ranked = rank(resid)

    final = {k: steps[-1][k] for k in ("rmse_m", "mae_m", "p95_abs_m")} if steps else dict(baseline)
    return {
        "n_rows": int(len(work)),
        "target": "range_error_m",
        "baseline": baseline,
        "steps": steps,
        "final": final,
        "remaining_structure": _remaining(ranked),
        "geometry_only": metrics(y_geom),
        "start_model": {"source": model.source, "effects": len(model.effects) - len(steps)},
        "excluded_rows": excluded,
        "model_effects": model_effects(model),
        "stop_reason": stop,
        "cv_groups": how,
        "notes": notes,
        "_model": model,
        "_trace": {"index": work.index, "residuals": trace},
    }
