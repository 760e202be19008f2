"""Cross-validation and selection of diagnosis hypotheses (issue 13, item 2).

:func:`cross_validate` scores a :class:`~uwbml.diagnosis.hypotheses.Hypothesis` (or a
:class:`~uwbml.diagnosis.hypotheses.Combination`, backfitted by :func:`backfit`) by group
cross-validation: held-out predictions and the per-fold MSE.  :func:`select` chooses among the
scores with the one-standard-error rule and names the rivals it cannot tell apart;
:func:`encompassing_test` gives the F evidence between two of them; :func:`contains` says whether one
hypothesis nests another.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InvalidValueError
from .hypotheses import (
    Combination,
    Design,
    Hypothesis,
    fit_hypothesis,
    n_params,
    predict_hypothesis,
    region_inside,
)

__all__ = ["BACKFIT_FULL_PASSES", "BACKFIT_PASSES", "PARSIMONY", "TIE_SHARE", "HypothesisScore", "backfit",
           "contains", "contains_one", "cross_validate", "encompassing_test", "select"]

#: backfitting sweeps of hypotheses fitted together (the first BACKFIT_FULL_PASSES with the
#: nonlinear parts, regions and change times, refitted)
BACKFIT_PASSES, BACKFIT_FULL_PASSES = 8, 2
#: the one-SE rule treats differences below this share of the best MSE as ties
TIE_SHARE = 0.005
#: parsimony term: each fold's held-out MSE is scaled by ``1 + PARSIMONY * n_params / n_fit``
#: (an AIC-like charge for the parameters on top of what cross-validation already charges)
PARSIMONY = 2.0


# ---- cross-validation and selection ----------------------------------------------------------


@dataclass
class HypothesisScore:
    """Group-CV score of one hypothesis on one residual.

    ``oos`` are the held-out predictions (m, one per row of the design; rows outside
    every fold's test set stay 0), ``fold_mse`` the held-out MSE per fold (m^2),
    ``cv_rmse_m`` the RMSE of ``residual - oos`` over the scored rows, ``n_fit`` the
    rows a fit used (for the parsimony term).

    A score made with ``cross_validate(..., keep_oos=False)`` holds no predictions
    (a diagnosis scores hundreds of hypotheses, one array of ``n`` floats each: 8 MB per
    hypothesis at 1e6 rows); ``oos`` recomputes them, identically, the first time it is read.
    """

    hypothesis: Hypothesis
    cv_rmse_m: float
    fold_mse: np.ndarray
    n_params: int
    _oos: np.ndarray | None = field(repr=False)
    n_fit: int = 1
    recompute: Any = field(default=None, repr=False, compare=False)

    @property
    def oos(self) -> np.ndarray:
        """Held-out predictions (m), recomputed once if the score was made without them."""
        if self._oos is None:
            self._oos = self.recompute()
            self.recompute = None
        return self._oos

    @property
    def charge(self) -> float:
        """The parsimony factor ``1 + PARSIMONY * n_params / n_fit`` on the MSE."""
        return 1.0 + PARSIMONY * self.n_params / max(self.n_fit, 1)

    @property
    def score_m(self) -> float:
        """CV RMSE with the parsimony term (what :func:`select` minimises)."""
        return self.cv_rmse_m * float(np.sqrt(self.charge))

    def to_json(self) -> dict[str, Any]:
        return {**self.hypothesis.to_json(), "cv_rmse_m": self.cv_rmse_m, "score_m": self.score_m,
                "n_params": self.n_params}


def cross_validate(h: Hypothesis | Combination, d: Design, y: np.ndarray, folds: Sequence[tuple[np.ndarray, np.ndarray]],
                   *, fit_rows: np.ndarray | None = None, passes: int | None = None,
                   keep_oos: bool = True) -> HypothesisScore:
    """Held-out predictions of ``h``: fitted on each fold's training rows (within ``fit_rows``
    when given, e.g. a subsample), predicting the fold's test rows.  A :class:`Combination`'s
    parts are backfitted jointly per fold (``passes`` sweeps, default :data:`BACKFIT_PASSES`).
    ``keep_oos=False`` drops the predictions from the score (bounded memory); reading
    ``score.oos`` then recomputes them from ``y``, which the caller must leave unchanged
    (:func:`uwbml.diagnosis.attribution.attribute` passes a read-only copy)."""
    pred = np.zeros(d.n)
    mse = np.zeros(len(folds))
    mask = None
    if fit_rows is not None:
        mask = np.zeros(d.n, bool)
        mask[fit_rows] = True
    scored = np.zeros(d.n, bool)
    for f, (tr, te) in enumerate(folds):
        tr_fit = tr if mask is None else tr[mask[tr]]
        if isinstance(h, Combination):
            _, preds = backfit(h.parts, d, y, tr_fit, passes or BACKFIT_PASSES, BACKFIT_FULL_PASSES, out_rows=te)
            pred[te] = np.sum(preds, axis=0)[te]
        else:
            pred[te] = predict_hypothesis(h, fit_hypothesis(h, d, y, tr_fit), d, rows=te)
        mse[f] = float(np.mean((y[te] - pred[te]) ** 2)) if te.size else np.nan
        scored[te] = True
    rmse = float(np.sqrt(np.mean((y[scored] - pred[scored]) ** 2)))
    n_fit = int(scored.sum() if mask is None else mask[scored].sum()) * (len(folds) - 1) // max(len(folds), 1)
    k = sum(n_params(p, None, d) for p in _parts(h))
    if keep_oos:
        return HypothesisScore(h, rmse, mse, k, pred, max(n_fit, 1))
    def again() -> np.ndarray:
        return cross_validate(h, d, y, folds, fit_rows=fit_rows, passes=passes).oos

    return HypothesisScore(h, rmse, mse, k, None, max(n_fit, 1), recompute=again)


def backfit(hyps: Sequence[Hypothesis], d: Design, y: np.ndarray, rows: np.ndarray, passes: int = 3,
            full_passes: int = 2, out_rows: np.ndarray | None = None):
    """Joint fit of additive hypotheses by backfitting on ``rows``: each in turn refitted to
    ``y`` minus the others' predictions, ``passes`` sweeps; after ``full_passes`` sweeps the
    nonlinear parts (regions, change times) stay fixed and only the linear coefficients move
    (correlated parts converge slowly, and the region scan is the costly fit).

    Returns (params, predictions): each hypothesis' predictions on ``out_rows`` (default: every
    row of ``d``), as arrays over all rows (zero outside ``out_rows``).
    """
    params: list[dict | None] = [None] * len(hyps)
    on = np.zeros((len(hyps), rows.size))  # predictions on the fit rows only, during the sweeps
    target = np.array(y, float)
    for sweep in range(passes if len(hyps) > 1 else 1):
        for j, h in enumerate(hyps):
            target[rows] = y[rows] - (on.sum(axis=0) - on[j])
            params[j] = fit_hypothesis(h, d, target, rows, frozen=params[j] if sweep >= full_passes else None)
            on[j] = predict_hypothesis(h, params[j], d, rows=rows)
    preds = []
    for h, p in zip(hyps, params, strict=True):
        full = np.zeros(d.n)
        if out_rows is None:
            full = predict_hypothesis(h, p, d)
        else:
            full[out_rows] = predict_hypothesis(h, p, d, rows=out_rows)
        preds.append(full)
    return params, preds




def _scope_contains(big: str, small: str) -> bool:
    return small == "global" or big == small


_ANCHOR_GEOMETRY = frozenset({"true_distance_m", "horizontal_distance_m", "azimuth_deg", "elevation_deg",
                              "height_diff_m"})


def _parts(h) -> tuple[Hypothesis, ...]:
    return h.parts if isinstance(h, Combination) else (h,)


def contains(big: Hypothesis | Combination, small: Hypothesis | Combination) -> bool:
    """Whether ``big``'s family of offset functions (approximately) contains ``small``'s; a
    :class:`Combination` contains what each of its parts contains, and is contained in ``big``
    when every part is (see :func:`contains_one`)."""
    return all(any(contains_one(b, s) for b in _parts(big)) for s in _parts(small))


def contains_one(big: Hypothesis, small: Hypothesis) -> bool:
    """Whether ``big``'s family of offset functions (approximately) contains ``small``'s.

    Used by :func:`select`: a more flexible hypothesis that does no better is not a
    rival of a simpler one it contains.  The inclusions: a scope contains the global
    scope; every mechanism with an intercept contains the constant offset; a smooth
    curve of ``x`` contains drift, step, scale and level in ``x``; a spatial field over
    the tag position contains a region offset, and per anchor it contains every
    per-anchor function of the tag position (scale, anchor position error, curves of
    the anchor-tag geometry).
    """
    if big == small:
        return True
    mb, ms = big.mechanism, small.mechanism
    if mb == "spatial":
        if ms == "offset" and small.scope in ("global", "region") and big.scope == "global":
            return True
        if big.scope == "anchor_id" and small.scope in ("global", "anchor_id", "region"):
            if ms in ("offset", "scale", "anchor_position", "spatial") and (small.scope != "region" or ms == "offset"):
                return True
            if ms in ("smooth", "level") and small.covariate in _ANCHOR_GEOMETRY | {"tag_x_m", "tag_y_m"}:
                return True
        if big.scope == "global" and ms in ("smooth", "spatial") and small.scope == "global" and small.covariate in (
                "tag_x_m", "tag_y_m"):
            return True
        return False
    if not _scope_contains(big.scope, small.scope):
        return False
    if ms == "offset":
        return mb in ("offset", "scale", "drift", "step", "smooth", "level")
    if mb in ("smooth", "level"):  # curves in the same covariate, whatever their knots
        return ms in ("drift", "step", "scale", "smooth", "level") and big.covariate == small.covariate
    if mb == ms and mb in ("scale", "drift", "step"):
        return big.covariate == small.covariate
    return mb == ms and mb in ("anchor_position", "two_ray")


def _paired(a: HypothesisScore, b: HypothesisScore) -> tuple[float, float, int]:
    """Mean and standard error of the per-fold difference of the parsimony-charged MSE ``a - b``
    (m^2), and the folds where ``a`` wins."""
    diff = a.fold_mse * a.charge - b.fold_mse * b.charge
    diff = diff[np.isfinite(diff)]
    if diff.size < 2:
        return float(diff.mean()) if diff.size else 0.0, 0.0, int(np.sum(diff < 0))
    return float(diff.mean()), float(diff.std(ddof=1) / np.sqrt(diff.size)), int(np.sum(diff < 0))


def select(scores: Sequence[HypothesisScore], *, max_alternatives: int = 4) -> dict[str, Any]:
    """Choose among scored hypotheses: group CV, the one-SE parsimony rule, rivals.

    1. ``best``: the lowest CV RMSE with the parsimony term (:data:`PARSIMONY`).
    2. The *tie set*: hypotheses whose mean per-fold (charged) MSE exceeds the best's
       by no more than the fold-to-fold standard error of the paired difference (or
       :data:`TIE_SHARE` of the best MSE, whichever is larger).
    3. ``chosen``: the member of the tie set with the fewest parameters (ties:
       lower CV RMSE) -- the one-standard-error rule, the parsimony term.
    4. ``rivals``: tie-set members that neither contain ``chosen`` nor are
       contained in it (:func:`contains`): a different mechanism or scope that
       fits as well.  With a rival the step is ``ambiguous``.

    Returns
    -------
    dict
        ``chosen`` (HypothesisScore), ``best``, ``rivals`` (list), ``alternatives``
        (the ``max_alternatives`` next best distinct hypotheses, each with
        ``delta_mse_m2``, ``se_m2``, ``folds_won``, ``nested`` and ``rival`` flags).
    """
    scores = [s for s in scores if np.isfinite(s.cv_rmse_m)]
    if not scores:
        raise InvalidValueError("no hypothesis could be scored")
    best = min(scores, key=lambda s: s.score_m)
    floor = TIE_SHARE * best.score_m**2
    ties = []
    for s in scores:
        mean, se, _ = _paired(s, best)
        if mean <= max(se, floor):
            ties.append(s)
    chosen = min(ties, key=lambda s: (s.n_params, s.score_m))
    rivals = [s for s in ties if s is not chosen and not contains(s.hypothesis, chosen.hypothesis)
              and not contains(chosen.hypothesis, s.hypothesis)]
    alts = []
    for s in sorted(scores, key=lambda s: s.score_m):
        if s is chosen:
            continue
        mean, se, won = _paired(s, chosen)
        alts.append({**s.to_json(), "delta_mse_m2": mean, "se_m2": se, "folds_won": won,
                     "nested": bool(contains(s.hypothesis, chosen.hypothesis) or contains(chosen.hypothesis, s.hypothesis)),
                     "rival": any(s is r for r in rivals)})
    alts = [a for a in alts if a["rival"]] + [a for a in alts if not a["rival"]]
    return {"chosen": chosen, "best": best, "rivals": rivals, "alternatives": alts[:max(max_alternatives, len(rivals))]}


def _design_matrix(h: Hypothesis, params: Mapping[str, Any], d: Design, rows: np.ndarray) -> np.ndarray:
    """The fitted hypothesis as a linear design over ``rows`` (levels expanded; nonlinear ones linearised)."""
    if h.mechanism == "two_ray":
        return d.ground_shift_m(params["reflection_coefficient"])[rows, None]
    if h.scope == "region":  # inside and outside the fitted box, as two indicators
        x, yy = d.num("tag_x_m")[rows], d.num("tag_y_m")[rows]
        inside = region_inside(params, x, yy)
        mine = np.ones(len(rows), bool) if params.get("anchor") is None else (
            d.levels("anchor_id")[rows].astype(str) == str(params["anchor"]))
        return np.stack([inside & mine, ~inside & mine], axis=1).astype(float)
    codes, labels = h.codes(d)
    if h.mechanism == "anchor_position":
        return predict_hypothesis(h, params, d)[rows, None]  # the fitted offset as one regressor
    change = None
    if h.mechanism == "step":
        dc = params.get("default_change")
        ch = np.array([params["change"].get(lab, np.nan if dc is None else dc) for lab in labels], float)
        change = ch[codes]
    B = h.basis(d, change=None if change is None else change[rows], rows=rows)
    c = codes[rows]
    L = len(labels)
    X = np.zeros((len(rows), L, B.shape[1]))
    X[np.arange(len(rows)), c] = B
    X = X.reshape(len(rows), -1)
    return X[:, np.any(X != 0, axis=0)]


def encompassing_test(a, pa, b, pb, d: Design, y: np.ndarray, rows: np.ndarray) -> dict[str, Any]:
    """Evidence between two fitted, non-nested hypotheses: each one's F test on top of the other.

    ``a`` / ``b`` may be :class:`Combination` s (``pa`` / ``pb`` then lists of their parts' params).
    ``F(a | b)``: does adding ``a``'s regressors (levels expanded, change times and
    nonlinear parts fixed at their fits) to ``b``'s lower the in-sample squared
    error more than noise would (p-value of the F distribution)?  For a step
    against a drift this is the change-point test.  Assumes independent errors:
    evidence, not the decision (that is the out-of-sample CV).
    """
    from scipy.stats import f as f_dist

    yy = y[rows]

    def design(h, p):  # a Combination's parts side by side (p: their params)
        if isinstance(h, Combination):
            return np.hstack([_design_matrix(q, pq, d, rows) for q, pq in zip(h.parts, p, strict=True)])
        return _design_matrix(h, p, d, rows)

    Xa, Xb = design(a, pa), design(b, pb)
    n = len(rows)

    def sse(X):
        beta, *_ = np.linalg.lstsq(X, yy, rcond=None)
        r = yy - X @ beta
        return float(r @ r), int(np.linalg.matrix_rank(X))

    s_a, r_a = sse(Xa)
    s_b, r_b = sse(Xb)
    s_ab, r_ab = sse(np.hstack([Xa, Xb]))
    out = {}
    for name, s_small, r_small in ((f"F({a.key} | {b.key})", s_b, r_b), (f"F({b.key} | {a.key})", s_a, r_a)):
        df1, df2 = max(r_ab - r_small, 1), max(n - r_ab, 1)
        F = ((s_small - s_ab) / df1) / (s_ab / df2) if s_ab > 0 else np.inf
        out[name] = {"F": float(F), "df": [int(df1), int(df2)], "p_value": float(f_dist.sf(F, df1, df2))}
    return out
