"""Channel-impulse-response (CIR) features, vectorised over a batch of CIRs.

Two feature sets from the thesis publications:

* :func:`cir_statistics` -- the cross-device CIR statistics of P3 (sec. 5.3,
  Table 3): number of significant peaks, delay between the first and the last
  significant peak, energy, mean excess delay (MED) and RMS delay spread.
* :func:`p4_features` -- the six LOS/NLOS features of P4 (sec. III-C: energy,
  maximum amplitude, mean excess delay, RMS delay spread, kurtosis and the
  TOA-to-maximum delay) plus rise time, first-path power ratio and the number of
  significant peaks.

Conventions (shared by every function here)
-------------------------------------------
* ``cir`` is an ndarray of shape ``(n, taps)``, real or complex, exactly as the
  device reports it.  The *magnitude* ``|cir|`` is what P3 compares across
  devices ("we use the absolute value of the CIR"), so peak search, maximum
  amplitude, kurtosis and rise time use ``|cir|`` for both kinds.
* ``kind`` says what the samples are: ``"amplitude"`` (coherent receivers;
  power = ``|cir|**2``) or ``"energy"`` (energy-detection receivers such as
  3db, whose samples already are non-negative energies; power = ``cir``).
* ``toa_index`` is the fractional first-path (TOA) index, in samples, one per
  CIR.  P3 computes energy, MED and RMS "on the CIR starting from the TOA until
  the end of the buffer"; here that window starts at sample
  ``floor(toa_index)`` (the sample holding the TOA, so a first path whose peak
  falls between two samples is not cut), and excess delays are measured from
  the fractional TOA: ``tau_k = (k - toa_index) * period_ns`` (the first
  sample of the window may therefore have a delay in ``(-period_ns, 0]``).
* Energy is the plain sum of power samples (native units squared for
  ``"amplitude"``, native units for ``"energy"``); no ``dt`` factor, as in P3.
* Quantities that are undefined for a row (zero energy, no significant peak)
  are NaN for that row; nothing is raised for them.

Large batches are processed in row chunks so memory stays bounded.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from scipy.ndimage import maximum_filter1d

from ..errors import DataValidationError, InvalidValueError

__all__ = [
    "CirKind",
    "CIR_STATISTICS_KEYS",
    "P4_FEATURES",
    "P4_FEATURE_KEYS",
    "significant_peaks",
    "cir_statistics",
    "p4_features",
    "feature_matrix",
]

CirKind = Literal["amplitude", "energy"]

#: keys returned by :func:`cir_statistics`
CIR_STATISTICS_KEYS: tuple[str, ...] = ("n_peaks", "first_last_ns", "energy", "med_ns", "rms_ns")

#: the six features of P4 sec. III-C, in the paper's order
P4_FEATURES: tuple[str, ...] = (
    "energy",
    "max_amplitude",
    "mean_excess_delay_ns",
    "rms_delay_spread_ns",
    "kurtosis",
    "toa_to_max_ns",
)

#: every key returned by :func:`p4_features`
P4_FEATURE_KEYS: tuple[str, ...] = P4_FEATURES + (
    "rise_time_ns",
    "first_path_power_ratio",
    "n_peaks",
)

# rows per chunk: bounds the (chunk, taps) temporaries to a few tens of MB for 1632 taps
_CHUNK_ROWS = 2048


# ---------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------
def _check_cir(cir, kind: str) -> np.ndarray:
    if kind not in ("amplitude", "energy"):
        raise InvalidValueError(
            f"kind must be 'amplitude' (power = |cir|**2) or 'energy' (samples are energies); got {kind!r}"
        )
    arr = np.asarray(cir)
    if arr.ndim != 2:
        raise DataValidationError(
            f"cir must have shape (n, taps); got shape {arr.shape}. Pass cir[None, :] for a single CIR."
        )
    if arr.shape[1] < 3:
        raise DataValidationError(f"cir needs at least 3 taps to find peaks; got {arr.shape[1]}")
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise DataValidationError(f"cir must be numeric; got dtype {arr.dtype}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise DataValidationError(f"cir contains NaN or inf (first bad row {bad})")
    if kind == "energy":
        if np.iscomplexobj(arr):
            raise DataValidationError(
                "kind='energy' expects real, non-negative energies but cir is complex; use kind='amplitude'"
            )
        if arr.size and arr.min() < 0:
            bad = int(np.argwhere(arr < 0)[0, 0])
            raise DataValidationError(
                f"kind='energy' expects non-negative energies; row {bad} has negative samples. "
                "Use kind='amplitude' for signed CIRs."
            )
    return arr


def _check_period(period_ns) -> float:
    p = float(period_ns)
    if not np.isfinite(p) or p <= 0:
        raise InvalidValueError(f"period_ns must be a positive CIR sample period in ns; got {period_ns!r}")
    return p


def _check_toa(toa_index, n: int, taps: int) -> np.ndarray:
    toa = np.asarray(toa_index, dtype=float)
    if toa.ndim == 0:
        toa = np.full(n, float(toa))
    if toa.shape != (n,):
        raise DataValidationError(f"toa_index must have shape ({n},) to match cir; got {toa.shape}")
    bad = ~np.isfinite(toa) | (toa < 0) | (toa >= taps)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DataValidationError(
            f"toa_index must be a finite sample index in [0, {taps}); row {i} has {toa[i]!r}"
        )
    return toa


def _separation_samples(min_separation_ns: float, period_ns: float) -> int:
    if not np.isfinite(min_separation_ns) or min_separation_ns < 0:
        raise InvalidValueError(f"min_separation_ns must be >= 0 ns; got {min_separation_ns!r}")
    # ceil as in scipy.signal.find_peaks(distance=...); the 1e-9 guards 2.0/0.5 -> 4.000000001
    return max(1, int(np.ceil(min_separation_ns / period_ns - 1e-9)))


def _magnitude_power(arr: np.ndarray, kind: str) -> tuple[np.ndarray, np.ndarray]:
    amp = np.abs(arr).astype(np.float64, copy=False)
    power = amp * amp if kind == "amplitude" else amp
    return amp, power


def _row_chunks(n: int):
    for lo in range(0, max(n, 1), _CHUNK_ROWS):
        yield slice(lo, min(lo + _CHUNK_ROWS, n))


# ---------------------------------------------------------------------------
# peak search (P3 sec. 5.3)
# ---------------------------------------------------------------------------
def _local_maxima(a: np.ndarray) -> np.ndarray:
    """Boolean mask of local maxima per row, with find_peaks' plateau rule.

    A peak is a run of equal samples whose left and right neighbours are both
    lower; its index is the run's middle (rounded down).  The first and last
    samples are never peaks (as in scipy.signal.find_peaks).
    """
    n, taps = a.shape
    step = np.sign(np.diff(a, axis=1))  # step[:, j] = sign(a[j+1] - a[j])
    pos = np.arange(taps - 1)
    last_nonzero = np.where(step != 0, pos, -1)
    np.maximum.accumulate(last_nonzero, axis=1, out=last_nonzero)
    # for a falling step at m, the previous non-zero step j < m must be rising
    prev = np.full_like(last_nonzero, -1)
    prev[:, 1:] = last_nonzero[:, :-1]
    prev_step = np.take_along_axis(step, np.clip(prev, 0, None), axis=1)
    ends = (step < 0) & (prev >= 0) & (prev_step > 0)
    rows, m = np.nonzero(ends)
    mid = (prev[rows, m] + 1 + m) // 2  # plateau spans prev+1 .. m
    mask = np.zeros((n, taps), dtype=bool)
    mask[rows, mid] = True
    return mask


def _enforce_separation(a: np.ndarray, candidates: np.ndarray, distance: int) -> np.ndarray:
    """Keep candidates at least ``distance`` samples apart, higher first.

    This is the greedy rule of ``scipy.signal.find_peaks(distance=...)``
    (process peaks by decreasing amplitude, drop every lower peak closer than
    ``distance``), computed for all rows at once in rounds: a candidate whose
    priority is the maximum among the still-undecided candidates within
    ``+-(distance - 1)`` samples (``maximum_filter1d``) is kept, and its
    neighbours within that window are dropped; repeat until none is undecided.
    With unique priorities this gives exactly the sequential greedy result
    (the "parallel greedy" maximal independent set equals the sequential one).
    A single max-filter round would differ: it also drops a peak whose only
    higher neighbour is itself dropped by a still higher one.  The number of
    rounds is the length of the longest chain of ever-lower peaks closer than
    ``distance`` -- a handful in real CIRs.

    Priorities are amplitude ranks, ties broken towards the later sample;
    scipy leaves the order of exactly equal peaks unspecified.
    """
    if distance <= 1 or not candidates.any():
        return candidates
    rank = np.argsort(np.argsort(a, axis=1, kind="stable"), axis=1, kind="stable")
    size = 2 * distance - 1
    undecided = candidates.copy()
    keep = np.zeros_like(candidates)
    while undecided.any():
        priority = np.where(undecided, rank, -1)
        local_max = maximum_filter1d(priority, size, axis=1, mode="constant", cval=-1)
        winners = undecided & (priority == local_max)
        keep |= winners
        near = maximum_filter1d(winners.view(np.uint8), size, axis=1, mode="constant", cval=0)
        undecided &= near == 0
    return keep


def _significant_peaks(amp: np.ndarray, rel_height: float, distance: int) -> np.ndarray:
    mask = _local_maxima(amp)
    # P3: a peak is significant if it *exceeds* rel_height of the CIR's maximum
    mask &= amp > rel_height * amp.max(axis=1, keepdims=True)
    return _enforce_separation(amp, mask, distance)


def significant_peaks(
    cir: np.ndarray,
    period_ns: float,
    *,
    kind: CirKind = "amplitude",
    rel_height: float = 0.25,
    min_separation_ns: float = 2.0,
) -> np.ndarray:
    """Mask of the significant peaks of each CIR (P3 sec. 5.3).

    A significant peak is a local maximum of ``|cir|`` that exceeds
    ``rel_height`` times the CIR's maximum magnitude, with peaks closer than
    ``min_separation_ns`` resolved in favour of the higher one.  The search runs
    on the raw CIR (the whole buffer, not only after the TOA), as in P3.

    Parameters
    ----------
    cir : ndarray of shape (n, taps)
        Real or complex CIRs as reported by the device.
    period_ns : float
        CIR sample period, ns.
    kind : {"amplitude", "energy"}
        Only validated here (the search uses ``|cir|`` either way).
    rel_height : float
        Threshold as a fraction of the maximum magnitude (P3: 0.25).
    min_separation_ns : float
        Minimum time between two peaks, ns (P3: 2 ns).  Converted to
        ``ceil(min_separation_ns / period_ns)`` samples, as
        ``scipy.signal.find_peaks(distance=...)`` does.

    Returns
    -------
    ndarray of bool, shape (n, taps)
        True at the sample index of each significant peak.  Equal to
        ``find_peaks(|cir|[i], height=<just above the threshold>,
        distance=ceil(min_separation_ns / period_ns))`` row by row (see
        :func:`_enforce_separation` for the only difference: ties between
        exactly equal peak heights).

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(64.0)
    >>> cir = np.exp(-0.5 * (t - 20) ** 2) + 0.5 * np.exp(-0.5 * (t - 32) ** 2)
    >>> np.flatnonzero(significant_peaks(cir[None, :], 1.0)[0])
    array([20, 32])
    """
    arr = _check_cir(cir, kind)
    period = _check_period(period_ns)
    if not 0 <= rel_height < 1:
        raise InvalidValueError(
            f"rel_height must be in [0, 1) (fraction of the maximum); got {rel_height!r}"
        )
    distance = _separation_samples(min_separation_ns, period)
    out = np.zeros(arr.shape, dtype=bool)
    for sl in _row_chunks(len(arr)):
        amp, _ = _magnitude_power(arr[sl], kind)
        out[sl] = _significant_peaks(amp, rel_height, distance)
    return out


def _peak_summary(peaks: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    n_peaks = peaks.sum(axis=1)
    taps = peaks.shape[1]
    first = np.argmax(peaks, axis=1)
    last = taps - 1 - np.argmax(peaks[:, ::-1], axis=1)
    first_last = np.where(n_peaks > 0, (last - first) * period, np.nan)
    return n_peaks.astype(np.int64), first_last


# ---------------------------------------------------------------------------
# power-delay-profile moments from the TOA to the end of the buffer
# ---------------------------------------------------------------------------
def _window(toa: np.ndarray, taps: int) -> tuple[np.ndarray, np.ndarray]:
    start = np.floor(toa).astype(np.int64)
    in_window = np.arange(taps)[None, :] >= start[:, None]
    return start, in_window


def _delay_moments(power, toa, in_window, period):
    """Energy, MED and RMS delay spread of the windowed power delay profile."""
    taps = power.shape[1]
    pw = np.where(in_window, power, 0.0)
    tau_ns = (np.arange(taps)[None, :] - toa[:, None]) * period
    energy = pw.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        # MED = sum(p tau) / sum(p); RMS = sqrt(sum(p (tau - MED)^2) / sum(p))
        # (first and second central moments of the PDP; P3 sec. 5.3, after [17])
        med = (pw * tau_ns).sum(axis=1) / energy
        rms = np.sqrt((pw * (tau_ns - med[:, None]) ** 2).sum(axis=1) / energy)
    med = np.where(energy > 0, med, np.nan)
    rms = np.where(energy > 0, rms, np.nan)
    return energy, med, rms


def cir_statistics(
    cir: np.ndarray,
    period_ns: float,
    toa_index: np.ndarray,
    kind: CirKind = "amplitude",
    *,
    rel_height: float = 0.25,
    min_separation_ns: float = 2.0,
) -> dict[str, np.ndarray]:
    """The CIR statistics of P3 (sec. 5.3, Table 3) for each CIR.

    Parameters
    ----------
    cir : ndarray of shape (n, taps)
        Real or complex CIRs as reported (native units).
    period_ns : float
        CIR sample period, ns.
    toa_index : ndarray of shape (n,) or float
        Fractional first-path index, samples, in ``[0, taps)``.
    kind : {"amplitude", "energy"}
        ``"amplitude"``: power = ``|cir|**2``; ``"energy"``: the samples are
        non-negative energies and power = ``cir``.
    rel_height, min_separation_ns : float
        Significant-peak rule (P3: 25 % of the maximum, 2 ns apart); see
        :func:`significant_peaks`.

    Returns
    -------
    dict of str to ndarray of shape (n,)
        ``n_peaks`` (int64) -- significant peaks in the raw CIR;
        ``first_last_ns`` -- delay between the first and the last significant
        peak, ns (0 with one peak, NaN with none);
        ``energy`` -- sum of power from ``floor(toa_index)`` to the end;
        ``med_ns`` -- power-weighted mean excess delay after the TOA, ns;
        ``rms_ns`` -- RMS delay spread over the same window, ns.

    Raises
    ------
    DataValidationError
        Wrong shapes, NaN/inf samples, TOA outside the buffer, negative energies.

    Examples
    --------
    >>> import numpy as np
    >>> cir = np.zeros((1, 32)); cir[0, 10] = 1.0; cir[0, 20] = 1.0
    >>> s = cir_statistics(cir, 1.0, np.array([10.0]))
    >>> float(s["med_ns"][0]), float(s["rms_ns"][0])
    (5.0, 5.0)
    """
    arr = _check_cir(cir, kind)
    period = _check_period(period_ns)
    n, taps = arr.shape
    toa = _check_toa(toa_index, n, taps)
    if not 0 <= rel_height < 1:
        raise InvalidValueError(
            f"rel_height must be in [0, 1) (fraction of the maximum); got {rel_height!r}"
        )
    distance = _separation_samples(min_separation_ns, period)
    out = {
        "n_peaks": np.zeros(n, dtype=np.int64),
        "first_last_ns": np.empty(n),
        "energy": np.empty(n),
        "med_ns": np.empty(n),
        "rms_ns": np.empty(n),
    }
    for sl in _row_chunks(n):
        amp, power = _magnitude_power(arr[sl], kind)
        peaks = _significant_peaks(amp, rel_height, distance)
        out["n_peaks"][sl], out["first_last_ns"][sl] = _peak_summary(peaks, period)
        _, in_window = _window(toa[sl], taps)
        out["energy"][sl], out["med_ns"][sl], out["rms_ns"][sl] = _delay_moments(
            power, toa[sl], in_window, period
        )
    return out


def p4_features(
    cir: np.ndarray,
    period_ns: float,
    toa_index: np.ndarray,
    kind: CirKind = "amplitude",
    *,
    first_path_samples: int = 3,
    rise_fraction: float = 0.6,
    rel_height: float = 0.25,
    min_separation_ns: float = 2.0,
) -> dict[str, np.ndarray]:
    """LOS/NLOS features of P4 (sec. III-C) plus three companions, per CIR.

    Parameters
    ----------
    cir : ndarray of shape (n, taps)
        Real or complex CIRs as reported (native units).
    period_ns : float
        CIR sample period, ns.
    toa_index : ndarray of shape (n,) or float
        Fractional first-path index, samples, in ``[0, taps)``.
    kind : {"amplitude", "energy"}
        ``"amplitude"``: power = ``|cir|**2``; ``"energy"``: power = ``cir``.
    first_path_samples : int
        Length of the first-path window for ``first_path_power_ratio``.
    rise_fraction : float
        Level, as a fraction of the post-TOA maximum magnitude, that ends the
        rise (0.6 as the ``beta`` of Marano et al., IEEE JSAC 2010).
    rel_height, min_separation_ns : float
        Significant-peak rule for ``n_peaks`` (see :func:`significant_peaks`).

    Returns
    -------
    dict of str to ndarray of shape (n,)
        ``energy`` -- sum of power from ``floor(toa_index)`` to the end;
        ``max_amplitude`` -- maximum of ``|cir|`` over the whole buffer (native);
        ``mean_excess_delay_ns``, ``rms_delay_spread_ns`` -- as ``med_ns`` and
        ``rms_ns`` of :func:`cir_statistics`;
        ``kurtosis`` -- Pearson kurtosis ``m4 / m2**2`` (3 for Gaussian
        samples) of ``|cir|`` over the post-TOA window, NaN if constant;
        ``toa_to_max_ns`` -- ``(argmax |cir| - toa_index) * period_ns``, ns
        (P4's Delta T(TOA, Max); negative if the maximum precedes the TOA);
        ``rise_time_ns`` -- from the TOA to the first crossing of
        ``rise_fraction * max`` after it (linearly interpolated between
        samples, clipped at 0), ns.  Marano et al. start the rise at a noise
        threshold; the device's TOA plays that role here;
        ``first_path_power_ratio`` -- power in samples ``floor(toa_index)`` ..
        ``floor(toa_index) + first_path_samples - 1`` over ``energy``;
        ``n_peaks`` (int64) -- significant peaks in the raw CIR.

    Examples
    --------
    >>> import numpy as np
    >>> cir = np.zeros((1, 32)); cir[0, 10] = 1.0; cir[0, 14] = 2.0
    >>> f = p4_features(cir, 1.0, np.array([10.0]))
    >>> float(f["toa_to_max_ns"][0]), float(f["energy"][0]), int(f["n_peaks"][0])
    (4.0, 5.0, 2)
    """
    arr = _check_cir(cir, kind)
    period = _check_period(period_ns)
    n, taps = arr.shape
    toa = _check_toa(toa_index, n, taps)
    if int(first_path_samples) != first_path_samples or first_path_samples < 1:
        raise InvalidValueError(
            f"first_path_samples must be a positive integer; got {first_path_samples!r}"
        )
    if not 0 < rise_fraction <= 1:
        raise InvalidValueError(f"rise_fraction must be in (0, 1]; got {rise_fraction!r}")
    if not 0 <= rel_height < 1:
        raise InvalidValueError(
            f"rel_height must be in [0, 1) (fraction of the maximum); got {rel_height!r}"
        )
    distance = _separation_samples(min_separation_ns, period)
    out = {k: np.empty(n) for k in P4_FEATURE_KEYS}
    out["n_peaks"] = np.zeros(n, dtype=np.int64)
    k_idx = np.arange(taps)[None, :]
    for sl in _row_chunks(n):
        amp, power = _magnitude_power(arr[sl], kind)
        t = toa[sl]
        rows = np.arange(len(t))
        start, in_window = _window(t, taps)
        energy, med, rms = _delay_moments(power, t, in_window, period)
        out["energy"][sl] = energy
        out["mean_excess_delay_ns"][sl] = med
        out["rms_delay_spread_ns"][sl] = rms

        out["max_amplitude"][sl] = amp.max(axis=1)
        out["toa_to_max_ns"][sl] = (np.argmax(amp, axis=1) - t) * period

        # Pearson kurtosis of the post-TOA magnitude samples
        count = (taps - start).astype(float)
        mean = np.where(in_window, amp, 0.0).sum(axis=1) / count
        dev = np.where(in_window, amp - mean[:, None], 0.0)
        m2 = (dev**2).sum(axis=1) / count
        m4 = (dev**4).sum(axis=1) / count
        with np.errstate(invalid="ignore", divide="ignore"):
            out["kurtosis"][sl] = np.where(m2 > 0, m4 / m2**2, np.nan)

        # rise: first window sample at or above rise_fraction * window max
        win_amp = np.where(in_window, amp, -np.inf)
        level = rise_fraction * win_amp.max(axis=1)
        above = in_window & (amp >= level[:, None])
        k = np.argmax(above, axis=1)
        a_k = amp[rows, k]
        a_prev = amp[rows, np.maximum(k - 1, 0)]
        interp = (k > 0) & (a_prev < level) & (a_k > a_prev)
        with np.errstate(invalid="ignore", divide="ignore"):
            crossing = np.where(interp, k - 1 + (level - a_prev) / (a_k - a_prev), k)
        rise = np.maximum(crossing - t, 0.0) * period
        out["rise_time_ns"][sl] = np.where(level > 0, rise, np.nan)

        first = in_window & (k_idx < start[:, None] + int(first_path_samples))
        fp_power = np.where(first, power, 0.0).sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out["first_path_power_ratio"][sl] = np.where(energy > 0, fp_power / energy, np.nan)

        peaks = _significant_peaks(amp, rel_height, distance)
        out["n_peaks"][sl] = peaks.sum(axis=1)
    return out


def feature_matrix(
    features: dict[str, np.ndarray], names: tuple[str, ...] = P4_FEATURES
) -> np.ndarray:
    """Stack named features into a design matrix.

    Parameters
    ----------
    features : dict of str to ndarray of shape (n,)
        Output of :func:`p4_features` or :func:`cir_statistics`.
    names : tuple of str
        Columns, in order (default: the six P4 features).

    Returns
    -------
    ndarray of float64, shape (n, len(names))
    """
    missing = [k for k in names if k not in features]
    if missing:
        raise KeyError(f"features lack {missing}; available: {sorted(features)}")
    return np.column_stack([np.asarray(features[k], dtype=float) for k in names])
