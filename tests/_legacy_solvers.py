"""The four position solvers as they were before issue 17 moved them onto one core.

Verbatim copies (docstrings dropped) of ``gauss_newton`` (uwbml/localization/multilateration.py),
``tdoa_gauss_newton`` (uwbml/envs/tdoa_scheduling.py), ``locate_lm``
(uwbml/mitigation/calibration/bias_model.py) and ``_fix_single`` (uwbml/envs/anchor_selection.py)
at commit d42d238; tests/test_solve.py checks the ported wrappers against them.
"""

# ruff: noqa
from __future__ import annotations

import numpy as np

from uwbml.localization.multilateration import (
    DEGENERATE_RTOL,
    Solution,
    _initial_status,
    _per_row,
    prepare_ranges,
    _scatter,
    _weights,
    linear_ls,
)
from uwbml.localization.smallmat import normalised_det, sym_solve

_DIM = 3
_C_REG = 0.1
_TOL_M = 1e-3
_MAX_ITER = 10


def gauss_newton(
    anchors,
    ranges,
    mask=None,
    x0=None,
    *,
    reg_point=None,
    c: float = 0.1,
    tol_m: float = 1e-3,
    max_iter: int = 10,
    range_std_m=None,
    allow_underdetermined: bool = False,
    degenerate_rtol: float = DEGENERATE_RTOL,
) -> Solution:
    """Pre-refactor copy (commit d42d238)."""
    anchors, ranges, used, n_nan = prepare_ranges(anchors, ranges, mask)
    if not (np.isfinite(c) and c >= 0):
        raise ValueError(f"c must be finite and >= 0 (1/metres), got {c!r}")
    if not (np.isfinite(tol_m) and tol_m > 0):
        raise ValueError(f"tol_m must be > 0 metres, got {tol_m!r}")
    if int(max_iter) != max_iter or max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
    n_rows, n_anchors = ranges.shape
    dim = anchors.shape[-1]
    weights = _weights(range_std_m, ranges.shape) * used
    status, n_used = _initial_status(used, n_nan, dim)
    _, scatter = _scatter(anchors, used)
    degenerate = (status == "ok") & (normalised_det(scatter) <= degenerate_rtol)
    status[degenerate] = "degenerate"
    if allow_underdetermined:
        status[:] = "ok"

    if reg_point is None:
        x_r = np.median(anchors, axis=-2)
        x_r = np.broadcast_to(x_r, (n_rows, dim)).copy()
    else:
        x_r = _per_row("reg_point", reg_point, n_rows, dim)
        if not np.all(np.isfinite(x_r)):
            raise ValueError("reg_point must be finite")
    if x0 is None:
        x = linear_ls(anchors, ranges, used, degenerate_rtol=degenerate_rtol)[0]
    else:
        x = _per_row("x0", x0, n_rows, dim)
    bad_start = ~np.all(np.isfinite(x), axis=1)
    x[bad_start] = x_r[bad_start]

    a_all = anchors if anchors.ndim == 3 else anchors[None]
    d_all = np.where(used, ranges, 0.0)
    eye = np.eye(dim)
    c2 = float(c) ** 2
    iterations = np.zeros(n_rows, dtype=int)
    active = status == "ok"
    for _ in range(int(max_iter)):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        a = a_all[idx] if a_all.shape[0] > 1 else a_all
        diff = x[idx, None, :] - a  # (b, N, D) anchor -> tag
        dist = np.sqrt(np.einsum("bnd,bnd->bn", diff, diff))
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.where(dist[..., None] > 0, diff / dist[..., None], 0.0)
        w = weights[idx]
        wu = w[..., None] * u
        hess = np.matmul(wu.transpose(0, 2, 1), u) + c2 * eye  # J^T W J + c^2 I
        grad = np.einsum("bnd,bn->bd", wu, d_all[idx] - dist) - c2 * (x[idx] - x_r[idx])
        step, solvable = sym_solve(hess, grad)
        solvable &= np.all(np.isfinite(step), axis=1)
        singular = idx[~solvable]
        status[singular] = "degenerate"
        active[singular] = False
        moved = idx[solvable]
        step = step[solvable]
        x[moved] += step
        iterations[moved] += 1
        done = moved[np.einsum("bd,bd->b", step, step) < tol_m**2]
        active[done] = False
    status[active] = "not_converged"

    has_pos = (status == "ok") | (status == "not_converged")
    x[~has_pos] = np.nan
    dist = np.linalg.norm(a_all - x[:, None, :], axis=-1)
    residuals = np.where(used & has_pos[:, None], ranges - dist, np.nan)  # P4 eq. (6)
    return Solution(
        position=x,
        status=status,
        iterations=iterations,
        residuals=residuals,
        n_used=n_used,
        n_nan=n_nan,
    )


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
    """Pre-refactor copy (commit d42d238)."""
    anchors_m = np.asarray(anchors_m, dtype=float)
    ii = np.where(valid, initiators, 0)
    jj = np.where(valid, responders, 0)
    w = valid.astype(float)
    d = np.where(valid, tdoa_m, 0.0)
    n_rows = d.shape[0]
    x = np.broadcast_to(np.asarray(x0, dtype=float), (n_rows, 3)).copy()
    ai, aj = anchors_m[ii], anchors_m[jj]  # (B, M, 3)

    def model(xx):
        vi, vj = xx[:, None, :] - ai, xx[:, None, :] - aj
        ri = np.maximum(np.linalg.norm(vi, axis=-1), 1e-9)
        rj = np.maximum(np.linalg.norm(vj, axis=-1), 1e-9)
        res = (d - (rj - ri)) * w
        jac = (vj / rj[..., None] - vi / ri[..., None]) * w[..., None]
        return res, jac

    mu = np.full(n_rows, damping)
    res, jac = model(x)
    cost = np.einsum("bm,bm->b", res, res)
    eye = np.eye(3)
    for _ in range(n_iter):
        h = np.einsum("bmi,bmj->bij", jac, jac)
        g = np.einsum("bmi,bm->bi", jac, res)
        h = h + mu[:, None, None] * (np.trace(h, axis1=1, axis2=2)[:, None, None] / 3 + 1e-9) * eye
        step, solved = sym_solve(h, g)
        cand = x + np.where(solved[:, None], step, 0.0)
        res_c, jac_c = model(cand)
        cost_c = np.einsum("bm,bm->b", res_c, res_c)
        better = solved & (cost_c <= cost)
        x = np.where(better[:, None], cand, x)
        res = np.where(better[:, None], res_c, res)
        jac = np.where(better[:, None, None], jac_c, jac)
        cost = np.where(better, cost_c, cost)
        mu = np.where(better, mu * 0.3, mu * 10.0)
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


def locate_lm(
    anchors_m,
    ranges_m,
    x0_m=None,
    *,
    dz_m=None,
    max_iter: int = 100,
    tol_m: float = 1e-10,
    mu0: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray]:
    """Pre-refactor copy (commit d42d238)."""
    R = np.atleast_2d(np.asarray(ranges_m, dtype=float))
    n_e, n_a = R.shape
    A = np.asarray(anchors_m, dtype=float)
    if A.ndim == 2:
        A = np.broadcast_to(A, (n_e, *A.shape))
    if A.shape[:2] != (n_e, n_a):
        raise ValueError(f"anchors_m shape {A.shape} does not match ranges_m shape {R.shape}")
    dim = A.shape[2]
    dz2 = np.zeros((n_e, n_a)) if dz_m is None else np.broadcast_to(
        np.asarray(dz_m, dtype=float) ** 2, (n_e, n_a)
    )
    w = np.isfinite(R).astype(float)
    Rf = np.where(w > 0, R, 0.0)
    if x0_m is None:
        x = (A * w[..., None]).sum(1) / np.maximum(w.sum(1), 1)[:, None]
    else:
        x = np.array(x0_m, dtype=float, copy=True).reshape(n_e, dim)
    ok = w.sum(1) >= dim

    def cost_jac(x):
        diff = x[:, None, :] - A
        d = np.sqrt((diff**2).sum(-1) + dz2)
        res = (d - Rf) * w
        J = diff / np.maximum(d, 1e-9)[..., None] * w[..., None]
        return res, J, (res**2).sum(1)

    mu = np.full(n_e, mu0)
    res, J, cost = cost_jac(x)
    active = ok.copy()
    converged = np.zeros(n_e, dtype=bool)
    eye = np.eye(dim)
    for _ in range(max_iter):
        if not active.any():
            break
        H = np.einsum("eai,eaj->eij", J, J)
        gvec = np.einsum("eai,ea->ei", J, res)
        Hd = H + mu[:, None, None] * (np.einsum("eii->ei", H)[:, :, None] * eye + 1e-12 * eye)
        step = -np.linalg.solve(Hd, gvec[..., None])[..., 0]
        step[~active] = 0.0
        x_new = x + step
        res_n, J_n, cost_n = cost_jac(x_new)
        better = active & (cost_n <= cost)
        x[better], res[better], J[better], cost[better] = (
            x_new[better], res_n[better], J_n[better], cost_n[better]
        )
        mu = np.where(better, mu / 3.0, np.where(active, mu * 4.0, mu))
        small = np.linalg.norm(step, axis=1) < tol_m
        done = active & ((better & small) | (mu > 1e12))
        converged |= done & small
        active &= ~done
    x[~ok] = np.nan
    return x, converged & ok


def _fix_single(anchors: np.ndarray, ranges: np.ndarray, used: np.ndarray, x_r: np.ndarray, n_nan: int):
    """Pre-refactor copy (commit d42d238)."""
    a = anchors[used]
    d = ranges[used]
    n = len(a)
    if n < _DIM + 1:
        return None, ("nan_range" if n + n_nan >= _DIM + 1 else "too_few_anchors")
    cen = a.mean(axis=0)
    ac = a - cen
    scatter = ac.T @ ac
    scale = (np.trace(scatter) / _DIM) ** _DIM
    if scale <= 0 or np.linalg.det(scatter) / scale <= DEGENERATE_RTOL:
        return None, "degenerate"
    beta = np.einsum("ij,ij->i", ac, ac) - d * d
    x = np.linalg.solve(scatter, 0.5 * ((beta - beta.mean()) @ ac)) + cen
    if not np.all(np.isfinite(x)):
        x = x_r.copy()
    c2 = _C_REG**2
    eye = c2 * np.eye(_DIM)
    for _ in range(_MAX_ITER):
        diff = x - a
        dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        u = diff / np.where(dist > 0, dist, 1.0)[:, None]
        step = np.linalg.solve(u.T @ u + eye, u.T @ (d - dist) - c2 * (x - x_r))
        if not np.all(np.isfinite(step)):
            return None, "degenerate"
        x = x + step
        if step @ step < _TOL_M**2:
            return x, "ok"
    return x, "not_converged"
