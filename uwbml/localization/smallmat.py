"""Closed-form algebra on batches of small symmetric matrices (2x2 and 3x3).

Multilateration solves one 2x2 or 3x3 symmetric system per epoch and per
Gauss-Newton iteration, for up to millions of rows at once.  ``numpy.linalg``
would do it too, but it raises ``LinAlgError`` for the whole batch as soon as
one matrix is singular, whereas a degenerate row must only get its own status.
The adjugate formulas below are vectorised, never raise, and return the
determinant, so each caller decides what "singular" means for its rows.
"""

from __future__ import annotations

import numpy as np

from ..errors import InvalidValueError

__all__ = ["sym_det_adj", "sym_solve", "sym_trace_inv", "normalised_det"]


def sym_det_adj(mat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Determinant and adjugate of a batch of symmetric 2x2 or 3x3 matrices.

    Parameters
    ----------
    mat : ndarray of shape (..., D, D)
        Symmetric matrices, ``D`` in {2, 3}; only the upper triangle is read.

    Returns
    -------
    det : ndarray of shape (...)
    adj : ndarray of shape (..., D, D)
        ``adj @ mat == det * I``; the inverse is ``adj / det`` where ``det != 0``.

    Raises
    ------
    ValueError
        If the trailing shape is not (2, 2) or (3, 3).
    """
    dim = mat.shape[-1]
    if mat.ndim < 2 or mat.shape[-2] != dim or dim not in (2, 3):
        raise InvalidValueError(f"mat must have shape (..., 2, 2) or (..., 3, 3), got {mat.shape}")
    if dim == 2:
        a, b, d = mat[..., 0, 0], mat[..., 0, 1], mat[..., 1, 1]
        det = a * d - b * b
        adj = np.stack([np.stack([d, -b], -1), np.stack([-b, a], -1)], -2)
        return det, adj
    a, b, c = mat[..., 0, 0], mat[..., 0, 1], mat[..., 0, 2]
    e, f, i = mat[..., 1, 1], mat[..., 1, 2], mat[..., 2, 2]
    c00 = e * i - f * f
    c01 = c * f - b * i
    c02 = b * f - c * e
    c11 = a * i - c * c
    c12 = b * c - a * f
    c22 = a * e - b * b
    det = a * c00 + b * c01 + c * c02
    adj = np.stack(
        [
            np.stack([c00, c01, c02], -1),
            np.stack([c01, c11, c12], -1),
            np.stack([c02, c12, c22], -1),
        ],
        -2,
    )
    return det, adj


def normalised_det(mat: np.ndarray, det: np.ndarray | None = None) -> np.ndarray:
    """Scale-free conditioning measure ``det(M) / (trace(M) / D) ** D`` in [0, 1].

    For a positive semi-definite matrix it is 1 when all eigenvalues are equal
    and 0 when it is singular; for 2x2 it is ``4 l1 l2 / (l1 + l2) ** 2``, about
    four times the eigenvalue ratio when that ratio is small.

    Parameters
    ----------
    mat : ndarray of shape (..., D, D)
        Symmetric positive semi-definite matrices, ``D`` in {2, 3}.
    det : ndarray of shape (...), optional
        Their determinants, if already known.

    Returns
    -------
    ndarray of shape (...)
        0 where the trace is 0 (the zero matrix is singular).
    """
    dim = mat.shape[-1]
    if det is None:
        det, _ = sym_det_adj(mat)
    scale = (np.trace(mat, axis1=-2, axis2=-1) / dim) ** dim
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(scale > 0, det / np.where(scale > 0, scale, 1.0), 0.0)
    return out


def sym_solve(
    mat: np.ndarray, rhs: np.ndarray, *, rtol: float = 1e-12
) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``mat @ x = rhs`` row by row without raising on singular rows.

    Parameters
    ----------
    mat : ndarray of shape (B, D, D)
        Symmetric positive semi-definite matrices, ``D`` in {2, 3}.
    rhs : ndarray of shape (B, D)
    rtol : float, default 1e-12
        A row is singular where :func:`normalised_det` is at most ``rtol``.

    Returns
    -------
    x : ndarray of shape (B, D)
        Solution, NaN on singular rows.
    ok : ndarray of shape (B,) bool
        False on singular rows.
    """
    det, adj = sym_det_adj(mat)
    ok = normalised_det(mat, det) > rtol
    safe = np.where(ok, det, 1.0)
    x = np.einsum("bij,bj->bi", adj, rhs) / safe[:, None]
    x[~ok] = np.nan
    return x, ok


def sym_trace_inv(mat: np.ndarray, *, rtol: float = 1e-12) -> np.ndarray:
    """``trace(inv(M))`` for a batch of symmetric 2x2 / 3x3 matrices; ``inf`` if singular.

    Uses ``trace(adj(M)) / det(M)``: the sum of the principal cofactors over the
    determinant.

    Parameters
    ----------
    mat : ndarray of shape (..., D, D)
    rtol : float, default 1e-12
        Singular where :func:`normalised_det` is at most ``rtol``.

    Returns
    -------
    ndarray of shape (...)
    """
    det, adj = sym_det_adj(mat)
    ok = normalised_det(mat, det) > rtol
    tr_adj = np.trace(adj, axis1=-2, axis2=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(ok, tr_adj / np.where(ok, det, 1.0), np.inf)
    return out
