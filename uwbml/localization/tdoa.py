"""TDOA multilateration (P6 eq. 14) on the shared solver core (:mod:`.solve`).

Moved here from :mod:`uwbml.envs.tdoa_scheduling` (which re-exports it): issue 17.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .solve import P6_LM, TdoaResiduals, solve

__all__ = ["tdoa_gauss_newton"]


def tdoa_gauss_newton(
    anchors_m: np.ndarray,
    initiators: np.ndarray,
    responders: np.ndarray,
    tdoa_m: np.ndarray,
    valid: np.ndarray,
    x0: np.ndarray,
    *,
    n_iter: int = 15,
    damping: float = 1e-3,
    margin_m: float | None = 2.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched TDOA multilateration, P6 eq. (14), by Levenberg-damped Gauss-Newton.

    Minimises ``sum_m (||x - a_j|| - ||x - a_i|| - d_m)^2`` per row.

    Parameters
    ----------
    anchors_m : ndarray (N, 3)
    initiators, responders : ndarray of int (B, M)
        Anchor pair of each equation (reference ``i``, responder ``j``).
    tdoa_m : ndarray (B, M)
        Measured distance differences ``d_Tj - d_Ti``, metres.
    valid : ndarray of bool (B, M)
        Equations to use; a non-finite ``tdoa_m`` is never used (as if not valid).
    x0 : ndarray (B, 3) or (3,)
        Start point.
    n_iter : int
    damping : float
        Initial Levenberg damping (m^0, relative to the unit Jacobian rows).
    margin_m : float or None, default 2.0
        A solution farther than this outside the anchors' bounding box is rejected
        (``ok`` False): single-slot hyperbolic fits with a biased reference can run
        off to a far branch; ``None`` disables the check.

    Returns
    -------
    x : ndarray (B, 3)
        Estimates (NaN where ``ok`` is False).
    ok : ndarray of bool (B,)
        At least 3 equations over at least 4 distinct anchors and a finite solution.
    residual_m : ndarray (B, M)
        ``d_m - (||x - a_j|| - ||x - a_i||)`` at the solution, NaN where not valid.
    """
    anchors_m = np.asarray(anchors_m, dtype=float)
    tdoa_m = np.asarray(tdoa_m, dtype=float)
    valid = np.asarray(valid, dtype=bool) & np.isfinite(tdoa_m)  # a NaN measurement is no equation
    ii = np.where(valid, initiators, 0)
    jj = np.where(valid, responders, 0)
    n_rows = tdoa_m.shape[0]
    x = np.broadcast_to(np.asarray(x0, dtype=float), (n_rows, 3)).copy()
    model = TdoaResiduals(anchors_m, ii, jj, tdoa_m, valid.astype(float))
    lm = replace(P6_LM, mu0=float(damping))
    it = solve(model, x, damping=lm, max_iter=n_iter, fixed_iter=True)
    x = it.x
    res = model.evaluate(x, np.arange(n_rows))[0]
    n_eq = valid.sum(axis=1)
    used = np.zeros((n_rows, anchors_m.shape[0]), dtype=bool)
    r_idx = np.broadcast_to(np.arange(n_rows)[:, None], ii.shape)
    used[r_idx[valid], ii[valid]] = True
    used[r_idx[valid], jj[valid]] = True
    ok = (n_eq >= 3) & (used.sum(axis=1) >= 4) & np.all(np.isfinite(x), axis=1)
    if margin_m is not None:
        lo, hi = anchors_m.min(axis=0) - margin_m, anchors_m.max(axis=0) + margin_m
        ok &= np.all((x >= lo) & (x <= hi), axis=1)
    x = np.where(ok[:, None], x, np.nan)
    return x, ok, np.where(valid, res, np.nan)
