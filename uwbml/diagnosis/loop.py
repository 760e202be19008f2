"""The closed diagnosis loop: find, trace, add, re-simulate, compare (issue 13).

:func:`diagnose` starts from a range model (geometry only by default:
predicted = true distance; or a ``--model`` config, possibly with the simulator
itself as the model), so the residual is ``measured - predicted``.  Each step

1. **finds** structure in the current residual
   (:func:`uwbml.diagnosis.structure.rank_structure`: single covariates,
   covariate x grouping interactions, 2-D structure over the tag position,
   change points in time; out of sample against permutation nulls);
2. **traces** it: every hypothesis of the mechanism x scope space
   (:mod:`uwbml.diagnosis.hypotheses`, plus the smooth curves the search points
   at) is scored by group cross-validation, chosen by the one-SE parsimony rule,
   and labelled ``library`` / ``ambiguous`` (rivals that fit as well, with their
   evidence) / ``unexplained`` (:mod:`uwbml.diagnosis.attribution`);
3. **adds** it: the hypotheses chosen so far are refitted jointly (backfitting,
   :data:`BACKFIT_PASSES` sweeps) and written as registered simulator effects into
   the model; the next residual is that of the written model;
4. **re-simulates and compares**: for every CV fold the hypotheses are refitted on
   the training groups, written as a model, and that model is re-run through the
   simulator at the held-out rows' geometries and conditions
   (:func:`uwbml.diagnosis.model.resimulate`); the step's RMSE / MAE / P95 are those
   of ``measured - re-simulated`` over the held-out rows;
5. stops when nothing explains, the best hypothesis lowers the CV RMSE by less than
   :data:`MIN_STEP_GAIN`, or ``max_steps``; then **revises**: each step is re-chosen with the
   others in the model and swapped, simplified (to a hypothesis it contains) or dropped when
   the joint CV score says so (``revisions``).

The report carries the data's own noise floor (:func:`uwbml.diagnosis.noise.noise_floor`),
``final["ratio_to_noise"]`` and the ``verdict``: ``closed`` when the final RMSE is within
:data:`CLOSED_RATIO` of the floor, else ``open`` with ``remaining`` saying where the
unexplained error lives.  Rows without ground truth are counted in ``excluded_rows``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
from sklearn.model_selection import GroupKFold

from uwbml.io.derived import range_error_m
from uwbml.rng import RNGLike, as_generator

from ..errors import InvalidValueError
from ..metrics import error_stats
from .attribution import attribute, rival_evidence, structure_candidates
from .hypotheses import Combination, Design, enumerate_hypotheses, hypothesis_spec, n_params
from .model import RangeModel, model_covariates, predict_offsets, resimulate, simulated_errors
from .noise import link_keys, noise_floor
from .selection import BACKFIT_FULL_PASSES, BACKFIT_PASSES, backfit, contains, cross_validate
from .structure import candidate_covariates, cv_groups, rank_structure

__all__ = ["diagnose", "metrics", "model_effects", "CLOSED_RATIO", "MIN_STEP_GAIN", "REMAINING_TOP"]

#: rows of ``remaining_structure``
REMAINING_TOP = 10
#: when nothing in the structure search explains, a hypothesis is still added if it lowers the
#: group-CV RMSE by at least this fraction (structure in a combination of covariates, e.g. the
#: ground two-ray term of heights and distance)
LIBRARY_MIN_GAIN = 0.03
#: every step must lower the group-CV RMSE of the residual by at least this fraction (about 4 %
#: of the remaining variance): the floor that keeps the loop from stacking ever smaller terms
MIN_STEP_GAIN = 0.02
#: the loop is ``closed`` when the final RMSE is at most this multiple of the noise floor
CLOSED_RATIO = 1.3
#: rows used by :func:`confounders`
CONFOUNDER_ROWS = 5000


def metrics(err: np.ndarray) -> dict[str, float]:
    """RMSE, MAE and 95th percentile of |err| (m), :func:`uwbml.metrics.error_stats`."""
    return error_stats(err, ("rmse_m", "mae_m", "p95_abs_m"), finite_only=False)


def model_effects(model: RangeModel) -> list[dict[str, Any]]:
    """The model's effects list (registry specs), as written to ``model.yaml``."""
    return [dict(e) for e in model.effects]


def _labels(model: RangeModel, specs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``specs`` with a ``label`` where a name is already taken (by the start model or an earlier spec)."""
    taken = set(model.labels)
    out = []
    for spec in specs:
        name, k = spec["name"], 2
        label = name
        while label in taken:
            label = f"{name}_{k}"
            k += 1
        taken.add(label)
        out.append({**spec, "label": label} if label != name else dict(spec))
    return out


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
    interpolates between neighbouring groups).

    Returns
    -------
    dict
        ``{"covariate", "joint_r2", "within_group_share", "top": [{"covariate", "association"}, ...]}``.
    """
    from sklearn.ensemble import HistGradientBoostingRegressor
    from sklearn.model_selection import KFold, cross_val_predict
    from threadpoolctl import threadpool_limits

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
        # one OpenMP thread: a multi-threaded fit beside other busy processes was seen to take 10x longer
        with threadpool_limits(limits=1, user_api="openmp"):
            pred = cross_val_predict(HistGradientBoostingRegressor(max_iter=100, random_state=0), X.to_numpy()[ok],
                                     yv, cv=KFold(3, shuffle=True, random_state=0))
        var = float(np.var(yv))
        joint = float(1.0 - np.mean((yv - pred) ** 2) / var) if var > 0 else None
    return {"covariate": name, "joint_r2": joint, "within_group_share": within, "top": assoc[:top]}


def level_reference(params: dict[str, Any], devices: np.ndarray) -> dict[str, Any] | None:
    """A fitted global level curve (knots, values) beside the registered APS011 table of the device.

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
        {"covariate": str(r.covariate), "structure": str(r.structure), "by": str(r.by), "score": float(r.r2_oos),
         "null_p95": float(r.null_p95), "explains": bool(r.explains)}
        for r in top.itertuples()
    ]


def _where_it_lives(e: np.ndarray, codes: np.ndarray, how: str, floor: float, ranked: pd.DataFrame | None,
                    links: np.ndarray) -> dict:
    """Decomposition of the final held-out residual's mean square, and the structure still found.

    Between the CV groups (a constant error per group that no covariate predicts for a held-out
    group), between the links inside a group (a constant error per anchor-tag link: the
    multipath of a static geometry), inside the links; and the noise floor's share of the total.
    """
    var = float(np.mean(e**2))
    gm = pd.Series(e).groupby(codes).transform("mean").to_numpy()
    lm = pd.Series(e).groupby([codes, links]).transform("mean").to_numpy()
    share = {"between_groups_share": float(np.mean(gm**2)), "between_links_share": float(np.mean((lm - gm) ** 2)),
             "within_links_share": float(np.mean((e - lm) ** 2))}
    share = {k: (v / var if var > 0 else 0.0) for k, v in share.items()}
    noise = floor**2 if np.isfinite(floor) else float("nan")
    out = {"mse_m2": var, **share,
           "within_groups_share": share["between_links_share"] + share["within_links_share"],
           "noise_share": min(noise / var, 1.0) if var > 0 and np.isfinite(noise) else None, "groups": how}
    found = [] if ranked is None or ranked.empty else [
        r for r in ranked[ranked["explains"]].head(3).itertuples()]
    words = [f"Of the final mean squared error ({var:.3g} m^2), {share['between_groups_share']:.0%} is between the CV "
             f"groups ({how}: a constant error per group that no covariate predicts for a held-out group), "
             f"{share['between_links_share']:.0%} between the links of a group (a constant error per anchor-tag link, "
             f"such as the multipath of a static geometry) and {share['within_links_share']:.0%} inside the links"]
    if out["noise_share"] is not None:
        words[0] += f"; the measurement noise (floor {floor:.3g} m) accounts for {out['noise_share']:.0%} of the total"
    words[0] += "."
    if found:
        words.append("Structure still found (out of sample, above its permutation null, but under the step "
                     "threshold or not traced): " + "; ".join(
                         f"{r.structure} {r.covariate}{' by ' + r.by if r.by else ''} (R^2 {r.r2_oos:.3f})"
                         for r in found) + ".")
    else:
        words.append("No covariate, interaction, spatial or change-point structure is left above its "
                     "permutation null.")
    out["text"] = " ".join(words)
    return out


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
    """Add ``time_in_session_s`` (time since the session's first row) when sessions differ."""
    if "time_s" not in df.columns or "session" not in df.columns or df["session"].nunique() < 2:
        return df
    t = pd.to_numeric(df["time_s"], errors="coerce")
    return _with(df, time_in_session_s=t - t.groupby(df["session"].astype(str)).transform("min"))


def _with(df: pd.DataFrame, **columns) -> pd.DataFrame:
    """``df.assign(**columns)`` without copying ``df``'s data: a shallow copy gets the new
    columns (the caller's frame is unchanged; the columns it shares are never written)."""
    out = df.copy(deep=False)
    for name, values in columns.items():
        out[name] = values
    return out


#: a revision may make the joint CV RMSE worse by at most this share, and only for fewer parameters
REVISION_TOLERANCE = 0.01


def _better(new, current) -> bool:
    """Whether a revised model replaces the current one: a lower joint CV RMSE, or one at most
    :data:`REVISION_TOLERANCE` higher with fewer parameters.  (Not the fold-to-fold standard
    error: with a few heavy-tailed folds it can call a clearly worse model a tie.)"""
    if new.cv_rmse_m < current.cv_rmse_m:
        return True
    return new.n_params < current.n_params and new.cv_rmse_m <= (1.0 + REVISION_TOLERANCE) * current.cv_rmse_m


def _specs(model: RangeModel, hyps, params) -> list[dict[str, Any]]:
    return _labels(model, [hypothesis_spec(h, p) for h, p in zip(hyps, params, strict=True)])


def diagnose(
    df: pd.DataFrame,
    *,
    model: RangeModel | None = None,
    max_steps: int = 6,
    groups: str | None = None,
    rng: RNGLike = 0,
    n_permutations: int = 20,
    n_splits: int = 5,
    max_rows: int = 20000,
) -> dict[str, Any]:
    """Run the find-trace-add-re-simulate loop on measured ranges with ground truth.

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
        CV group column; ``None``: :func:`cv_groups` chooses (sessions of static
        geometries, time blocks of sessions with a moving tag, else tag geometry).
    rng : Generator, int or None
        Seeds the structure search's permutations and the row subsample.
    n_permutations, n_splits : int
        Permutations of the structure search's null and GroupKFold folds.
    max_rows : int
        Rows the structure search and the fits use (a seeded subsample); every row
        is re-simulated and scored.

    Returns
    -------
    dict
        ``n_rows``, ``target`` (``"range_error_m"``), ``baseline`` (the starting
        model's error), ``steps`` (per step: ``effect`` (the hypothesis key),
        ``mechanism``, ``scope``, ``covariates``, ``params``, ``explained`` in
        {library, ambiguous, unexplained}, ``alternatives``, ``evidence``,
        ``rmse_m`` / ``mae_m`` / ``p95_abs_m`` of the re-simulated model on held-out
        groups, ``fitted_rmse_m`` (the fitted-offset fast path), ``model_effect``,
        ``config_vs_fit_max_abs_m``, ``cv_rmse_m``, ``cv_rmse_before_m``,
        ``n_params``, ``top_structure``), ``final`` (+ ``ratio_to_noise``),
        ``noise_floor_m``, ``noise_floor`` (method, pairs, robust estimate),
        ``verdict`` (``closed`` / ``open``), ``remaining`` (where the unexplained
        error lives, with ``text``), ``remaining_structure``, ``geometry_only``,
        ``excluded_rows``, ``model_effects``, ``stop_reason``, ``cv_groups``,
        ``notes``.  ``_model`` holds the updated :class:`RangeModel` and ``_trace``
        the row index and the held-out residual before each step and after the last.

    Raises
    ------
    ValueError
        No ``measured_distance_m``, no row with ground truth, every covariate
        constant, or fewer than 2 CV groups.
    """
    if max_steps < 0:
        raise InvalidValueError(f"max_steps must be >= 0, got {max_steps}")
    if "measured_distance_m" not in df.columns:
        raise InvalidValueError("diagnose needs a measured_distance_m column (data contract)")
    model = RangeModel() if model is None else model
    gen = as_generator(rng)
    y_all = range_error_m(df)
    ok = np.isfinite(y_all)
    excluded = _excluded(df, y_all)
    if not ok.any():
        raise InvalidValueError(
            f"no row has both a measurement and ground truth ({len(df)} rows, "
            f"excluded: {excluded['reasons']}); fill true_distance_m or anchor/tag positions"
        )
    work = _with_session_time(df if ok.all() else df.loc[ok])
    y_geom = y_all[ok]
    n = len(work)
    cands, _ = candidate_covariates(_with(work, range_error_m=y_geom))
    if cands.shape[1] == 0:
        raise InvalidValueError(
            f"every covariate is constant over the {n} rows with ground truth: nothing can "
            "explain the residual (need varying anchors, tags, sessions, geometry, power or time)"
        )
    try:
        codes, how = cv_groups(work, groups)
    except ValueError as exc:
        raise InvalidValueError(f"diagnose cannot hold anything out: {exc}") from None
    # the structure search and every fit use the same groups
    gcol = "_uwbml_cv_group"
    work = _with(work, **{gcol: codes})
    folds = list(GroupKFold(n_splits=min(n_splits, np.unique(codes).size)).split(y_geom, groups=codes))
    fit_rows = np.arange(n) if n <= max_rows else np.sort(gen.choice(n, size=max_rows, replace=False))

    cov = model_covariates(work)
    simulated = None if model.simulate is None else simulated_errors(model.simulate, work)
    if simulated is not None:
        # the simulator's own predicted error is a covariate: a scale of it (or a curve) says the
        # simulator over- or under-predicts the multipath bias, and where
        cov["simulated_error_m"] = simulated[0]
    design = Design(cov)
    start_off, notes = predict_offsets(model, work, covariates=cov, simulated=simulated)
    y = y_geom - start_off  # measured - predicted by the starting model
    baseline = metrics(y)
    floor_raw = noise_floor(work, y_geom)
    resid = y.copy()
    oos = y.copy()
    fitted_total = np.zeros(n)  # the fast path: sum of each step's held-out fitted offsets
    trace = [y.copy()]
    hyps: list = []
    steps: list[dict[str, Any]] = []
    ranked = None
    stop = f"max_steps={max_steps} reached"

    def rank(r):
        return rank_structure(_with(work, range_error_m=r), groups=gcol, rng=gen, n_permutations=n_permutations,
                              n_splits=n_splits, max_rows=max_rows)

    def resimulated_oos(hs) -> np.ndarray:
        """measured - re-simulated model, every row predicted by the model fitted on the other groups."""
        e = np.empty(n)
        for tr, te in folds:
            p, _ = backfit(hs, design, y, tr[np.isin(tr, fit_rows)], BACKFIT_PASSES, BACKFIT_FULL_PASSES)
            m = RangeModel([*model.effects, *_specs(model, hs, p)], model.device, model.base, model.source,
                           model.simulate)
            sim_te = None if simulated is None else (simulated[0][te], simulated[1])
            off, _ = resimulate(m, work.iloc[te], covariates=cov.iloc[te].reset_index(drop=True), simulated=sim_te)
            e[te] = y_geom[te] - off
        return e

    def held_out(hs):
        """measured - starting model - the hypotheses fitted on the other CV groups (held out)."""
        return y - joint(hs).oos

    def joint(hs):  # the joint group-CV score of hypotheses backfitted together
        return cross_validate(Combination(tuple(hs)), design, y, folds, fit_rows=fit_rows)

    def written(hs):
        """Backfit ``hs`` on the fit rows, write them into the model, and the written model's residual."""
        params, preds = backfit(hs, design, y, fit_rows, BACKFIT_PASSES, BACKFIT_FULL_PASSES)
        specs = _specs(model, hs, params)
        m = RangeModel([*model.effects, *specs], model.device, model.base, model.source, model.simulate)
        off, step_notes = predict_offsets(m, work, covariates=cov, simulated=simulated)
        notes.extend(x for x in step_notes if x not in notes)
        r = y_geom - off  # the residual of the written config itself
        mismatch = float(np.max(np.abs(r - (y - np.sum(preds, axis=0))))) if n else 0.0
        return params, specs, m, r, mismatch

    # ---- forward search: find, trace, add ----
    found: list[dict[str, Any]] = []
    candidates: tuple[list, list] = ([], [])  # smooth curves and tabulated columns seen (for the revision)
    for _ in range(max_steps):
        ranked = rank(resid)
        expl = ranked[ranked["explains"]]
        smooth, tab = structure_candidates(ranked)
        candidates = (list(dict.fromkeys(candidates[0] + smooth)), list(dict.fromkeys(candidates[1] + tab)))
        # a hypothesis already in the model is refitted by the backfitting; it cannot be a new step
        space = [hh for hh in enumerate_hypotheses(design, smooth=smooth, tabulated=tab) if hh not in hyps]
        att = attribute(design, resid, folds, fit_rows=fit_rows, hypotheses=space)
        chosen, zero = att["selection"]["chosen"], att["zero"]
        gain = 1.0 - chosen.cv_rmse_m / zero.cv_rmse_m if zero.cv_rmse_m > 0 else 0.0
        if expl.empty and gain < LIBRARY_MIN_GAIN:
            stop = ("no remaining structure explains a significant share of the residual, and no hypothesis "
                    f"lowers the CV RMSE by {LIBRARY_MIN_GAIN:.0%} (best: {chosen.hypothesis.key}, "
                    f"{chosen.cv_rmse_m:.4g} vs {zero.cv_rmse_m:.4g} m)")
            break
        if gain < MIN_STEP_GAIN:
            stop = (f"best hypothesis ({chosen.hypothesis.key}) does not lower the CV RMSE by {MIN_STEP_GAIN:.0%} "
                    f"({chosen.cv_rmse_m:.4g} vs {zero.cv_rmse_m:.4g} m)")
            break
        top = expl.iloc[0] if not expl.empty else None
        found.append({"h": chosen.hypothesis, "att": att, "residual": resid, "top": top})
        hyps.append(chosen.hypothesis)
        # the next step searches what the model fails to predict out of sample: a curve of a
        # group-level covariate (one received level per static geometry) fits each geometry in
        # sample, and the in-sample residual would hide what is left between the groups
        resid = held_out(hyps)
    else:
        ranked = rank(resid)

    # ---- revision: each step re-chosen with the others in the model (an early choice made while
    # a later effect was still unmodelled -- an anchor position error standing for part of a region
    # bias -- is swapped for what fits once that effect is in; a step the others make redundant goes)
    revisions: list[dict[str, Any]] = []

    if len(found) > 1:
        current = joint([f["h"] for f in found])
        j = 0
        while j < len(found) and len(found) > 1:
            others = [f["h"] for i, f in enumerate(found) if i != j]
            old = found[j]["h"]
            without = joint(others)
            if 1.0 - current.cv_rmse_m / without.cv_rmse_m < MIN_STEP_GAIN:  # the others make it redundant
                revisions.append({"step": j + 1, "dropped": old.key, "cv_rmse_with_m": current.cv_rmse_m,
                                  "cv_rmse_without_m": without.cv_rmse_m})
                found.pop(j)
                current = without
                continue
            r_j = y - without.oos  # what the others leave, held out
            space = [hh for hh in enumerate_hypotheses(design, smooth=candidates[0], tabulated=candidates[1])
                     if hh not in others]
            att = attribute(design, r_j, folds, fit_rows=fit_rows, hypotheses=space)
            cand = att["selection"]["chosen"].hypothesis
            if cand != old:
                swapped = joint(others[:j] + [cand] + others[j:])
                if _better(swapped, current):  # better jointly, or as good and simpler
                    revisions.append({"step": j + 1, "replaced": old.key, "by": cand.key,
                                      "cv_rmse_before_m": current.cv_rmse_m, "cv_rmse_after_m": swapped.cv_rmse_m})
                    found[j] = {**found[j], "h": cand, "att": att, "residual": r_j}
                    current = swapped
                    j += 1
                    continue
            # the simplest hypothesis inside the step that does as well jointly (the one-SE rule on
            # the whole model: a per-anchor curve in distance gives way to the per-anchor line it holds)
            old_k = next((sc.n_params for sc in att["scores"] if sc.hypothesis == old), None)
            inner = sorted((sc for sc in att["scores"] if sc.hypothesis != old and contains(old, sc.hypothesis)
                            and old_k is not None and sc.n_params < old_k), key=lambda sc: sc.score_m)
            if inner:
                simpler = joint(others[:j] + [inner[0].hypothesis] + others[j:])
                if _better(simpler, current):
                    revisions.append({"step": j + 1, "simplified": old.key, "to": inner[0].hypothesis.key,
                                      "cv_rmse_before_m": current.cv_rmse_m, "cv_rmse_after_m": simpler.cv_rmse_m})
                    found[j] = {**found[j], "h": inner[0].hypothesis, "att": att, "residual": r_j}
                    current = simpler
                    j += 1
                    continue
            if cand == old:
                found[j] = {**found[j], "att": att, "residual": r_j}
            j += 1
        hyps = [f["h"] for f in found]
        if revisions:
            ranked = rank(held_out(hyps))

    # ---- re-simulate and compare: every step's model re-run on held-out groups ----
    for k, f in enumerate(found, 1):
        h, att = f["h"], f["att"]
        sel, zero = att["selection"], att["zero"]
        chosen = sel["chosen"]
        params, specs, model_now, resid_k, mismatch = written(hyps[:k])
        fitted_total = fitted_total + chosen.oos
        oos_before = oos
        oos = resimulated_oos(hyps[:k])
        trace.append(oos.copy())
        explained = att["explained"]
        evidence = rival_evidence(h, sel["rivals"], design, f["residual"], fit_rows) if sel["rivals"] else []
        top = f["top"]
        step = {
            "effect": h.key, "mechanism": h.mechanism, "scope": h.scope, "covariates": h.covariates,
            "params": params[-1], "explained": explained,
            "alternatives": sel["alternatives"], "evidence": evidence,
            **metrics(oos), "fitted_rmse_m": float(np.sqrt(np.mean((y - fitted_total) ** 2))),
            "model_effect": specs[-1], "config_vs_fit_max_abs_m": mismatch,
            "top_structure": None if top is None else {"structure": str(top.structure), "covariate": str(top.covariate),
                                                       "by": str(top.by), "r2_oos": float(top.r2_oos)},
            "top_covariate": None if top is None else str(top.covariate),
            "cv_rmse_m": chosen.cv_rmse_m, "cv_rmse_before_m": zero.cv_rmse_m,
            "rmse_before_m": float(np.sqrt(np.mean(oos_before**2))),
            "n_params": n_params(h, params[-1], design),
        }
        comb = sel.get("combination")
        if comb is not None:
            other = [p.key for p in comb.hypothesis.parts if p != h]
            step["chosen_as_part_of"] = {"key": comb.hypothesis.key, "cv_rmse_m": comb.cv_rmse_m,
                                         "n_params": comb.n_params, "other_parts": other}
        if explained == "unexplained" and h.covariate:
            conf = confounders(cands, h.covariate, codes=codes, exclude=(gcol,), rng=gen)
            step["confounders"] = conf
            if (conf["joint_r2"] is not None and conf["joint_r2"] > 0.9 and conf["within_group_share"] is not None
                    and conf["within_group_share"] < 0.05):
                notes.append(
                    f"step {k}: {h.covariate} hardly varies inside a CV group "
                    f"({conf['within_group_share']:.1%} of its variance) and is {conf['joint_r2']:.0%} determined by "
                    f"the other covariates (most associated: {', '.join(r['covariate'] for r in conf['top'])}); its "
                    "curve interpolates between neighbouring groups and may stand for them")
        if h.mechanism == "level" and h.scope == "global" and "device" in work.columns:
            ref = level_reference({"knots_dbm": list(h.get("knots")), "values_m": params[-1]["default"]},
                                  work["device"].to_numpy())
            if ref is not None:
                step["reference"] = ref
        steps.append(step)
        resid = resid_k

    final_model = model if not steps else model_now
    # every step's record carries the final (backfitted) parameters of its effect
    for s, spec in zip(steps, model_effects(final_model)[len(model.effects):], strict=True):
        s["model_effect"] = spec
    final = dict(metrics(oos)) if steps else dict(baseline)
    # the floor from the final model's residual: effects it explains that change between consecutive
    # ranges (a curve of a jittery covariate) are removed; the model-free estimate is kept beside it
    # two estimates of the same repeatability with opposite biases: the model-free one keeps the
    # explained effects that change between consecutive ranges (a curve of a jittery covariate),
    # the final model's one adds the jitter such a curve maps into the range; the floor is the lower
    floor_model = noise_floor(work, resid) if steps else dict(floor_raw)
    use_model = steps and np.isfinite(floor_model["noise_floor_m"]) and not (
        floor_model["noise_floor_m"] > floor_raw["noise_floor_m"])
    floor = dict(floor_model if use_model else floor_raw)
    floor["of"] = "residual of the final model" if use_model else "measured - true distance (no model)"
    floor["geometry_only_m"] = floor_raw["noise_floor_m"]
    floor["final_model_m"] = floor_model["noise_floor_m"]
    fl = floor["noise_floor_m"]
    final["ratio_to_noise"] = float(final["rmse_m"] / fl) if np.isfinite(fl) and fl > 0 else None
    verdict = "closed" if final["ratio_to_noise"] is not None and final["ratio_to_noise"] <= CLOSED_RATIO else "open"
    return {
        "n_rows": int(n),
        "target": "range_error_m",
        "baseline": baseline,
        "steps": steps,
        "final": final,
        "noise_floor_m": fl if np.isfinite(fl) else None,
        "noise_floor": floor,
        "verdict": verdict,
        "remaining": _where_it_lives(oos, codes, how, fl, ranked, link_keys(work)),
        "remaining_structure": _remaining(ranked),
        "geometry_only": metrics(y_geom),
        "start_model": {"source": model.source, "effects": len(model.effects), "simulate": model.simulate is not None},
        "excluded_rows": excluded,
        "model_effects": model_effects(final_model),
        "stop_reason": stop,
        "revisions": revisions,
        "cv_groups": how,
        "notes": notes,
        "_model": final_model,
        "_trace": {"index": work.index, "residuals": trace},
    }
