"""Batched range-based multilateration: closed-form start and regularised Gauss-Newton.

Follows P4 (Flueratoru et al., IPIN 2021) sec. III-A: a closed-form least-squares
estimate initialises the regularised Gauss-Newton algorithm of P4 eqs. (4)-(5),
stopped when the step is shorter than ``tol_m`` (1 mm) or after ``max_iter``
(10) iterations, with the regularisation location at the median of the anchors
and ``c = 0.1``.

Every function is batched: ``B`` rows (epochs, or epoch x anchor-subset pairs)
are solved together, each with its own anchor mask, with no Python loop over
rows; only the <= ``max_iter`` iterations are a loop.  Bad rows never raise and
never return a silently wrong position: they get a per-row status from
:data:`STATUS` and a NaN position.  Malformed arguments raise ``ValueError``
naming the argument.

NaN policy
----------
A non-finite range is *masked out and counted* (``Solution.n_nan``): the row is
solved with its remaining anchors.  Only when fewer than ``D + 1`` usable
anchors remain does the row get status ``"nan_range"`` (if the non-finite ranges
are what made it short) or ``"too_few_anchors"`` (if the mask alone selects too
few).  Non-finite anchor coordinates are a malformed argument (``ValueError``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InvalidValueError
from .smallmat import normalised_det, sym_solve
from .solve import P4, RangeResiduals, solve

__all__ = [
    "prepare_ranges",
    "DEGENERATE_RTOL",
    "STATUS",
    "Solution",
    "linear_ls",
    "gauss_newton",
    "localize",
    "select_dims",
]

#: Per-row outcomes, in the order they are checked.
#:
#: ``ok``               converged (step < ``tol_m``) with enough non-degenerate anchors.
#: ``too_few_anchors``  the mask selects fewer than ``D + 1`` anchors.
#: ``nan_range``        fewer than ``D + 1`` anchors remain after masking non-finite ranges.
#: ``degenerate``       the used anchors are affinely dependent (collinear in 2-D,
#:                      coplanar in 3-D: mirror-ambiguous), or a Gauss-Newton normal
#:                      matrix is singular.
#: ``not_converged``    still moving more than ``tol_m`` after ``max_iter`` iterations;
#:                      the last iterate is kept (it is P4's estimate, which stops at
#:                      ``k_max``), so check the status before trusting it.
STATUS = ("ok", "too_few_anchors", "nan_range", "degenerate", "not_converged")
_STATUS_DTYPE = "<U16"

#: Default threshold of :func:`uwbml.localization.smallmat.normalised_det` of the
#: anchors' scatter matrix below which a geometry is "degenerate".  For 2-D it is
#: about 4x the ratio of the scatter eigenvalues: 1e-9 flags anchors within ~2e-5 of
#: their spread from a line (0.3 mm over 20 m), i.e. collinear up to rounding.
DEGENERATE_RTOL = 1e-9


@dataclass(frozen=True)
class Solution:
    """Batched multilateration result.

    Attributes
    ----------
    position : ndarray of shape (B, D)
        Estimated tag positions, metres.  NaN where ``status`` is neither ``"ok"``
        nor ``"not_converged"`` (``not_converged`` keeps the last iterate).
    status : ndarray of shape (B,), dtype str
        One of :data:`STATUS` per row.
    iterations : ndarray of shape (B,), int
        Gauss-Newton steps taken (0 for rows that never started).
    residuals : ndarray of shape (B, N)
        P4 eq. (6) ``r_i = d_i - ||x_Ai - x_hat||``, metres; NaN for anchors the row
        did not use and for rows without a position.
    n_used : ndarray of shape (B,), int
        Anchors used: selected by the mask and with a finite range.
    n_nan : ndarray of shape (B,), int
        Anchors selected by the mask whose range was non-finite (masked out).
    """

    position: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    residuals: np.ndarray
    n_used: np.ndarray
    n_nan: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        """Boolean ndarray of shape (B,): rows with status ``"ok"``."""
        return self.status == "ok"


# ---------------------------------------------------------------------------
# argument checking


def _as_float(name: str, value) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidValueError(f"{name} must be a numeric array, got {type(value).__name__}") from exc
    return arr


def select_dims(anchors, dims: int | None) -> np.ndarray:
    """Anchors as a float array, keeping only the first ``dims`` coordinates.

    Parameters
    ----------
    anchors : array_like of shape (N, D) or (B, N, D)
    dims : {2, 3} or None
        None keeps all coordinates.

    Returns
    -------
    ndarray of shape (N, dims) or (B, N, dims)
    """
    anchors = _as_float("anchors", anchors)
    if dims is None:
        return anchors
    if anchors.ndim not in (2, 3):
        raise InvalidValueError(f"anchors must have shape (N, D) or (B, N, D), got shape {anchors.shape}")
    if dims not in (2, 3) or dims > anchors.shape[-1]:
        raise InvalidValueError(
            f"dims must be 2 or 3 and at most anchors.shape[-1]={anchors.shape[-1]}, got {dims!r}"
        )
    return anchors[..., :dims]


def prepare_ranges(anchors, ranges, mask):
    """Checked ``(anchors, ranges, used, n_nan)`` of a batched call (the argument rules of every solver).

    Returns anchors (N, D) or (B, N, D) and ranges (B, N) as floats, ``used`` (B, N) = the mask
    and a finite range, ``n_nan`` (B,) = masked-in ranges that were not finite.  Raises
    :class:`~uwbml.errors.InvalidValueError` naming the argument.
    """
    anchors = _as_float("anchors", anchors)
    if anchors.ndim not in (2, 3):
        raise InvalidValueError(
            f"anchors must have shape (N, D) shared by all epochs or (B, N, D) per epoch, "
            f"got shape {anchors.shape}"
        )
    dim = anchors.shape[-1]
    if dim not in (2, 3):
        raise InvalidValueError(
            f"anchors must have 2 or 3 coordinates per anchor (last axis), got {dim}; "
            "pass dims=2 to localise in the plane with 3-D anchor coordinates"
        )
    if not np.all(np.isfinite(anchors)):
        raise InvalidValueError("anchors must be finite; drop or mask anchors whose position is unknown")
    ranges = _as_float("ranges", ranges)
    n_anchors = anchors.shape[-2]
    if ranges.ndim != 2 or ranges.shape[1] != n_anchors:
        raise InvalidValueError(
            f"ranges must have shape (B, N) with N={n_anchors} anchors, got {ranges.shape}; "
            "for a single epoch use ranges[None, :]"
        )
    n_rows = ranges.shape[0]
    if anchors.ndim == 3 and anchors.shape[0] != n_rows:
        raise InvalidValueError(
            f"per-epoch anchors of shape {anchors.shape} need one epoch per row of ranges "
            f"(B={n_rows})"
        )
    if mask is None:
        sel = np.ones(ranges.shape, dtype=bool)
    else:
        sel = np.asarray(mask)
        if sel.dtype != bool:
            raise InvalidValueError(f"mask must be a boolean array, got dtype {sel.dtype}")
        if sel.shape == (n_anchors,):
            sel = np.broadcast_to(sel, ranges.shape)
        elif sel.shape != ranges.shape:
            raise InvalidValueError(
                f"mask must have shape (B, N)={ranges.shape} or (N,)=({n_anchors},), "
                f"got {sel.shape}"
            )
    finite = np.isfinite(ranges)
    used = sel & finite
    n_nan = np.count_nonzero(sel & ~finite, axis=1)
    return anchors, ranges, used, n_nan


def _per_row(name: str, value, n_rows: int, dim: int) -> np.ndarray:
    """A (D,) or (B, D) point argument as a (B, D) array."""
    arr = _as_float(name, value)
    if arr.shape == (dim,):
        arr = np.broadcast_to(arr, (n_rows, dim))
    elif arr.shape != (n_rows, dim):
        raise InvalidValueError(f"{name} must have shape ({dim},) or ({n_rows}, {dim}), got {arr.shape}")
    return np.array(arr, dtype=float)


def _weights(range_std_m, shape) -> np.ndarray:
    """Inverse range variances ``w_i = 1 / sigma_i**2`` broadcast to (B, N)."""
    if range_std_m is None:
        return np.ones(shape)
    std = _as_float("range_std_m", range_std_m)
    try:
        std = np.broadcast_to(std, shape)
    except ValueError as exc:
        raise InvalidValueError(
            f"range_std_m must be a scalar, (N,) or (B, N)={shape}, got shape {std.shape}"
        ) from exc
    if not np.all(np.isfinite(std) & (std > 0)):
        raise InvalidValueError("range_std_m must be finite and > 0 (metres)")
    return 1.0 / std**2


def _scatter(anchors: np.ndarray, used: np.ndarray):
    """Centroid (B, D) and scatter matrix (B, D, D) of each row's used anchors.

    Anchors are shifted by their global mean first, so large site coordinates do
    not cancel catastrophically.
    """
    origin = anchors.reshape(-1, anchors.shape[-1]).mean(axis=0)
    a = anchors - origin
    m = used.astype(float)
    n = np.maximum(m.sum(axis=1), 1.0)
    if a.ndim == 2:
        centroid = (m @ a) / n[:, None]
        outer = (a[:, :, None] * a[:, None, :]).reshape(a.shape[0], -1)
        second = (m @ outer).reshape(-1, a.shape[1], a.shape[1])
    else:
        centroid = np.einsum("bn,bnd->bd", m, a) / n[:, None]
        second = np.einsum("bn,bni,bnj->bij", m, a, a)
    scatter = second - n[:, None, None] * centroid[:, :, None] * centroid[:, None, :]
    return centroid + origin, scatter


def _initial_status(used, n_nan, dim) -> tuple[np.ndarray, np.ndarray]:
    n_used = np.count_nonzero(used, axis=1)
    status = np.full(used.shape[0], "ok", dtype=_STATUS_DTYPE)
    short = n_used < dim + 1
    status[short & (n_used + n_nan >= dim + 1)] = "nan_range"
    status[short & (n_used + n_nan < dim + 1)] = "too_few_anchors"
    return status, n_used


# ---------------------------------------------------------------------------
# solvers


def linear_ls(
    anchors, ranges, mask=None, *, degenerate_rtol: float = DEGENERATE_RTOL
) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form linear least-squares position (the Gauss-Newton starting point).

    Squaring eq. (1) without noise gives ``||a_i||^2 - d_i^2 = 2 a_i^T x - ||x||^2``,
    linear in ``x`` if ``t = ||x||^2`` is treated as a free unknown.  Eliminating
    ``t`` by subtracting the (masked) mean equation leaves the centred system
    ``2 (a_i - a_bar)^T x = beta_i - beta_bar`` with ``beta_i = ||a_i||^2 - d_i^2``,
    solved in the least-squares sense through its D x D normal equations.  It is
    exact for noiseless ranges and needs ``D + 1`` affinely independent anchors.

    Parameters
    ----------
    anchors : array_like of shape (N, D) or (B, N, D)
        Anchor positions in metres, shared by all rows or per row; D in {2, 3}.
    ranges : array_like of shape (B, N)
        Measured anchor-tag distances ``d_i``, metres.  Non-finite values are masked.
    mask : array_like of bool, shape (B, N) or (N,), optional
        Anchors each row may use (default: all).
    degenerate_rtol : float, default :data:`DEGENERATE_RTOL`
        Rows whose anchor scatter has a normalised determinant at most this are
        ``"degenerate"``.

    Returns
    -------
    position : ndarray of shape (B, D)
        Metres; NaN where the status is not ``"ok"``.
    status : ndarray of shape (B,), dtype str
        ``"ok"``, ``"too_few_anchors"``, ``"nan_range"`` or ``"degenerate"``.

    Examples
    --------
    >>> import numpy as np
    >>> a = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    >>> x = np.array([3.0, 4.0])
    >>> pos, status = linear_ls(a, np.linalg.norm(a - x, axis=1)[None])
    >>> np.round(pos, 9).tolist(), status.tolist()
    ([[3.0, 4.0]], ['ok'])
    """
    anchors, ranges, used, n_nan = prepare_ranges(anchors, ranges, mask)
    dim = anchors.shape[-1]
    status, _ = _initial_status(used, n_nan, dim)
    centroid, scatter = _scatter(anchors, used)
    m = used.astype(float)
    a = (anchors if anchors.ndim == 3 else anchors[None]) - centroid[:, None, :]
    d = np.where(used, ranges, 0.0)
    beta = np.sum(a * a, axis=-1) - d * d
    beta_bar = np.sum(m * beta, axis=1) / np.maximum(m.sum(axis=1), 1.0)
    rhs = 0.5 * np.einsum("bn,bnd->bd", m * (beta - beta_bar[:, None]), a)
    offset, solvable = sym_solve(scatter, rhs, rtol=0.0)
    degenerate = ~solvable | (normalised_det(scatter) <= degenerate_rtol)
    status[(status == "ok") & degenerate] = "degenerate"
    position = offset + centroid
    position[status != "ok"] = np.nan
    return position, status


def gauss_newton(
    anchors,
    ranges,
    mask=None,
    x0=None,
    *,
    reg_point=None,
    c: float = P4.c,
    tol_m: float = P4.tol_m,
    max_iter: int = P4.max_iter,
    range_std_m=None,
    allow_underdetermined: bool = False,
    degenerate_rtol: float = DEGENERATE_RTOL,
) -> Solution:
    """Regularised Gauss-Newton multilateration, P4 eqs. (4)-(5), batched.

    Each row minimises

    ``F(x) = sum_i w_i (d_i - ||a_i - x||)^2 + c^2 ||x - x_r||^2``,  ``w_i = 1/sigma_i^2``

    over its used anchors: weighted least squares on the ranges plus a Gaussian
    prior of standard deviation ``1/c`` metres centred at ``x_r`` (P4: "c is ...
    the inverse of the standard deviation of a distribution centered at x_r").
    Linearising ``||a_i - x_k - dx|| ~ ||a_i - x_k|| + u_i^T dx`` with the unit
    vectors ``u_i = (x_k - a_i) / ||x_k - a_i||`` (anchor -> tag; ``J_k`` of eq. (4)
    has rows ``-u_i^T``) gives, for each step, the stacked least-squares problem

    ``[W^(1/2) J_k ; c I_D] dx = -[W^(1/2) (h(x_k) - d) ; c (x_k - x_r)]``

    which is P4 eq. (5) with ``Sigma^(-1/2) = W^(1/2)`` (``Sigma = I`` when
    ``range_std_m`` is None, P4's setting); P4's ``c I_N`` block is this ``c I_D``
    stacked under the Jacobian.  It is solved through its normal equations
    ``(J^T W J + c^2 I) dx = J^T W (d - h) - c^2 (x_k - x_r)`` (sign of ``J`` as
    above).  The loop stops per row when ``||dx|| < tol_m`` or after ``max_iter``
    steps.  With ``c > 0`` the estimate is the prior-biased MAP estimate: the bias
    is about ``c^2 (x - x_r) / lambda_min(J^T W J)``, ~2 cm for ``c = 0.1``,
    ``W = I``, 4 anchors and ``||x - x_r|| = 5 m``; pass ``range_std_m`` (which
    scales the data term by ``1/sigma^2``) or ``c=0`` when that matters.

    Parameters
    ----------
    anchors : array_like of shape (N, D) or (B, N, D)
        Anchor positions, metres; D in {2, 3}.
    ranges : array_like of shape (B, N)
        Measured distances, metres; non-finite values are masked and counted.
    mask : array_like of bool, shape (B, N) or (N,), optional
        Anchors each row uses (default all).
    x0 : array_like of shape (D,) or (B, D), optional
        Starting points.  Default: :func:`linear_ls`; rows where that fails (or
        where ``x0`` is NaN) start at ``x_r``.
    reg_point : array_like of shape (D,) or (B, D), optional
        Regularisation location ``x_r``; default the coordinate-wise median of
        all N anchors (of the row's anchors if they are per row), i.e. the prior
        says "the tag is inside the deployment", independent of the subset used.
    c : float, default 0.1
        Regularisation coefficient, 1/metres (>= 0; 0 = plain Gauss-Newton).
    tol_m : float, default 1e-3
        Step-norm tolerance, metres.
    max_iter : int, default 10
        Maximum iterations ``k_max``.
    range_std_m : float or array_like of shape (N,) or (B, N), optional
        Range standard deviations ``sigma_i``, metres; default 1 (``Sigma = I``).
    allow_underdetermined : bool, default False
        If True, rows with fewer than ``D + 1`` anchors or degenerate geometry
        are still solved (needs ``c > 0`` or enough anchor directions): the prior
        then fills in what the ranges cannot determine.  Off by default, because
        such a position is the prior's, not the measurements'.
    degenerate_rtol : float, default :data:`DEGENERATE_RTOL`
        Geometry threshold, see :func:`linear_ls`.

    Returns
    -------
    Solution

    Raises
    ------
    ValueError
        For malformed shapes or non-physical parameters, naming the argument.
    """
    anchors, ranges, used, n_nan = prepare_ranges(anchors, ranges, mask)
    if not (np.isfinite(c) and c >= 0):
        raise InvalidValueError(f"c must be finite and >= 0 (1/metres), got {c!r}")
    if not (np.isfinite(tol_m) and tol_m > 0):
        raise InvalidValueError(f"tol_m must be > 0 metres, got {tol_m!r}")
    if int(max_iter) != max_iter or max_iter < 1:
        raise InvalidValueError(f"max_iter must be a positive integer, got {max_iter!r}")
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
            raise InvalidValueError("reg_point must be finite")
    if x0 is None:
        x = linear_ls(anchors, ranges, used, degenerate_rtol=degenerate_rtol)[0]
    else:
        x = _per_row("x0", x0, n_rows, dim)
    bad_start = ~np.all(np.isfinite(x), axis=1)
    x[bad_start] = x_r[bad_start]

    model = RangeResiduals(anchors, ranges, weights)
    it = solve(model, x, active=status == "ok", prior_point=x_r, c=c, tol_m=tol_m, max_iter=max_iter)
    x, iterations = it.x, it.iterations
    status[it.singular] = "degenerate"
    status[(status == "ok") & ~it.converged] = "not_converged"

    has_pos = np.isin(status, P4.has_fix)
    x[~has_pos] = np.nan
    dist = np.linalg.norm(model.anchors - x[:, None, :], axis=-1)
    residuals = np.where(used & has_pos[:, None], ranges - dist, np.nan)  # P4 eq. (6)
    return Solution(
        position=x,
        status=status,
        iterations=iterations,
        residuals=residuals,
        n_used=n_used,
        n_nan=n_nan,
    )


def localize(anchors, ranges, mask=None, *, dims: int | None = None, **gn) -> Solution:
    """Localise each row: :func:`linear_ls` start, then :func:`gauss_newton`.

    Parameters
    ----------
    anchors : array_like of shape (N, D) or (B, N, D)
        Anchor positions, metres.
    ranges : array_like of shape (B, N)
        Measured distances, metres.
    mask : array_like of bool, shape (B, N) or (N,), optional
        Anchors each row uses.
    dims : {2, 3}, optional
        Localise in the first ``dims`` coordinates only (e.g. ``dims=2`` with
        3-D anchor coordinates for planar localisation); default all of them.
    **gn
        Keyword arguments of :func:`gauss_newton` (``c``, ``tol_m``, ``max_iter``,
        ``reg_point``, ``range_std_m``, ...).

    Returns
    -------
    Solution

    Examples
    --------
    >>> import numpy as np
    >>> a = np.array([[0.0, 0.0], [9.0, 0.0], [9.0, 20.0], [0.0, 20.0]])
    >>> d = np.linalg.norm(a - [2.0, 5.0], axis=1)[None]
    >>> sol = localize(a, d)
    >>> sol.status.tolist(), bool(np.linalg.norm(sol.position - [2.0, 5.0]) < 0.05)
    (['ok'], True)
    """
    anchors = select_dims(anchors, dims)
    if "x0" in gn:
        raise InvalidValueError("localize computes x0 itself; call gauss_newton to pass a start point")
    return gauss_newton(anchors, ranges, mask, **gn)
