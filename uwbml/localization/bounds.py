"""Position error bound (Cramer-Rao) of range-based localisation.

For ranges ``d_i = ||a_i - x|| + v_i`` with independent ``v_i ~ N(0, sigma_i^2)``
(the LOS range noise), the Fisher information of the position is

``FIM = sum_i u_i u_i^T / sigma_i^2``,  ``u_i = (x - a_i) / ||x - a_i||``,

and any unbiased estimator has ``E||x_hat - x||^2 >= trace(FIM^-1)``.  The
position error bound ``PEB = sqrt(trace(FIM^-1))`` (metres) is the physical
limit that localisation RMSE is shown against.  It ignores the Gauss-Newton
prior (``c``): it is the bound of the measurements alone.
"""

from __future__ import annotations

import numpy as np

from ..errors import InvalidValueError
from .smallmat import sym_trace_inv

__all__ = ["position_error_bound", "fisher_information"]


def _check(anchors, positions, range_std_m, mask):
    anchors = np.asarray(anchors, dtype=float)
    positions = np.asarray(positions, dtype=float)
    if positions.ndim != 2 or positions.shape[1] not in (2, 3):
        raise InvalidValueError(
            f"positions must have shape (M, D) with D in {{2, 3}}, got {positions.shape}"
        )
    n_pos, dim = positions.shape
    if anchors.ndim not in (2, 3) or anchors.shape[-1] != dim:
        raise InvalidValueError(
            f"anchors must have shape (N, {dim}) or ({n_pos}, N, {dim}) to match positions, "
            f"got {anchors.shape}"
        )
    if anchors.ndim == 3 and anchors.shape[0] != n_pos:
        raise InvalidValueError(f"per-location anchors need {n_pos} rows, got shape {anchors.shape}")
    if not (np.all(np.isfinite(anchors)) and np.all(np.isfinite(positions))):
        raise InvalidValueError("anchors and positions must be finite")
    n_anchors = anchors.shape[-2]
    std = np.asarray(range_std_m, dtype=float)
    try:
        std = np.broadcast_to(std, (n_pos, n_anchors))
    except ValueError as exc:
        raise InvalidValueError(
            f"range_std_m must be a scalar, ({n_anchors},) or ({n_pos}, {n_anchors}), "
            f"got shape {std.shape}"
        ) from exc
    if not np.all(np.isfinite(std) & (std > 0)):
        raise InvalidValueError("range_std_m must be finite and > 0 (metres)")
    if mask is None:
        sel = np.ones((n_pos, n_anchors), dtype=bool)
    else:
        sel = np.asarray(mask)
        if sel.dtype != bool:
            raise InvalidValueError(f"mask must be a boolean array, got dtype {sel.dtype}")
        try:
            sel = np.broadcast_to(sel, (n_pos, n_anchors))
        except ValueError as exc:
            raise InvalidValueError(
                f"mask must have shape ({n_anchors},) or ({n_pos}, {n_anchors}), got {sel.shape}"
            ) from exc
    return anchors, positions, std, sel


def fisher_information(anchors, positions, range_std_m, mask=None) -> np.ndarray:
    """Fisher information matrix of the position from ranges, per location.

    Parameters
    ----------
    anchors : array_like of shape (N, D) or (M, N, D)
        Anchor positions, metres.
    positions : array_like of shape (M, D)
        True tag positions, metres.
    range_std_m : float or array_like of shape (N,) or (M, N)
        LOS range noise standard deviation ``sigma_i``, metres.
    mask : array_like of bool, shape (N,) or (M, N), optional
        Anchors that contribute (default all).

    Returns
    -------
    ndarray of shape (M, D, D)
        ``sum_i u_i u_i^T / sigma_i^2``, 1/m^2.  An anchor at the tag's position
        contributes nothing (its direction is undefined).
    """
    anchors, positions, std, sel = _check(anchors, positions, range_std_m, mask)
    diff = positions[:, None, :] - anchors  # (M, N, D) anchor -> tag
    dist = np.linalg.norm(diff, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(dist[..., None] > 0, diff / dist[..., None], 0.0)
    w = sel / std**2
    return np.einsum("mn,mni,mnj->mij", w, u, u)


def position_error_bound(
    anchors, positions, range_std_m, mask=None, *, rtol: float = 1e-12
) -> np.ndarray:
    """Cramer-Rao position error bound ``sqrt(trace(FIM^-1))`` per location.

    Parameters
    ----------
    anchors : array_like of shape (N, D) or (M, N, D)
        Anchor positions, metres; D in {2, 3}.
    positions : array_like of shape (M, D)
        True tag positions, metres.
    range_std_m : float or array_like of shape (N,) or (M, N)
        LOS range noise standard deviation, metres.
    mask : array_like of bool, shape (N,) or (M, N), optional
        Anchors used at each location.
    rtol : float, default 1e-12
        The FIM counts as singular where its normalised determinant
        (``det / (trace / D) ** D``) is at most ``rtol``.

    Returns
    -------
    ndarray of shape (M,)
        Metres; ``inf`` where the FIM is singular (fewer than D usable anchor
        directions, e.g. the tag on the line through two anchors in 2-D).

    Examples
    --------
    Four anchors at the corners of a square, tag in the centre: the FIM is
    ``(N / (D sigma^2)) I`` and ``PEB = sigma * D / sqrt(N) = sigma``.

    >>> import numpy as np
    >>> a = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    >>> position_error_bound(a, [[1.0, 1.0]], 0.1).round(12).tolist()
    [0.1]
    """
    fim = fisher_information(anchors, positions, range_std_m, mask)
    return np.sqrt(sym_trace_inv(fim, rtol=rtol))
