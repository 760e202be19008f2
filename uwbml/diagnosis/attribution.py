"""Trace it: attribute residual structure to a hypothesis of the mechanism x scope space.

:func:`attribute` scores every hypothesis of
:func:`~uwbml.diagnosis.hypotheses.enumerate_hypotheses` (plus the smooth curves
and tabulated offsets the structure search points at) by group cross-validation
and chooses with :func:`~uwbml.diagnosis.selection.select` (one-SE parsimony
rule, rivals).  The verdict of a step, ``explained``:

* ``"ambiguous"``: another mechanism or scope that neither contains nor is
  contained in the chosen one fits as well (within the fold-to-fold standard
  error); both are reported with their evidence (:func:`encompassing_test`);
* ``"unexplained"``: the chosen hypothesis needs a covariate the simulator cannot
  produce for a link (a column only the measurement has: humidity, a vendor
  diagnostic) or a grouping outside the standard scopes: it reproduces the data
  but names no mechanism the simulator can run on a new scene;
* ``"library"``: otherwise -- a named mechanism with a scope, written as a
  registered simulator effect.

:func:`fit_best_effect` is the one-shot form on a frame (one step of the loop).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import pandas as pd
from sklearn.model_selection import GroupKFold

from uwbml.io.derived import derived_columns
from uwbml.rng import RNGLike, as_generator
from uwbml.sim.effects.scoped import GROUP_SCOPES

from ..errors import InvalidValueError
from .hypotheses import (
    SIMULATOR_COVARIATES,
    Combination,
    Design,
    Hypothesis,
    enumerate_hypotheses,
    fit_hypothesis,
    hypothesis_spec,
    n_params,
    predict_hypothesis,
)
from .selection import HypothesisScore, backfit, contains, cross_validate, encompassing_test, select
from .structure import cv_groups, rank_structure

__all__ = ["EffectFit", "attribute", "explained_label", "fit_best_effect", "structure_candidates",
           "SMOOTH_FROM_STRUCTURE", "INTERACTIONS_FROM_STRUCTURE"]

#: explaining 1-D numeric covariates of the structure search tried as smooth curves
SMOOTH_FROM_STRUCTURE = 4
#: explaining interactions (covariate x grouping) tried as scoped smooth curves
INTERACTIONS_FROM_STRUCTURE = 3
#: singles of distinct (mechanism, scope) inside the best one, combined into pairs by
#: :func:`candidate_pairs`
PAIR_POOL = 5
#: :func:`complement_pairs`: a best single this many times larger than a part it contains is a
#: composite; its best COMPLEMENT_PARTS such parts are each paired with COMPLEMENTS complements
COMPOSITE_RATIO, COMPLEMENT_PARTS, COMPLEMENTS = 3, 2, 2
#: covariates never tried as a smooth curve (identifiers or the mechanisms' own)
_NO_SMOOTH = frozenset({"epoch"})


def explained_label(h: Hypothesis, rivals: Sequence[HypothesisScore] = ()) -> Literal["library", "ambiguous", "unexplained"]:
    """``ambiguous`` with rivals; ``unexplained`` when ``h`` needs a covariate or grouping the
    simulator cannot produce; else ``library`` (see the module docstring)."""
    if rivals:
        return "ambiguous"
    scope_ok = h.scope in ("global", "region") or h.scope in GROUP_SCOPES
    cov_ok = h.mechanism not in ("smooth", "level") or h.covariate in SIMULATOR_COVARIATES
    return "library" if scope_ok and cov_ok else "unexplained"


def structure_candidates(ranked: pd.DataFrame | None) -> tuple[list[tuple[str, str]], list[str]]:
    """Smooth curves ``(covariate, scope)`` and tabulated columns the structure search points at.

    From the explaining rows of :func:`~uwbml.diagnosis.structure.rank_structure`:
    the top :data:`SMOOTH_FROM_STRUCTURE` numeric 1-D covariates (global curves),
    the top :data:`INTERACTIONS_FROM_STRUCTURE` interactions (a curve per level of
    their grouping) and every explaining categorical column that is not a
    standard scope (a tabulated offset).
    """
    if ranked is None or ranked.empty:
        return [], []
    ex = ranked[ranked["explains"]]
    one = ex[ex["structure"] == "covariate"] if "structure" in ex.columns else ex
    smooth = [(str(c), "global") for c, k in zip(one["covariate"], one["kind"], strict=True)
              if k == "numeric" and c not in _NO_SMOOTH][:SMOOTH_FROM_STRUCTURE]
    if "structure" in ex.columns:
        inter = ex[ex["structure"] == "interaction"]
        smooth += [(str(c), str(b)) for c, b in zip(inter["covariate"], inter["by"], strict=True)
                   if c not in _NO_SMOOTH][:INTERACTIONS_FROM_STRUCTURE]
    tab = [str(c) for c, k in zip(one["covariate"], one["kind"], strict=True)
           if k == "categorical" and c not in GROUP_SCOPES]
    return smooth, tab


def _frozen(y) -> np.ndarray:
    """A read-only float copy: scores made without predictions recompute them from it."""
    out = np.array(y, dtype=float)
    out.setflags(write=False)
    return out


def _zero_score(y: np.ndarray, folds) -> HypothesisScore:
    mse = np.array([float(np.mean(y[te] ** 2)) if te.size else np.nan for _, te in folds])
    scored = np.concatenate([te for _, te in folds])
    return HypothesisScore(Hypothesis("none"), float(np.sqrt(np.mean(y[scored] ** 2))), mse, 0, np.zeros(len(y)))


def attribute(
    d: Design,
    y: np.ndarray,
    folds: Sequence[tuple[np.ndarray, np.ndarray]],
    *,
    fit_rows: np.ndarray | None = None,
    smooth: Iterable[tuple[str, str]] = (),
    tabulated: Iterable[str] = (),
    hypotheses: Sequence[Hypothesis] | None = None,
) -> dict[str, Any]:
    """Score every hypothesis on residual ``y`` (m) and choose one.

    Returns
    -------
    dict
        ``selection`` (:func:`select`'s dict), ``scores`` (every
        :class:`HypothesisScore`), ``zero`` (the no-effect score: the baseline),
        ``explained``.
    """
    hyps = list(hypotheses) if hypotheses is not None else enumerate_hypotheses(d, smooth=smooth, tabulated=tabulated)
    # scores keep no held-out predictions (one array of n floats per hypothesis); the few read
    # later (the chosen, the parts of pairs) recompute theirs from this read-only residual
    y = _frozen(y)
    scores = [cross_validate(h, d, y, folds, fit_rows=fit_rows, keep_oos=False) for h in hyps]
    combos = candidate_pairs(scores) + complement_pairs(scores, hyps, d, y, folds, fit_rows=fit_rows)
    # one entry per unordered pair: (A, B) and (B, A) backfit to the same fit
    combos = list({frozenset(p.key for p in c.parts): c for c in reversed(combos)}.values())[::-1]
    pairs = [cross_validate(c, d, y, folds, fit_rows=fit_rows, keep_oos=False) for c in combos]
    sel = select(scores + pairs)
    chosen = sel["chosen"]
    if isinstance(chosen.hypothesis, Combination):
        # add the part that explains more alone; the next step finds the other (it is noted).  Its
        # rivals are the pair's rivals that neither contain the part nor are contained in it
        part = min((s for s in scores if s.hypothesis in chosen.hypothesis.parts), key=lambda s: s.score_m)
        rivals = [r for r in sel["rivals"] if not contains(r.hypothesis, part.hypothesis)
                  and not contains(part.hypothesis, r.hypothesis)]
        keys = {r.hypothesis.key for r in rivals}
        alts = [{**a, "rival": a["key"] in keys} for a in sel["alternatives"]]
        sel = {**sel, "chosen": part, "combination": chosen, "rivals": rivals, "alternatives": alts}
    h = sel["chosen"].hypothesis
    return {"selection": sel, "scores": scores, "pairs": pairs, "zero": _zero_score(y, folds),
            "explained": explained_label(h, sel["rivals"])}


def complement_pairs(scores: Sequence[HypothesisScore], hyps: Sequence[Hypothesis], d: Design, y: np.ndarray, folds,
                     *, fit_rows=None) -> list[Combination]:
    """The best simple parts of the best single (or, failing those, the next best singles of other
    mechanisms), each with the best complements for what it leaves.

    ``A`` is each of the :data:`COMPLEMENT_PARTS` best hypotheses that the best single contains
    and that have at most 1 / :data:`COMPOSITE_RATIO` of its parameters (completed, when there are
    fewer, by the best singles of other mechanisms and scopes, not nested with the best and not
    larger); the space is scored once more on what ``A`` leaves
    (``y`` minus ``A``'s held-out predictions), and ``A`` is paired with the
    :data:`COMPLEMENTS` best hypotheses for that remainder (a per-anchor scale plus a bias in
    one region, which a per-anchor spatial field contains, but whose region part is not
    inside any per-anchor hypothesis).
    """
    ranked = sorted(scores, key=lambda s: s.score_m)
    if not ranked:
        return []
    top = ranked[0]
    simple = [s for s in ranked[1:] if contains(top.hypothesis, s.hypothesis)
              and COMPOSITE_RATIO * max(s.n_params, 1) <= top.n_params]
    # when the best single is no composite of anything simpler, the next best singles of other
    # mechanisms may each be half of a pair that beats it (a per-anchor offset plus a per-anchor
    # scale, which a per-anchor anchor-position error imitates in a small room)
    seen = {(s.hypothesis.mechanism, s.hypothesis.scope) for s in simple}
    for s in ranked[1:]:
        if len(simple) >= COMPLEMENT_PARTS:
            break
        key = (s.hypothesis.mechanism, s.hypothesis.scope)
        if (key not in seen and s.n_params <= top.n_params and not contains(s.hypothesis, top.hypothesis)
                and not contains(top.hypothesis, s.hypothesis)):
            simple.append(s)
            seen.add(key)
    out = []
    for a in simple[:COMPLEMENT_PARTS]:  # simple parts of the composite, or other singles
        rest = _frozen(y - a.oos)
        others = [h for h in hyps if h != a.hypothesis and not contains(a.hypothesis, h)
                  and not contains(h, a.hypothesis)]
        comp = sorted((cross_validate(h, d, rest, folds, fit_rows=fit_rows, keep_oos=False) for h in others),
                      key=lambda s: s.score_m)
        out += [Combination((a.hypothesis, c.hypothesis)) for c in comp[:COMPLEMENTS]]
    return out


def candidate_pairs(scores: Sequence[HypothesisScore]) -> list[Combination]:
    """Pairs scored jointly beside the single hypotheses.

    A greedy search adds one hypothesis per step, which handles two unrelated effects in
    two steps; it fails when one flexible hypothesis contains both (per-anchor level curves
    for a per-anchor offset plus a level curve), so the pool is what the best single contains:
    the best hypothesis of each of the :data:`PAIR_POOL` best (mechanism, scope) inside it.
    Pairs whose parts contain one another, or share mechanism and scope, are skipped.
    """
    ranked = sorted(scores, key=lambda s: s.score_m)
    if not ranked:
        return []
    top = ranked[0].hypothesis
    # the parts the best single may stand for: the best of each (mechanism, scope) it contains
    best_of: dict[tuple[str, str], Hypothesis] = {}
    for s in ranked[1:]:
        if contains(top, s.hypothesis) and s.hypothesis.mechanism != "none":
            best_of.setdefault((s.hypothesis.mechanism, s.hypothesis.scope), s.hypothesis)
    pool = list(best_of.values())[:PAIR_POOL]
    out = []
    for i, a in enumerate(pool):
        for b in pool[i + 1:]:
            if contains(a, b) or contains(b, a) or (a.mechanism, a.scope) == (b.mechanism, b.scope):
                continue
            out.append(Combination((a, b)))
    return out


def rival_evidence(chosen: Hypothesis, rivals: Sequence[HypothesisScore], d: Design, y: np.ndarray,
                   rows: np.ndarray, max_rows: int = 20000) -> list[dict[str, Any]]:
    """The encompassing F tests between the chosen hypothesis and each rival (fitted on ``rows``)."""
    rows = rows[:max_rows]

    def fit(h):
        return backfit(h.parts, d, y, rows)[0] if isinstance(h, Combination) else fit_hypothesis(h, d, y, rows)

    pc = fit(chosen)
    return [{"rival": r.hypothesis.key, **encompassing_test(chosen, pc, r.hypothesis, fit(r.hypothesis), d, y, rows)}
            for r in rivals]


@dataclass
class EffectFit:
    """The hypothesis chosen for a residual, its fitted parameters and CV errors.

    ``predict(df)`` gives the range offset (m) for the rows of a data-contract frame;
    ``spec()`` the registered simulator effect that produces it.  ``cv_rmse_m`` /
    ``baseline_cv_rmse_m`` are the group-CV RMSE with the effect and with no offset;
    ``alternatives`` the next best hypotheses (with ``rival`` flags), ``evidence``
    the encompassing tests against the rivals, ``candidates`` every hypothesis
    tried (key, mechanism, scope, covariates, cv_rmse_m, n_params).
    """

    hypothesis: Hypothesis
    params: dict[str, Any]
    explained: Literal["library", "ambiguous", "unexplained"]
    cv_rmse_m: float
    baseline_cv_rmse_m: float
    n_params: int
    alternatives: list[dict[str, Any]] = field(default_factory=list)
    evidence: list[dict[str, Any]] = field(default_factory=list)
    candidates: list[dict[str, Any]] = field(default_factory=list)

    @property
    def effect(self) -> str:
        return self.hypothesis.key

    @property
    def mechanism(self) -> str:
        return self.hypothesis.mechanism

    @property
    def scope(self) -> str:
        return self.hypothesis.scope

    @property
    def covariates(self) -> list[str]:
        return self.hypothesis.covariates

    def predict(self, df: pd.DataFrame) -> np.ndarray:
        """Range offsets (m) of this effect for the rows of ``df``."""
        from .model import model_covariates

        return predict_hypothesis(self.hypothesis, self.params, Design(model_covariates(df)))

    def spec(self) -> dict[str, Any]:
        """The registered effect ``{name, params}`` (:func:`hypothesis_spec`)."""
        return hypothesis_spec(self.hypothesis, self.params)


def _residual(df: pd.DataFrame, residual: str | Sequence[float] | np.ndarray) -> np.ndarray:
    if isinstance(residual, str):
        if residual in df.columns:
            return pd.to_numeric(df[residual], errors="coerce").to_numpy(float)
        if residual == "range_error_m" and "measured_distance_m" in df.columns:
            return derived_columns(df)["range_error_m"].to_numpy(float)
        raise InvalidValueError(
            f"residual column {residual!r} is not in the frame (columns: {list(df.columns)[:12]}...); "
            "pass the column name or an array of measured-minus-predicted ranges"
        )
    y = np.asarray(residual, dtype=float).reshape(-1)
    if y.size != len(df):
        raise InvalidValueError(f"residual has {y.size} values but the frame has {len(df)} rows")
    return y


def fit_best_effect(
    df: pd.DataFrame,
    residual: str | Sequence[float] | np.ndarray = "range_error_m",
    *,
    groups: str | None = None,
    top_covariates: Sequence[str] | None = None,
    rng: RNGLike = 0,
    n_splits: int = 5,
    max_rows: int = 20000,
    n_permutations: int = 10,
) -> EffectFit:
    """Score the hypothesis space on ``residual`` and return the chosen hypothesis, fitted.

    Parameters
    ----------
    df : pandas.DataFrame
        Data-contract rows with ground truth.
    residual : str or array_like
        Column name (``range_error_m`` is derived when absent) or one value per row
        (m, measured minus predicted).  Rows with a NaN residual are left out.
    groups : str or None
        CV group column (:func:`cv_groups`; ``None``: ``session``, else tag geometry).
    top_covariates : sequence of str, optional
        Covariates to try as smooth curves (global scope); by default those the
        structure search (:func:`rank_structure`, ``n_permutations``) finds.
    rng : Generator, int or None
        Seeds the row subsample and the structure search.
    n_splits, max_rows : int
        GroupKFold folds (capped at the group count) and rows fitted.

    Raises
    ------
    ValueError
        Missing / all-NaN residual, or fewer than 2 CV groups.
    """
    from .model import model_covariates

    gen = as_generator(rng)
    y_all = _residual(df, residual)
    ok = np.isfinite(y_all)
    if not ok.any():
        raise InvalidValueError("residual is all NaN: no row has ground truth to fit an effect to")
    df, y = df.loc[ok], y_all[ok]
    if len(df) > max_rows:
        keep = np.sort(gen.choice(len(df), size=max_rows, replace=False))
        df, y = df.iloc[keep], y[keep]
    try:
        codes, _ = cv_groups(df, "session" if groups is None else groups)
    except ValueError as exc:
        raise InvalidValueError(f"fit_best_effect needs at least 2 cross-validation groups: {exc}") from None
    folds = list(GroupKFold(n_splits=min(n_splits, np.unique(codes).size)).split(y, groups=codes))
    d = Design(model_covariates(df))
    if top_covariates is not None:
        given = [c for c in top_covariates if c in d.frame.columns]
        numeric = {c for c in given if pd.api.types.is_numeric_dtype(d.frame[c]) and not pd.api.types.is_bool_dtype(d.frame[c])}
        smooth = [(c, "global") for c in given if c in numeric]
        tab = [c for c in given if c not in numeric and c not in GROUP_SCOPES]
    else:
        ranked = rank_structure(df.assign(_uwbml_residual=y), residual="_uwbml_residual", groups=groups or "session",
                                n_permutations=n_permutations, rng=gen, n_splits=n_splits, max_rows=max_rows)
        smooth, tab = structure_candidates(ranked)
    att = attribute(d, y, folds, smooth=smooth, tabulated=tab)
    sel = att["selection"]
    chosen = sel["chosen"].hypothesis
    rows = np.arange(len(y))
    params = fit_hypothesis(chosen, d, y, rows)
    return EffectFit(
        hypothesis=chosen, params=params, explained=att["explained"], cv_rmse_m=sel["chosen"].cv_rmse_m,
        baseline_cv_rmse_m=att["zero"].cv_rmse_m, n_params=n_params(chosen, params, d),
        alternatives=sel["alternatives"], evidence=rival_evidence(chosen, sel["rivals"], d, y, rows),
        candidates=[s.to_json() for s in att["scores"]],
    )
