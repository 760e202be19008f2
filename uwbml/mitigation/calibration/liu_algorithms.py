"""Liu et al.'s three algorithms (seed 000) as pure functions on range samples.

* Algorithm 1 (distance sampling, DS): :func:`median_filter`, :func:`distance_sampling`;
* Algorithm 2 (two-way search, TWS): :func:`tws_initial_bounds` (eq. (6)), :func:`direction_score`
  (eq. (7)), :func:`slow_down_factor` (eq. (8)), :func:`tws_update`;
* Algorithm 3 (iterative fine estimation, IFE): :func:`ife_step_set`, :func:`ife_errors` (eq. (9)).

:mod:`uwbml.mitigation.calibration.antenna_delay` runs them on a (simulated or live) network
(:func:`~uwbml.mitigation.calibration.antenna_delay.calibrate_tws_ife`) and re-exports them.
Delays are in DW time units (15.65 ps), distances in metres.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ...errors import DataValidationError
from ...sim.twr import DW1000_TIMESTAMP_LSB_S, SPEED_OF_LIGHT_M_S

__all__ = ["METRES_PER_DW_UNIT", "direction_score", "distance_sampling", "ife_errors", "ife_step_set", "median_filter", "slow_down_factor",
           "tws_initial_bounds", "tws_update"]

#: range per unit of combined delay, c * 15.65 ps = 4.69 mm (seed 000: "about 0.0047 m")
METRES_PER_DW_UNIT = SPEED_OF_LIGHT_M_S * DW1000_TIMESTAMP_LSB_S


# ---- Algorithm 1: distance sampling ----------------------------------------------------
def median_filter(samples, bound_m: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Median and in-bound mask per row (seed 000 Algorithm 1, steps 3-4).

    Parameters
    ----------
    samples : array_like of shape (n_pairs, n)
    bound_m : float
        Median bounds (+-5 cm in seed 000).

    Returns
    -------
    median : ndarray of shape (n_pairs,)
    keep : ndarray of bool, shape (n_pairs, n)
        ``|d - median| <= bound_m``.

    Examples
    --------
    >>> med, keep = median_filter([[5.00, 5.02, 5.01, 5.60]])
    >>> keep.tolist()
    [[True, True, True, False]]
    """
    x = np.atleast_2d(np.asarray(samples, dtype=float))
    med = np.median(x, axis=1)
    return med, np.abs(x - med[:, None]) <= bound_m


def distance_sampling(
    measure: Callable[[np.ndarray, int], np.ndarray],
    n_pairs: int,
    *,
    n_effective: int = 10,
    bound_m: float = 0.05,
    max_draws: int = 200,
) -> tuple[np.ndarray, np.ndarray]:
    """Seed 000 Algorithm 1 (DS), vectorised over pairs.

    Draw ``N`` ranges per pair, take the median, keep those within the bounds;
    while a pair has ``M < N`` effective samples, draw more for it (the
    deficit at once: each draw is accepted independently, so this takes the
    same number of exchanges as one at a time) and accept those within the
    bounds of the first median.  The result is the median of the effective
    samples.

    Parameters
    ----------
    measure : callable ``(pair_indices, n) -> ndarray (len(pair_indices), n)``
    n_pairs : int
    n_effective, bound_m, max_draws : see :class:`AntennaDelayOptions`.

    Returns
    -------
    distance_m : ndarray of shape (n_pairs,)
        NaN where ``max_draws`` exchanges did not give ``N`` effective samples.
    exchanges : ndarray of int, shape (n_pairs,)
    """
    idx = np.arange(n_pairs)
    first = measure(idx, n_effective)
    med, keep = median_filter(first, bound_m)
    eff = np.full((n_pairs, n_effective), np.nan)
    # left-pack accepted samples of the first batch
    order = np.argsort(~keep, axis=1, kind="stable")
    packed = np.take_along_axis(np.where(keep, first, np.nan), order, axis=1)
    eff[:] = packed
    m = keep.sum(axis=1)
    used = np.full(n_pairs, n_effective)
    while True:
        need = np.flatnonzero((m < n_effective) & (used < max_draws))
        if need.size == 0:
            break
        k = int(min((n_effective - m[need]).max(), (max_draws - used[need]).max()))
        new = measure(need, k)
        used[need] += k
        ok = np.abs(new - med[need, None]) <= bound_m
        # accept in order until each pair has N
        rank = m[need, None] + np.cumsum(ok, axis=1) - 1
        take = ok & (rank < n_effective)
        rows, cols = np.nonzero(take)
        eff[need[rows], rank[rows, cols]] = new[rows, cols]
        m[need] += take.sum(axis=1)
    dist = np.full(n_pairs, np.nan)
    done = m >= n_effective
    dist[done] = np.median(eff[done], axis=1)
    return dist, used


# ---- Algorithm 2: TWS ------------------------------------------------------------------
def tws_initial_bounds(errors_m, delta_t_units: float = 500.0) -> tuple[float, float]:
    """Seed 000 eq. (6): ``T_up/down = delta_d * xi +- delta_t`` (DW units).

    ``errors_m`` are the range errors ``delta_ij`` with all delays at zero;
    ``delta_d = max(delta_ij)`` and ``xi = 1 / (c * LSB)`` converts metres to
    DW units (with zero settings ``delta_ij = c LSB (T_i + T_j) / 2``, so
    ``delta_d * xi`` is the combined delay of the slowest pair).

    Examples
    --------
    >>> lo, hi = tws_initial_bounds([154.15, 154.1, 154.2])
    >>> round(hi - lo), round((hi + lo) / 2)
    (1000, 32866)
    """
    e = np.asarray(errors_m, dtype=float)
    if e.size == 0 or not np.all(np.isfinite(e)):
        raise DataValidationError("tws_initial_bounds needs finite range errors of every pair")
    centre = float(e.max()) / METRES_PER_DW_UNIT
    return centre - delta_t_units, centre + delta_t_units


def direction_score(measured_m, actual_m) -> int:
    """Seed 000 eq. (7): +1 per distance measured short, -1 per distance measured long.

    Examples
    --------
    >>> direction_score([4.9, 5.1, 4.95, 5.2, 4.8, 5.0], 5.0)
    1
    """
    return int(np.sum(np.sign(actual_m - np.asarray(measured_m, dtype=float))))


def slow_down_factor(t_up: float, t_down: float, alpha: float = 0.2) -> float:
    """Seed 000 eq. (8): ``T_ft = (T_up - T_down) * alpha``."""
    return (t_up - t_down) * alpha


def tws_update(
    t_down: float, t_up: float, t: float, score: int, alpha: float = 0.2
) -> tuple[float, float]:
    """One bound update of seed 000 Algorithm 2 (lines 5-10).

    ``score > 0`` (ranges short: the delay setting is too large) -> ``T_up = T``;
    ``score < 0`` -> ``T_down = T``; ``score = 0`` -> both bounds move inwards
    by ``T_ft`` of eq. (8).  (The prose after eq. (8) swaps the two cases;
    Algorithm 2 is the physically consistent reading and is followed.)
    """
    if score > 0:
        return t_down, t
    if score < 0:
        return t, t_up
    ft = slow_down_factor(t_up, t_down, alpha)
    return t_down + ft, t_up - ft


# ---- Algorithm 3: IFE ------------------------------------------------------------------
def ife_step_set(coarse_units: int, max_step_units: int = 12, repeats: int = 2) -> np.ndarray:
    """Seed 000 Algorithm 3 lines 1-5: even steps for an odd coarse delay, odd steps otherwise.

    Examples
    --------
    >>> ife_step_set(32871).tolist()[:6], ife_step_set(32870).tolist()[:6]
    ([2, 4, 6, 8, 10, 12], [1, 3, 5, 7, 9, 11])
    """
    start = 2 if int(round(coarse_units)) % 2 else 1
    return np.tile(np.arange(start, max_step_units + 1, 2), repeats)


def ife_errors(measured_m, actual_m: float) -> tuple[float, float]:
    """Seed 000 eq. (9): ``sigma1 = sum |d_ij - d|``, ``sigma2 = sum |d_ij - mean(R)|``.

    Eq. (9b) is printed as ``sum |d_ij - R|, R = {d_ij}`` (a set); read here as
    the spread of the measured distances about their mean.
    """
    d = np.asarray(measured_m, dtype=float)
    return float(np.abs(d - actual_m).sum()), float(np.abs(d - d.mean()).sum())
