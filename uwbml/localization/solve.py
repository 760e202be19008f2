"""One batched Gauss-Newton / Levenberg-Marquardt core over residual models.

Every position solver of the package runs through :func:`solve`:

* P4 regularised Gauss-Newton (:func:`uwbml.localization.gauss_newton`): ranges, a
  Gaussian prior, every step taken (:data:`P4`);
* P6 TDOA multilateration (:func:`uwbml.envs.tdoa_scheduling.tdoa_gauss_newton`): TDOA
  pairs, Levenberg damping with isotropic scaling, a fixed number of iterations
  (:data:`P6_LM`);
* De Preter's positioning step (:func:`uwbml.mitigation.calibration.locate_lm`): ranges
  with a known height offset and a bias model's correction, Marquardt damping
  (:data:`DEPRETER_LM`).

A *residual model* holds the measurements of ``B`` rows (epochs, or epoch x subset
pairs) and, for a batch of positions, returns the residuals ``r = measured - model``
(metres) of its ``M`` equations and the model's Jacobian ``J = d model / d x``; the
core minimises ``sum_m w_m r_m^2 + c^2 ||x - x_r||^2`` (``c = 0`` without a prior) with
normal-equation steps ``(J^T W J + c^2 I + damping) dx = J^T W r - c^2 (x - x_r)`` solved
by :func:`uwbml.localization.smallmat.sym_solve` (2-D and 3-D; singular rows never
raise).  Only rows still active are evaluated in each iteration.

:func:`solve_ranges_one` is the one-epoch fast path of the P4 solver (no batch
axis, no argument checks): the anchor-selection environment calls it every step.

The prior is not damping: P4's ``c^2 I`` is part of the objective and moves the
minimiser (about 2 cm for ``c = 0.1``), while Levenberg-Marquardt damping vanishes at
convergence, so the presets keep them apart (docs/design/localization_engine.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InvalidValueError
from .smallmat import sym_solve

__all__ = [
    "DEPRETER_LM",
    "P4",
    "P6_LM",
    "Damping",
    "Iterates",
    "P4Settings",
    "RangeResiduals",
    "TdoaResiduals",
    "scalar_tdoa_exact",
    "solve",
    "solve_ranges_one",
    "solve_ranges_rows",
    "tdoa_fix_one",
]


@dataclass(frozen=True)
class P4Settings:
    """P4's solver settings (Flueratoru et al., IPIN 2021, sec. III-A).

    Attributes
    ----------
    c : float
        Prior coefficient, 1/m (the inverse standard deviation of the prior at ``x_r``).
    tol_m : float
        Step-norm tolerance, m.
    max_iter : int
        Iteration cap ``k_max``.
    has_fix : tuple of str
        Statuses whose position is kept (``not_converged`` keeps P4's last iterate).
    """

    c: float = 0.1
    tol_m: float = 1e-3
    max_iter: int = 10
    has_fix: tuple[str, ...] = ("ok", "not_converged")


#: the P4 defaults every range localisation of the package uses
P4 = P4Settings()


@dataclass(frozen=True)
class Damping:
    """Levenberg-Marquardt damping with accept / reject on the cost.

    Each step solves ``(H + mu (S + floor I)) dx = g`` where ``S`` is
    ``trace(H) / D * I`` (``scale="trace"``, Levenberg, isotropic) or ``diag(H)``
    (``scale="diag"``, Marquardt).  A step is taken only if the cost does not grow;
    then ``mu *= down``, else ``mu *= up``.  A row stops once ``mu > mu_max``.
    """

    mu0: float = 1e-3
    scale: str = "trace"
    floor: float = 1e-9
    down: float = 0.3
    up: float = 10.0
    mu_max: float = np.inf

    def __post_init__(self):
        if self.scale not in ("trace", "diag"):
            raise InvalidValueError(f"Damping.scale must be 'trace' or 'diag', got {self.scale!r}")
        if not (self.mu0 > 0 and 0 < self.down < 1 < self.up):
            raise InvalidValueError(f"Damping needs mu0 > 0 and 0 < down < 1 < up, got {self}")


#: P6 (TDOA, eq. 14): Levenberg, isotropic trace scaling, x0.3 / x10
P6_LM = Damping(mu0=1e-3, scale="trace", floor=1e-9, down=0.3, up=10.0)
#: De Preter et al. (seed 001 eq. 4): Marquardt diag scaling, /3 / x4, stop above 1e12
DEPRETER_LM = Damping(mu0=1e-3, scale="diag", floor=1e-12, down=1 / 3, up=4.0, mu_max=1e12)


@dataclass(frozen=True)
class Iterates:
    """What :func:`solve` returns (the wrappers turn it into their statuses).

    Attributes
    ----------
    x : ndarray of shape (B, D)
        Last accepted iterate (the start for rows never active).
    iterations : ndarray of shape (B,), int
        Steps taken (accepted steps with damping).
    converged : ndarray of shape (B,), bool
        The stopping rule met (a step shorter than ``tol_m``); False with ``fixed_iter``.
    singular : ndarray of shape (B,), bool
        Undamped solves only: a normal matrix was singular or the step not finite (the
        row stopped there).
    cost : ndarray of shape (B,)
        With damping: ``sum w r^2`` (plus the prior term) at ``x``; NaN for rows never
        active and for every row of an undamped solve (it never needs the cost).
    """

    x: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    singular: np.ndarray
    cost: np.ndarray


class RangeResiduals:
    """Range equations ``r_i = (R_i - b_i) - sqrt(||x - a_i||^2 + dz_i^2)`` of ``B`` rows.

    Parameters
    ----------
    anchors : ndarray of shape (N, D) or (B, N, D)
        Anchor coordinates in the solved dimensions, m.
    ranges : ndarray of shape (B, N)
        Measured ranges ``R``, m (ignored where ``weights`` is 0).
    weights : ndarray of shape (B, N)
        ``1 / sigma^2`` per range; 0 for unused ranges.
    dz : ndarray of shape (N,) or (B, N), optional
        Known offset along an unsolved axis (anchor height minus tag height in 2-D), m.
    offset : ndarray of shape (B, N), optional
        A bias model's range correction ``b`` evaluated at the measurements, m
        (subtracted from ``R``; it does not depend on ``x``).
    floor_m : float, default 0
        Distances at most this give a zero Jacobian row (0: only coincident points).
    """

    def __init__(self, anchors, ranges, weights, *, dz=None, offset=None, floor_m: float = 0.0):
        self.anchors = anchors if anchors.ndim == 3 else anchors[None]
        d = np.where(weights > 0, ranges, 0.0)
        if offset is not None:
            d = d - np.where(weights > 0, offset, 0.0)
        self.d = d
        self.w = weights
        self.dz2 = None if dz is None else np.broadcast_to(np.asarray(dz, float) ** 2, ranges.shape)
        self.floor_m = float(floor_m)

    def distances(self, x, idx=None):
        a = self.anchors if self.anchors.shape[0] == 1 or idx is None else self.anchors[idx]
        diff = x[:, None, :] - a
        sq = np.einsum("bnd,bnd->bn", diff, diff)
        if self.dz2 is not None:
            sq = sq + (self.dz2 if idx is None else self.dz2[idx])
        return diff, np.sqrt(sq)

    def evaluate(self, x, idx):
        diff, dist = self.distances(x, idx)
        with np.errstate(invalid="ignore", divide="ignore"):
            jac = np.where(dist[..., None] > self.floor_m, diff / dist[..., None], 0.0)
        return self.d[idx] - dist, jac


class TdoaResiduals:
    """TDOA pair equations ``r_m = d_m - (||x - a_j|| - ||x - a_i||)`` of ``B`` rows (P6 eq. 14).

    Parameters
    ----------
    anchors : ndarray of shape (N, D)
    ref, resp : ndarray of int, shape (B, M)
        Reference anchor ``i`` and responder ``j`` of each equation.
    tdoa : ndarray of shape (B, M)
        Measured distance differences ``d_Tj - d_Ti``, m.
    weights : ndarray of shape (B, M)
        0 for unused equations (their ``tdoa`` may be NaN).
    floor_m : float, default 1e-9
        Distances are floored at this (a tag on an anchor).
    """

    def __init__(self, anchors, ref, resp, tdoa, weights, *, floor_m: float = 1e-9):
        use = weights > 0
        self.ai = anchors[np.where(use, ref, 0)]
        self.aj = anchors[np.where(use, resp, 0)]
        self.d = np.where(use, tdoa, 0.0)
        self.w = weights
        self.floor_m = float(floor_m)

    def evaluate(self, x, idx):
        vi, vj = x[:, None, :] - self.ai[idx], x[:, None, :] - self.aj[idx]
        ri = np.maximum(np.linalg.norm(vi, axis=-1), self.floor_m)
        rj = np.maximum(np.linalg.norm(vj, axis=-1), self.floor_m)
        return self.d[idx] - (rj - ri), vj / rj[..., None] - vi / ri[..., None]


def _solve_rows(mat: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row-wise ``mat x = rhs``: :func:`sym_solve` in 2-D / 3-D, else full-rank rows by LAPACK."""
    if mat.shape[-1] in (2, 3):
        return sym_solve(mat, rhs)
    ok = np.linalg.matrix_rank(mat) == mat.shape[-1]
    x = np.full(rhs.shape, np.nan)
    if ok.any():
        x[ok] = np.linalg.solve(mat[ok], rhs[ok][..., None])[..., 0]
    return x, ok


def _normal(model, x, idx, prior_point, c2, with_cost=True):
    """Hessian ``J^T W J (+ c^2 I)``, gradient and cost (None unless asked) of rows ``idx`` at ``x``.

    The undamped path forms ``J^T W J`` by ``matmul`` and the damped one by ``einsum``: the
    operations (and so the rounding) the P4 and the P6 / De Preter solvers always used, so
    diverging or ill-conditioned rows, where last-bit differences grow, keep their results.
    """
    r, jac = model.evaluate(x, idx)
    w = model.w[idx]
    wj = w[..., None] * jac
    hess = np.matmul(wj.transpose(0, 2, 1), jac) if not with_cost else np.einsum("bmi,bmj->bij", wj, jac)
    grad = np.einsum("bmd,bm->bd", wj, r)
    cost = np.einsum("bm,bm->b", w * r, r) if with_cost else None
    if c2:
        dev = x - prior_point[idx]
        hess = hess + c2 * np.eye(x.shape[1])
        grad = grad - c2 * dev
        if with_cost:
            cost = cost + c2 * np.einsum("bd,bd->b", dev, dev)
    return hess, grad, cost


def solve(
    model,
    x0: np.ndarray,
    *,
    active: np.ndarray | None = None,
    prior_point: np.ndarray | None = None,
    c: float = 0.0,
    damping: Damping | None = None,
    tol_m: float = 1e-3,
    max_iter: int = 10,
    fixed_iter: bool = False,
) -> Iterates:
    """Minimise a residual model's weighted cost from ``x0``, all rows at once.

    Parameters
    ----------
    model : RangeResiduals or TdoaResiduals
        Anything with ``w`` (B, M) and ``evaluate(x (b, D), idx (b,)) -> (r (b, M), J (b, M, D))``.
    x0 : ndarray of shape (B, D)
        Start (finite on active rows); not modified.
    active : ndarray of bool, shape (B,), optional
        Rows to solve (default all); the others keep ``x0``.
    prior_point, c : ndarray of shape (B, D), float
        Gaussian prior ``c^2 ||x - x_r||^2`` (``c = 0``: none).
    damping : Damping, optional
        None: plain Gauss-Newton, every step taken; a singular normal matrix stops the
        row (``singular``).  Otherwise Levenberg-Marquardt with accept / reject.
    tol_m : float
        A row converges when its step (taken or, with damping, proposed after an
        accepted one) is shorter than this, m.
    max_iter : int
        Iteration cap.
    fixed_iter : bool
        Run all ``max_iter`` iterations (no convergence test), as P6 does.

    Returns
    -------
    Iterates
    """
    n_rows, dim = x0.shape
    x = np.array(x0, dtype=float)
    c2 = float(c) ** 2
    active = np.ones(n_rows, bool) if active is None else np.array(active, bool)
    iterations = np.zeros(n_rows, dtype=int)
    converged = np.zeros(n_rows, bool)
    singular = np.zeros(n_rows, bool)
    cost = np.full(n_rows, np.nan)
    tol2 = float(tol_m) ** 2
    if damping is None:
        for _ in range(int(max_iter)):
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            hess, grad, _ = _normal(model, x[idx], idx, prior_point, c2, with_cost=False)
            step, ok = _solve_rows(hess, grad)
            ok &= np.all(np.isfinite(step), axis=1)
            singular[idx[~ok]] = True
            active[idx[~ok]] = False
            moved, step = idx[ok], step[ok]
            x[moved] += step
            iterations[moved] += 1
            if not fixed_iter:
                done = moved[np.einsum("bd,bd->b", step, step) < tol2]
                converged[done] = True
                active[done] = False
        return Iterates(x, iterations, converged, singular, cost)

    idx0 = np.flatnonzero(active)
    hess = np.zeros((n_rows, dim, dim))
    grad = np.zeros((n_rows, dim))
    if idx0.size:
        hess[idx0], grad[idx0], cost[idx0] = _normal(model, x[idx0], idx0, prior_point, c2)
    mu = np.full(n_rows, float(damping.mu0))
    eye = np.eye(dim)
    idx = idx0
    for _ in range(int(max_iter)):
        if idx.size == 0:
            break
        full = idx.size == n_rows  # every row active (always with fixed_iter): views, no copies
        sel = slice(None) if full else idx
        h = hess[sel]
        if damping.scale == "trace":
            s = (np.trace(h, axis1=1, axis2=2) / dim + damping.floor)[:, None, None] * eye
        else:
            s = np.einsum("bii->bi", h)[:, :, None] * eye + damping.floor * eye
        step, ok = _solve_rows(h + mu[sel, None, None] * s, grad[sel])
        step = np.where(ok[:, None], step, 0.0)
        cand = x[sel] + step
        h_c, g_c, cost_c = _normal(model, cand, sel, prior_point, c2)
        better = ok & (cost_c <= cost[sel])
        if full:
            x = np.where(better[:, None], cand, x)
            hess = np.where(better[:, None, None], h_c, hess)
            grad = np.where(better[:, None], g_c, grad)
            cost = np.where(better, cost_c, cost)
            iterations += better
        else:
            take = idx[better]
            x[take], hess[take], grad[take], cost[take] = cand[better], h_c[better], g_c[better], cost_c[better]
            iterations[take] += 1
        mu[sel] = np.where(better, mu[sel] * damping.down, mu[sel] * damping.up)
        if not fixed_iter:
            small = ok & (np.einsum("bd,bd->b", step, step) < tol2)
            done = (better & small) | (mu[sel] > damping.mu_max)
            if done.any():
                rows = np.arange(n_rows) if full else idx
                converged[rows[done & small]] = True
                active[rows[done]] = False
                idx = np.flatnonzero(active)
    return Iterates(x, iterations, converged, singular, cost)


# ---------------------------------------------------------------- one-epoch fast paths
# The environments localise one epoch (one TDOA slot) per step, where the batched core's fixed
# overhead dominates.  The fast paths below do the floating-point operations of the code they
# stand for in the same order: the same numpy / BLAS / LAPACK calls where those decide the
# rounding (matmul and the LU solve: OpenBLAS accumulates with fused multiply-adds, which plain
# Python cannot reproduce), plain IEEE scalar arithmetic where numpy's elementwise ufuncs did it
# (+, -, *, /, sqrt are correctly rounded either way).  Results are bit-identical; only the
# Python and dispatch overhead goes (tests/test_solve.py, tests/test_env_legacy.py).

try:  # the gufuncs behind numpy.linalg.solve / det without their per-call wrapper (5 of 7 us)
    from numpy.linalg import _umath_linalg

    _solve1, _det = _umath_linalg.solve1, _umath_linalg.det
except (ImportError, AttributeError):  # pragma: no cover - a numpy without them: the public API
    def _solve1(a, b):
        return np.linalg.solve(a, b[..., None])[..., 0]

    _det = np.linalg.det


def _solve_nan(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x = b`` (stacked), NaN rows where ``a`` is singular (numpy.linalg.solve raises instead)."""
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        try:
            return _solve1(a, b)
        except np.linalg.LinAlgError:  # pragma: no cover - the public-API fallback: row by row
            out = np.full(b.shape, np.nan)
            for i in range(len(a)):
                try:
                    out[i] = np.linalg.solve(a[i], b[i])
                except np.linalg.LinAlgError:
                    pass
            return out


def solve_ranges_one(anchors, ranges, x_r, *, settings: P4Settings = P4, degenerate_rtol: float = 1e-9):
    """One epoch of P4's solver on the ranges it uses (the fast path of :func:`solve`).

    :func:`uwbml.localization.linear_ls` start, then regularised Gauss-Newton with
    ``settings`` (P4 eqs. (4)-(5)) and the statuses of :data:`uwbml.localization.STATUS`
    (``too_few_anchors`` / ``nan_range`` are the caller's: it knows the mask).  For the one
    row of an environment step the batched path's fixed overhead dominates, so the same
    steps are done without a batch axis; tests check both agree to 1e-9 m.
    :func:`solve_ranges_rows` runs it on many epochs at once, row for row bit-identical.

    Parameters
    ----------
    anchors : ndarray of shape (n, D)
        The used anchors (``n >= D + 1``), m.
    ranges : ndarray of shape (n,)
        Their finite ranges, m.
    x_r : ndarray of shape (D,)
        The prior's centre.

    Returns
    -------
    x : ndarray of shape (D,) or None
    status : str
        ``ok``, ``degenerate`` or ``not_converged``.
    """
    a, d = anchors, ranges
    n, dim = a.shape
    cen = np.add.reduce(a, axis=0) / n  # a.mean(axis=0): the same sum, divided by the count
    ac = a - cen
    scatter = ac.T @ ac
    scale = (scatter.trace() / dim) ** dim  # normalised_det without the batch machinery
    if scale <= 0 or _det(scatter) / scale <= degenerate_rtol:
        return None, "degenerate"
    beta = np.einsum("ij,ij->i", ac, ac) - d * d
    # nonsingular here (its LU, the one det just used, has no zero pivot): the gufunc never fails
    x = _solve1(scatter, 0.5 * ((beta - np.add.reduce(beta) / n) @ ac)) + cen
    if not all(map(math.isfinite, x.tolist())):
        x = np.array(x_r, dtype=float)
    c2 = settings.c**2
    eye = c2 * np.eye(dim)
    tol2 = settings.tol_m**2
    for _ in range(settings.max_iter):
        diff = x - a
        dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        u = diff / np.where(dist > 0, dist, 1.0)[:, None]
        ut = u.T
        if c2 > 0:  # u^T u + c^2 I is positive definite: LU never meets a zero pivot
            step = _solve1(ut @ u + eye, ut @ (d - dist) - c2 * (x - x_r))
        else:
            try:
                step = np.linalg.solve(ut @ u + eye, ut @ (d - dist) - c2 * (x - x_r))
            except np.linalg.LinAlgError:  # c = 0 and the directions span less than D
                return None, "degenerate"
        if not all(map(math.isfinite, step.tolist())):
            return None, "degenerate"
        x = x + step
        if step @ step < tol2:
            return x, "ok"
    return x, "not_converged"


_RANGE_STATUS = np.array(["", "ok", "degenerate", "not_converged"])


def solve_ranges_rows(anchors, ranges, used, x_r, *, settings: P4Settings = P4, degenerate_rtol: float = 1e-9):
    """:func:`solve_ranges_one` on many epochs at once, each row bit-identical to it.

    Rows are grouped by their number of used anchors (a loop over at most N group sizes); a
    group runs the steps of :func:`solve_ranges_one` on stacked arrays, whose matmul and LU
    call the same BLAS / LAPACK kernels per matrix as the unstacked calls.

    Parameters
    ----------
    anchors : ndarray of shape (B, N, D)
        Anchor positions of each row, m.
    ranges : ndarray of shape (B, N)
        Ranges, m (read where ``used``; must be finite there).
    used : ndarray of bool, shape (B, N)
        The anchors each row localises with, in index order (``anchors[b][used[b]]``).
    x_r : ndarray of shape (B, D)
        The prior's centre of each row.

    Returns
    -------
    x : ndarray of shape (B, D)
        The fix; NaN where none (``degenerate``, or fewer than D + 1 anchors).
    status : ndarray of str, shape (B,)
        ``ok``, ``degenerate``, ``not_converged``, or ``""`` for rows with fewer than
        D + 1 used anchors (their status is the caller's: ``too_few_anchors`` / ``nan_range``).
    """
    n_rows, _, dim = anchors.shape
    x_out = np.full((n_rows, dim), np.nan)
    code = np.zeros(n_rows, dtype=np.intp)
    counts = np.count_nonzero(used, axis=1)
    for n in np.unique(counts[counts >= dim + 1]).tolist():
        rows = np.flatnonzero(counts == n)
        sel = used[rows]
        a = anchors[rows][sel].reshape(len(rows), n, dim)
        d = ranges[rows][sel].reshape(len(rows), n)
        x_out[rows], code[rows] = _ranges_group(a, d, x_r[rows], settings, degenerate_rtol)
    return x_out, _RANGE_STATUS[code]


def _ranges_group(a, d, x_r, settings: P4Settings, degenerate_rtol: float):
    """:func:`solve_ranges_one` on G rows of the same anchor count: a (G, n, D), d (G, n), x_r (G, D)."""
    g, n, dim = a.shape
    cen = np.add.reduce(a, axis=1) / n
    ac = a - cen[:, None, :]
    scatter = ac.transpose(0, 2, 1) @ ac
    scale = (np.trace(scatter, axis1=1, axis2=2) / dim) ** dim
    with np.errstate(divide="ignore", invalid="ignore"):
        degenerate = (scale <= 0) | (_det(scatter) / scale <= degenerate_rtol)
    x = np.full((g, dim), np.nan)
    code = np.full(g, 2, dtype=np.intp)  # degenerate
    rows = np.flatnonzero(~degenerate)
    if rows.size == 0:
        return x, code
    a, d, x_r, ac, cen = a[rows], d[rows], x_r[rows], ac[rows], cen[rows]
    beta = np.einsum("gij,gij->gi", ac, ac) - d * d
    rhs = 0.5 * ((beta - (np.add.reduce(beta, axis=1) / n)[:, None])[:, None, :] @ ac)[:, 0]
    xs = _solve1(scatter[rows], rhs) + cen
    bad = ~np.isfinite(xs).all(axis=1)
    xs[bad] = x_r[bad]
    c2 = settings.c**2
    eye = c2 * np.eye(dim)
    tol2 = settings.tol_m**2
    sub = np.full(len(rows), 3, dtype=np.intp)  # not_converged unless it stops earlier
    active = np.arange(len(rows))
    for _ in range(settings.max_iter):
        if active.size == 0:
            break
        xa = xs[active]
        diff = xa[:, None, :] - a[active]
        dist = np.sqrt(np.einsum("gij,gij->gi", diff, diff))
        u = diff / np.where(dist > 0, dist, 1.0)[..., None]
        ut = u.transpose(0, 2, 1)
        rhs = (ut @ (d[active] - dist)[..., None])[..., 0] - c2 * (xa - x_r[active])
        step = _solve1(ut @ u + eye, rhs) if c2 > 0 else _solve_nan(ut @ u + eye, rhs)
        finite = np.isfinite(step).all(axis=1)
        sub[active[~finite]] = 2
        moved = active[finite]
        step = step[finite]
        xs[moved] = xa[finite] + step
        done = _row_dot(step) < tol2
        sub[moved[done]] = 1
        active = moved[~done]
    keep = sub != 2
    x[rows[keep]] = xs[keep]
    code[rows] = sub
    return x, code


def _row_dot(v: np.ndarray) -> np.ndarray:
    """``v[i] @ v[i]`` of every row, by the dot kernel the 1-D ``@`` uses (numpy >= 2: vecdot)."""
    if hasattr(np, "vecdot"):
        return np.vecdot(v, v)
    return np.array([r @ r for r in v])  # pragma: no cover - numpy 1.x


# ------------------------------------------------------------------ TDOA, one slot
_FLOOR_M = 1e-9  # TdoaResiduals' distance floor


def _sum_contig(q: list[float]) -> float:
    """``einsum("bm,bm->b")`` of one row as numpy's contiguous sum-of-products kernel rounds it.

    numpy (einsum_sumprod.c.src, baseline x86-64 build: two float64 lanes, no FMA) accumulates
    blocks of eight products lane-wise from the last vector of the block to the first, then
    the tail two by two (the missing lane zero), and adds the lanes; ``q`` are the products.
    """
    l0 = l1 = 0.0
    m, i = len(q), 0
    while m - i >= 8:
        l0 = q[i] + (q[i + 2] + (q[i + 4] + (q[i + 6] + l0)))
        l1 = q[i + 1] + (q[i + 3] + (q[i + 5] + (q[i + 7] + l1)))
        i += 8
    while i < m:
        l0 = q[i] + l0
        l1 = (q[i + 1] if i + 1 < m else 0.0) + l1
        i += 2
    return 0.0 + (l0 + l1)


_KERNELS_OK: bool | None = None


def scalar_tdoa_exact() -> bool:
    """Whether this numpy rounds its reductions the way :func:`tdoa_fix_one` replays them.

    Checked once on random data: the contiguous einsum kernel (:func:`_sum_contig`), the strided
    ones (in order), the 3-vector norm, the trace and ``x ** 3``.  Where a build differs (other
    SIMD widths, fused multiply-adds), callers use :func:`uwbml.localization.tdoa.tdoa_gauss_newton`.
    """
    global _KERNELS_OK
    if _KERNELS_OK is None:
        _KERNELS_OK = _check_kernels()
    return _KERNELS_OK


def _check_kernels() -> bool:
    rng = np.random.default_rng(20261218)
    for m in range(1, 26):
        p = rng.standard_normal((1, m, 3)) * rng.uniform(0.1, 10.0)
        p2 = rng.standard_normal((1, m, 3))
        q = rng.standard_normal((1, m)) * rng.uniform(0.1, 10.0)
        q2 = rng.standard_normal((1, m))
        pl, p2l, ql, q2l = p[0].tolist(), p2[0].tolist(), q[0].tolist(), q2[0].tolist()
        if float(np.einsum("bm,bm->b", q, q2)[0]) != _sum_contig([v * w for v, w in zip(ql, q2l, strict=True)]):
            return False
        h = np.einsum("bmi,bmj->bij", p, p2)[0]
        g = np.einsum("bmd,bm->bd", p, q)[0]
        for i in range(3):
            if float(g[i]) != _seq([r[i] * v for r, v in zip(pl, ql, strict=True)]):
                return False
            for j in range(3):
                if float(h[i, j]) != _seq([r[i] * r2[j] for r, r2 in zip(pl, p2l, strict=True)]):
                    return False
        nrm = np.linalg.norm(p, axis=-1)[0].tolist()
        if nrm != [math.sqrt((r[0] * r[0] + r[1] * r[1]) + r[2] * r[2]) for r in pl]:
            return False
        mat = rng.standard_normal((1, 3, 3))
        adj = mat[0].tolist()
        rhs = rng.standard_normal((1, 3))
        e = np.einsum("bij,bj->bi", mat, rhs)[0].tolist()
        rl = rhs[0].tolist()
        if e != [0.0 + ((r[0] * rl[0] + r[2] * rl[2]) + r[1] * rl[1]) for r in adj]:
            return False
        if float(np.trace(mat, axis1=-2, axis2=-1)[0]) != (adj[0][0] + adj[1][1]) + adj[2][2]:
            return False
        t = np.abs(rng.standard_normal(4)) * 10.0 ** rng.integers(-3, 4, 4)
        if (t**3).tolist() != [v**3 for v in t.tolist()]:
            return False
    return True


def _seq(terms: list[float]) -> float:
    s = 0.0
    for v in terms:
        s = s + v
    return s


def tdoa_fix_one(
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
) -> np.ndarray | None:
    """One row of :func:`uwbml.localization.tdoa.tdoa_gauss_newton` (P6 eq. 14) in scalar arithmetic.

    The P6 Levenberg iteration (:data:`P6_LM`, ``n_iter`` fixed steps) of :func:`solve` on
    :class:`TdoaResiduals`, replayed operation by operation on Python floats: the row's
    result bit for bit, about 20 times faster than the batched core on one row.  Valid only
    where :func:`scalar_tdoa_exact` is True (the caller checks).

    Parameters
    ----------
    anchors_m : ndarray of shape (N, 3)
    initiators, responders : ndarray of int, shape (M,)
        Reference and responder anchor of each equation.
    tdoa_m : ndarray of shape (M,)
        Measured distance differences, m.
    valid : ndarray of bool, shape (M,)
    x0 : ndarray of shape (3,)
        Start point.

    Returns
    -------
    ndarray of shape (3,) or None
        The fix, or None where ``tdoa_gauss_newton`` says not ``ok`` (fewer than 3 equations
        or 4 anchors, not finite, or more than ``margin_m`` outside the anchors' box).
    """
    valid = np.asarray(valid, dtype=bool) & np.isfinite(tdoa_m)
    ii = np.where(valid, initiators, 0).tolist()
    jj = np.where(valid, responders, 0).tolist()
    dd = np.where(valid, tdoa_m, 0.0).tolist()
    ww = valid.astype(float).tolist()
    anchors = anchors_m.tolist()
    nodes = sorted(set(ii) | set(jj))
    n_nodes = len(anchors)
    lm = P6_LM
    down, up, floor_s = lm.down, lm.up, lm.floor
    unit_w = all(w == 1.0 for w in ww)  # every equation used: w * v is v exactly, skip it
    eqs = list(zip(ii, jj, dd, ww, strict=True))

    def normal(x0_, x1_, x2_):
        # TdoaResiduals.evaluate: per anchor the offset, its floored norm and the unit vector
        rr, u0, u1, u2 = [0.0] * n_nodes, [0.0] * n_nodes, [0.0] * n_nodes, [0.0] * n_nodes
        for a in nodes:
            p = anchors[a]
            v0, v1, v2 = x0_ - p[0], x1_ - p[1], x2_ - p[2]
            r = math.sqrt((v0 * v0 + v1 * v1) + v2 * v2)
            if r < _FLOOR_M:
                r = _FLOOR_M
            rr[a], u0[a], u1[a], u2[a] = r, v0 / r, v1 / r, v2 / r
        # _normal: einsum("bmi,bmj->bij"), einsum("bmd,bm->bd") (in m order), einsum("bm,bm->b")
        h00 = h01 = h02 = h11 = h12 = h22 = g0 = g1 = g2 = 0.0
        q = []
        if unit_w:
            for i, j, d, _ in eqs:
                res = d - (rr[j] - rr[i])
                j0, j1, j2 = u0[j] - u0[i], u1[j] - u1[i], u2[j] - u2[i]
                h00 += j0 * j0
                h01 += j0 * j1
                h02 += j0 * j2
                h11 += j1 * j1
                h12 += j1 * j2
                h22 += j2 * j2
                g0 += j0 * res
                g1 += j1 * res
                g2 += j2 * res
                q.append(res * res)
        else:
            for i, j, d, w in eqs:
                res = d - (rr[j] - rr[i])
                j0, j1, j2 = u0[j] - u0[i], u1[j] - u1[i], u2[j] - u2[i]
                w0, w1, w2 = w * j0, w * j1, w * j2
                h00 += w0 * j0
                h01 += w0 * j1
                h02 += w0 * j2
                h11 += w1 * j1
                h12 += w1 * j2
                h22 += w2 * j2
                g0 += w0 * res
                g1 += w1 * res
                g2 += w2 * res
                q.append((w * res) * res)
        return (h00, h01, h02, h11, h12, h22), (g0, g1, g2), _sum_contig(q)

    x = [float(v) for v in np.broadcast_to(np.asarray(x0, dtype=float), (3,)).tolist()]
    hess, grad, cost = normal(*x)
    mu = float(damping)
    for _ in range(int(n_iter)):
        h00, h01, h02, h11, h12, h22 = hess
        # solve(): s = (trace(h) / D + floor) I, then sym_solve(h + mu s, grad)
        t = ((h00 + h11) + h22) / 3 + floor_s
        off = mu * (t * 0.0)
        a, b, c = h00 + mu * t, h01 + off, h02 + off
        e, f, i = h11 + mu * t, h12 + off, h22 + mu * t
        c00 = e * i - f * f
        c01 = c * f - b * i
        c02 = b * f - c * e
        c11 = a * i - c * c
        c12 = b * c - a * f
        c22 = a * e - b * b
        det = a * c00 + b * c01 + c * c02
        scale = (((a + e) + i) / 3) ** 3
        ok = (det / scale if scale > 0 else 0.0) > 1e-12  # normalised_det > rtol
        if ok:
            r0, r1, r2 = grad
            step = (
                (0.0 + ((c00 * r0 + c02 * r2) + c01 * r1)) / det,
                (0.0 + ((c01 * r0 + c12 * r2) + c11 * r1)) / det,
                (0.0 + ((c02 * r0 + c22 * r2) + c12 * r1)) / det,
            )
        else:
            step = (0.0, 0.0, 0.0)
        cand = [x[0] + step[0], x[1] + step[1], x[2] + step[2]]
        h_c, g_c, cost_c = normal(*cand)
        if ok and cost_c <= cost:
            x, hess, grad, cost = cand, h_c, g_c, cost_c
            mu = mu * down
        else:
            mu = mu * up
    # tdoa_gauss_newton's acceptance
    n_eq = int(np.count_nonzero(valid))
    used = set(np.asarray(initiators)[valid].tolist()) | set(np.asarray(responders)[valid].tolist())
    if n_eq < 3 or len(used) < 4 or not all(map(math.isfinite, x)):
        return None
    if margin_m is not None:
        lo = anchors_m.min(axis=0) - margin_m
        hi = anchors_m.max(axis=0) + margin_m
        if not all(lo_ <= v <= hi_ for lo_, v, hi_ in zip(lo.tolist(), x, hi.tolist(), strict=True)):
            return None
    return np.array(x)
