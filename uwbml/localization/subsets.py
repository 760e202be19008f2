"""Anchor-subset residual analysis, P4 sec. III-B eqs. (6)-(8).

With ``N > D + 1`` anchors, every subset ``S`` of at least ``D + 1`` anchors
gives its own position estimate and anchor residuals ``r_{i,S}`` (eq. 6).  P4
summarises them as

* the subset residual ``R_S = mean_{i in S} r_{i,S}^2`` (eq. 7), which Chen's
  residual weighting (1999) uses to weight the subset positions, and
* the average anchor residual ``R_i = mean_{S containing i} r_{i,S}`` (eq. 8),
  larger for NLOS anchors, which the residual-based labelling thresholds.

The cost grows as ``2^N`` subsets per epoch; all epochs x subsets are flattened
into one batched :func:`~uwbml.localization.multilateration.gauss_newton` call
(processed in chunks of at most ``max_rows`` rows to bound memory).

Subsets that count
------------------
A subset enters eqs. (7)-(8) when its solve has a position (status ``"ok"``
or ``"not_converged"``: P4 stops at ``k_max`` and uses the iterate) and all its
ranges are finite.  A subset containing a non-finite range is marked
``"nan_range"`` rather than solved with one anchor fewer, so an anchor with a
NaN range gets ``R_i = NaN`` and the others are analysed as if it were absent.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np

from ..errors import InvalidValueError
from .multilateration import gauss_newton, prepare_ranges, select_dims

__all__ = [
    "MAX_SUBSET_ANCHORS",
    "SubsetAnalysis",
    "anchor_subsets",
    "subset_residuals",
    "weighted_subset_position",
]

#: Largest N for which :func:`anchor_subsets` enumerates subsets (2^24 rows x 24
#: bools is 400 MB; beyond that the all-subset method is not practical anyway).
MAX_SUBSET_ANCHORS = 24


def anchor_subsets(n_anchors: int, min_size: int) -> np.ndarray:
    """All subsets of ``n_anchors`` anchors with at least ``min_size`` members.

    Parameters
    ----------
    n_anchors : int
        Number of anchors N, 1 to :data:`MAX_SUBSET_ANCHORS`.
    min_size : int
        Smallest subset size, 1 to N (``D + 1`` for P4).

    Returns
    -------
    ndarray of shape (S, N), bool
        One row per subset, ``S = sum_{k >= min_size} C(N, k)``, ordered by size
        and then by the subset's bit pattern (anchor 0 = lowest bit).

    Examples
    --------
    >>> anchor_subsets(4, 3).astype(int).tolist()
    [[1, 1, 1, 0], [1, 1, 0, 1], [1, 0, 1, 1], [0, 1, 1, 1], [1, 1, 1, 1]]
    """
    if int(n_anchors) != n_anchors or not 1 <= n_anchors <= MAX_SUBSET_ANCHORS:
        raise InvalidValueError(
            f"n_anchors must be an integer in [1, {MAX_SUBSET_ANCHORS}], got {n_anchors!r}"
        )
    if int(min_size) != min_size or not 1 <= min_size <= n_anchors:
        raise InvalidValueError(
            f"min_size must be an integer in [1, n_anchors={n_anchors}], got {min_size!r}"
        )
    n = int(n_anchors)
    codes = np.arange(1, 2**n, dtype=np.int64)
    bits = ((codes[:, None] >> np.arange(n)) & 1).astype(bool)
    size = bits.sum(axis=1)
    keep = size >= min_size
    order = np.lexsort((codes[keep], size[keep]))
    out = bits[keep][order]
    expected = sum(comb(n, k) for k in range(int(min_size), n + 1))
    if out.shape[0] != expected:  # pragma: no cover - guards the enumeration itself
        raise RuntimeError(f"enumerated {out.shape[0]} subsets, expected {expected}")
    return out


@dataclass(frozen=True)
class SubsetAnalysis:
    """Positions and residuals of every anchor subset of every epoch.

    Attributes
    ----------
    subsets : ndarray of shape (S, N), bool
        The anchor subsets (rows of :func:`anchor_subsets` unless given).
    position : ndarray of shape (E, S, D)
        Subset position estimates, metres; NaN for subsets that do not count.
    status : ndarray of shape (E, S), dtype str
        Solver status per subset (see :data:`~uwbml.localization.STATUS`).
    residuals : ndarray of shape (E, S, N)
        ``r_{i,S}`` (eq. 6), metres; NaN outside the subset and for subsets that
        do not count.
    subset_residual : ndarray of shape (E, S)
        ``R_S`` (eq. 7), m^2; NaN for subsets that do not count.
    anchor_residual : ndarray of shape (E, N)
        ``R_i`` (eq. 8), metres; NaN for anchors in no counted subset.
    anchor_n_subsets : ndarray of shape (E, N), int
        Number of counted subsets that contain each anchor (eq. 8's denominator).
    """

    subsets: np.ndarray
    position: np.ndarray
    status: np.ndarray
    residuals: np.ndarray
    subset_residual: np.ndarray
    anchor_residual: np.ndarray
    anchor_n_subsets: np.ndarray

    @property
    def usable(self) -> np.ndarray:
        """Boolean ndarray of shape (E, S): subsets that enter eqs. (7)-(8)."""
        return np.isfinite(self.subset_residual)


def subset_residuals(
    anchors,
    ranges,
    *,
    dims: int | None = None,
    min_size: int | None = None,
    subsets=None,
    max_rows: int = 131072,
    **gn,
) -> SubsetAnalysis:
    """Localise every epoch with every anchor subset; P4 eqs. (6)-(8).

    Parameters
    ----------
    anchors : array_like of shape (N, D) or (E, N, D)
        Anchor positions, metres.
    ranges : array_like of shape (E, N)
        Measured distances, metres, one row per epoch (tag location).
    dims : {2, 3}, optional
        Localise in the first ``dims`` anchor coordinates (default all).
    min_size : int, optional
        Smallest subset size; default ``D + 1`` (P4).  Ignored if ``subsets``.
    subsets : array_like of bool, shape (S, N), optional
        Explicit subsets instead of all of size >= ``min_size``.
    max_rows : int, default 131072
        Rows (epoch x subset pairs) per batched solve; bounds memory (about
        ``max_rows * N * D * 8`` bytes per temporary).
    **gn
        Keyword arguments of :func:`~uwbml.localization.gauss_newton`
        (``c``, ``tol_m``, ``max_iter``, ``range_std_m``, ``reg_point``...).
        Per-epoch ``reg_point`` (E, D) and ``range_std_m`` (E, N) are accepted.

    Returns
    -------
    SubsetAnalysis

    Examples
    --------
    Four anchors, one ranging 1 m long: the three-anchor subset without it fits
    exactly, and its average residual (eq. 8) is the largest.

    >>> import numpy as np
    >>> a = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    >>> d = np.linalg.norm(a - [3.0, 4.0], axis=1) + [1.0, 0.0, 0.0, 0.0]
    >>> res = subset_residuals(a, d[None], c=0.0)
    >>> int(np.argmax(res.anchor_residual[0])), bool(res.subset_residual[0, 3] < 1e-12)
    (0, True)
    """
    anchors = select_dims(anchors, dims)
    if "x0" in gn or "mask" in gn:
        raise InvalidValueError("subset_residuals sets x0 and mask itself; use subsets= to choose anchors")
    anchors, ranges, _, _ = prepare_ranges(anchors, ranges, None)
    n_epochs, n_anchors = ranges.shape
    dim = anchors.shape[-1]
    if subsets is None:
        size = dim + 1 if min_size is None else min_size
        subsets = anchor_subsets(n_anchors, size)
    else:
        subsets = np.asarray(subsets)
        if subsets.dtype != bool or subsets.ndim != 2 or subsets.shape[1] != n_anchors:
            raise InvalidValueError(
                f"subsets must be a boolean array of shape (S, {n_anchors}), "
                f"got dtype {subsets.dtype} shape {subsets.shape}"
            )
    if int(max_rows) != max_rows or max_rows < 1:
        raise InvalidValueError(f"max_rows must be a positive integer, got {max_rows!r}")
    n_sub = subsets.shape[0]
    position = np.full((n_epochs, n_sub, dim), np.nan)
    status = np.empty((n_epochs, n_sub), dtype="<U16")
    residuals = np.full((n_epochs, n_sub, n_anchors), np.nan)
    step = max(1, int(max_rows) // max(n_sub, 1))
    for start in range(0, n_epochs, step):  # chunks bound memory; each is one batched solve
        stop = min(n_epochs, start + step)
        n_chunk = stop - start
        a = anchors if anchors.ndim == 2 else np.repeat(anchors[start:stop], n_sub, axis=0)
        kwargs = dict(gn)
        for key, shape in (("reg_point", (dim,)), ("range_std_m", (n_anchors,))):
            if key in kwargs:
                full = np.asarray(kwargs[key], dtype=float)
                if full.shape == (n_epochs, *shape):
                    kwargs[key] = np.repeat(full[start:stop], n_sub, axis=0)
        sol = gauss_newton(
            a,
            np.repeat(ranges[start:stop], n_sub, axis=0),
            np.tile(subsets, (n_chunk, 1)),
            **kwargs,
        )
        st = sol.status.copy()
        st[sol.n_nan > 0] = "nan_range"
        status[start:stop] = st.reshape(n_chunk, n_sub)
        counts = (st == "ok") | (st == "not_converged")
        position[start:stop] = np.where(counts[:, None], sol.position, np.nan).reshape(
            n_chunk, n_sub, dim
        )
        residuals[start:stop] = np.where(counts[:, None], sol.residuals, np.nan).reshape(
            n_chunk, n_sub, n_anchors
        )

    inside = np.isfinite(residuals)
    n_in = inside.sum(axis=2)
    sq = np.where(inside, residuals**2, 0.0).sum(axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        subset_residual = np.where(n_in > 0, sq / n_in, np.nan)  # P4 eq. (7)
        anchor_n = inside.sum(axis=1)
        anchor_residual = np.where(
            anchor_n > 0, np.where(inside, residuals, 0.0).sum(axis=1) / anchor_n, np.nan
        )  # P4 eq. (8)
    return SubsetAnalysis(
        subsets=subsets,
        position=position,
        status=status,
        residuals=residuals,
        subset_residual=subset_residual,
        anchor_residual=anchor_residual,
        anchor_n_subsets=anchor_n,
    )


def weighted_subset_position(
    analysis: SubsetAnalysis, subset_mask=None, *, min_residual_m2: float = 1e-12
) -> np.ndarray:
    """Residual-weighted average of subset positions (Chen 1999, cited by P4).

    ``x_hat = sum_k x_k / R_k / sum_k 1 / R_k`` over the counted (and allowed)
    subsets ``k``, with ``R_k`` the subset residual of eq. (7).

    Parameters
    ----------
    analysis : SubsetAnalysis
    subset_mask : array_like of bool, shape (S,) or (E, S), optional
        Subsets allowed in the average (e.g. those without anchors flagged NLOS);
        default all counted subsets.
    min_residual_m2 : float, default 1e-12
        Floor on ``R_k`` so an exactly fitting subset (``R_k = 0``, e.g. a
        minimal ``D + 1`` subset, or noiseless ranges) gets a large finite weight
        instead of a division by zero.

    Returns
    -------
    ndarray of shape (E, D)
        Metres; NaN for epochs with no counted, allowed subset.
    """
    n_epochs, n_sub = analysis.subset_residual.shape
    allowed = analysis.usable
    if subset_mask is not None:
        sel = np.asarray(subset_mask)
        if sel.dtype != bool or sel.shape not in ((n_sub,), (n_epochs, n_sub)):
            raise InvalidValueError(
                f"subset_mask must be boolean of shape ({n_sub},) or ({n_epochs}, {n_sub}), "
                f"got dtype {sel.dtype} shape {sel.shape}"
            )
        allowed = allowed & sel
    if not (np.isfinite(min_residual_m2) and min_residual_m2 > 0):
        raise InvalidValueError(f"min_residual_m2 must be > 0, got {min_residual_m2!r}")
    weight = np.where(allowed, 1.0 / np.maximum(analysis.subset_residual, min_residual_m2), 0.0)
    pos = np.where(allowed[..., None], analysis.position, 0.0)
    total = weight.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.einsum("es,esd->ed", weight, pos) / total[:, None]
    out[total == 0] = np.nan
    return out
