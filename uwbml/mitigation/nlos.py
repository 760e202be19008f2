"""NLOS mitigation in the localization step: P4 Algorithm 1 and its baselines.

All functions are batched over epochs (one tag location each) and take the anchor
layout ``(N, D)``, the ranges ``(E, N)`` and, where needed, the NLOS decision
``(E, N)`` of a classifier:

* :func:`no_mitigation` -- every anchor, regularised Gauss-Newton;
* :func:`los_only` -- only the anchors classified LOS (all anchors where fewer than
  ``D + 1`` LOS anchors or a degenerate LOS set remain: status ``"fallback_all"``);
* :func:`chen_weighted` -- Chen (1999) residual weighting: the average of the
  positions of all anchor subsets of size >= D+1 weighted by the inverse subset
  residual (P4 eq. 7);
* :func:`p4_mitigation` -- P4 Algorithm 1: with enough non-degenerate LOS anchors,
  locate with them, replace each NLOS range by its distance to that estimate
  (``d_i - r_i``, the anchor residual) and locate again with every anchor;
  otherwise the inverse-residual weighted average over the subsets that hold all
  LOS anchors and any NLOS ones (size >= D+1).

P4's pseudocode writes ``r_i = ||x_Ai - x_hat||`` on line 9 and then
``d_i - r_i``; with the residual of eq. (6), ``r_i = d_i - ||x_Ai - x_hat||``, the
corrected range is ``||x_Ai - x_hat||``, which is what the text describes
("subtract the residuals from the measured distances of NLOS anchors").
"""

from __future__ import annotations

import numpy as np

from ..localization import localize, subset_residuals, weighted_subset_position

__all__ = ["no_mitigation", "los_only", "chen_weighted", "p4_mitigation", "MITIGATION_METHODS"]

MITIGATION_METHODS = ("none", "los_only", "chen", "p4")


def _dims(anchors: np.ndarray) -> int:
    return int(np.asarray(anchors).shape[-1])


def no_mitigation(anchors, ranges) -> tuple[np.ndarray, np.ndarray]:
    """Every anchor.  Returns positions ``(E, D)`` and the solver status ``(E,)``."""
    sol = localize(anchors, ranges)
    return sol.position, sol.status


def los_only(anchors, ranges, nlos) -> tuple[np.ndarray, np.ndarray]:
    """Only the anchors classified LOS; all anchors where the LOS set cannot locate."""
    ranges = np.asarray(ranges, float)
    los = ~np.asarray(nlos, bool) & np.isfinite(ranges)
    sol = localize(anchors, ranges, mask=los)
    ok = sol.status == "ok"
    pos = sol.position.copy()
    status = np.where(ok, "los_only", "fallback_all").astype(object)
    if (~ok).any():
        alls = localize(anchors, ranges[~ok])
        pos[~ok] = alls.position
        status[~ok] = np.where(alls.status == "ok", "fallback_all", alls.status)
    return pos, status


def chen_weighted(anchors, ranges, analysis=None) -> tuple[np.ndarray, np.ndarray]:
    """Chen (1999) residual weighting over all subsets of size >= D+1."""
    an = subset_residuals(anchors, ranges) if analysis is None else analysis
    pos = weighted_subset_position(an)
    status = np.where(np.isfinite(pos).all(axis=1), "ok", "no_subset").astype(object)
    return pos, status


def p4_mitigation(anchors, ranges, nlos, analysis=None) -> tuple[np.ndarray, np.ndarray]:
    """P4 Algorithm 1 (see the module docstring).

    Parameters
    ----------
    anchors : ndarray (N, D)
    ranges : ndarray (E, N)
    nlos : ndarray of bool (E, N)
        The classifier's NLOS decision per anchor-tag range.
    analysis : SubsetAnalysis, optional
        All-subset analysis of these epochs (reused for the weighted branch).

    Returns
    -------
    positions : ndarray (E, D)
    status : ndarray of str (E,)
        ``"los_correct"`` (lines 5-11) or ``"subset_weighted"`` (lines 12-18), or the
        solver's failure status.
    """
    anchors = np.asarray(anchors, float)
    ranges = np.asarray(ranges, float)
    nlos = np.asarray(nlos, bool)
    d = _dims(anchors)
    e, n = ranges.shape
    los = ~nlos & np.isfinite(ranges)
    first = localize(anchors, ranges, mask=los)
    a_ok = (first.status == "ok") & (los.sum(axis=1) >= d + 1)
    pos = np.full((e, d), np.nan)
    status = np.full(e, "subset_weighted", dtype=object)
    if a_ok.any():
        dist = np.linalg.norm(anchors[None, :, :] - first.position[a_ok][:, None, :], axis=2)
        corrected = np.where(nlos[a_ok], dist, ranges[a_ok])
        second = localize(anchors, corrected)
        pos[a_ok] = second.position
        status[a_ok] = np.where(second.status == "ok", "los_correct", second.status)
    b = ~a_ok
    if b.any():
        an = subset_residuals(anchors, ranges[b]) if analysis is None else _take(analysis, b)
        # subsets holding every LOS anchor of the epoch (and any NLOS ones)
        allowed = ~np.any(los[b][:, None, :] & ~an.subsets[None, :, :], axis=2)
        pb = weighted_subset_position(an, subset_mask=allowed)
        pos[b] = pb
        status[b] = np.where(np.isfinite(pb).all(axis=1), "subset_weighted", "no_subset")
    return pos, status


def _take(analysis, rows: np.ndarray):
    """The epochs ``rows`` of a SubsetAnalysis (its per-epoch arrays sliced)."""
    from dataclasses import fields, replace

    changes = {}
    n_e = analysis.anchor_residual.shape[0]
    for f in fields(analysis):
        v = getattr(analysis, f.name)
        if isinstance(v, np.ndarray) and f.name != "subsets" and v.shape[:1] == (n_e,):
            changes[f.name] = v[rows]
    return replace(analysis, **changes)
