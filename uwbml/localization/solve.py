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
    "solve",
    "solve_ranges_one",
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


def solve_ranges_one(anchors, ranges, x_r, *, settings: P4Settings = P4, degenerate_rtol: float = 1e-9):
    """One epoch of P4's solver on the ranges it uses (the fast path of :func:`solve`).

    :func:`uwbml.localization.linear_ls` start, then regularised Gauss-Newton with
    ``settings`` (P4 eqs. (4)-(5)) and the statuses of :data:`uwbml.localization.STATUS`
    (``too_few_anchors`` / ``nan_range`` are the caller's: it knows the mask).  For the one
    row of an environment step the batched path's fixed overhead dominates, so the same
    steps are done without a batch axis; tests check both agree to 1e-9 m.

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
    dim = a.shape[1]
    cen = a.mean(axis=0)
    ac = a - cen
    scatter = ac.T @ ac
    scale = (np.trace(scatter) / dim) ** dim  # normalised_det without the batch machinery
    if scale <= 0 or np.linalg.det(scatter) / scale <= degenerate_rtol:
        return None, "degenerate"
    beta = np.einsum("ij,ij->i", ac, ac) - d * d
    x = np.linalg.solve(scatter, 0.5 * ((beta - beta.mean()) @ ac)) + cen
    if not np.all(np.isfinite(x)):
        x = np.array(x_r, dtype=float)
    c2 = settings.c**2
    eye = c2 * np.eye(dim)
    tol2 = settings.tol_m**2
    for _ in range(settings.max_iter):
        diff = x - a
        dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        u = diff / np.where(dist > 0, dist, 1.0)[:, None]
        try:
            step = np.linalg.solve(u.T @ u + eye, u.T @ (d - dist) - c2 * (x - x_r))
        except np.linalg.LinAlgError:  # c = 0 and the directions span less than D
            return None, "degenerate"
        if not np.all(np.isfinite(step)):
            return None, "degenerate"
        x = x + step
        if step @ step < tol2:
            return x, "ok"
    return x, "not_converged"
