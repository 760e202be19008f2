"""Verbatim copies of the CIR feature code replaced in issue 18 (commit 41ebd01), the reference of
``tests/test_feature_equivalence.py``.

Function bodies are copied unchanged from ``uwbml/features/cir.py``, ``uwbml/features/cir_windows.py``,
``uwbml/features/representation.py`` (``_native_cir``, ``P4Features.transform``,
``ExtendedFeatures._extra``, here module functions taking the feature keys) and
``uwbml/models/predictor.py`` (``cir_row_status``).  Do not edit them: they are what the fast
implementations must reproduce.
"""
# ruff: noqa
from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter1d, maximum_filter1d

from uwbml.devices import get_device, list_devices
from uwbml.errors import DataValidationError, InvalidValueError, UnknownDeviceError
from uwbml.features.cir_windows import (  # unchanged helpers
    check_fp_index,
    check_window,
    equalisation_sigma_ns,
    reference_pulse_sigma_ns,
    row_label,
)
from uwbml.features.diagnostics import _NOISE_GUARD_NS, _column
from uwbml.features.cir import CIR_STATISTICS_KEYS, P4_FEATURE_KEYS, P4_FEATURES  # noqa: F401
from uwbml.features.representation import EXTENDED_FEATURES, power_db

_CHUNK_ROWS = 2048

# ---------------------------------------------------------------- uwbml.features.cir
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

# ---------------------------------------------------------------- uwbml.features.cir_windows
def _profiles(frame: pd.DataFrame) -> dict[str, Any]:
    devices = frame["device"].astype(str).to_numpy()
    out = {}
    for dev in pd.unique(devices):
        try:
            out[dev] = get_device(dev)
        except UnknownDeviceError as e:
            i = int(np.flatnonzero(devices == dev)[0])
            raise DataValidationError(
                f"column device: unknown device {dev!r} in {row_label(frame, i)}; known: {', '.join(list_devices())}"
            ) from e
    return out

def device_groups(frame: pd.DataFrame):
    """Positions of rows sharing device, tap count and period (a few groups, never rows)."""
    check_cir_frame(frame)
    profiles = _profiles(frame)
    keys = pd.DataFrame({
        "d": frame["device"].astype(str).to_numpy(),
        "t": frame["cir_re"].map(len).to_numpy(),
        "p": np.round(frame["cir_period_ns"].to_numpy(dtype=float), 9),
    })
    for (dev, _, period), pos in keys.groupby(["d", "t", "p"], sort=False).indices.items():
        yield profiles[dev], float(period), np.asarray(pos)

def check_cir_frame(frame: pd.DataFrame) -> None:
    if not isinstance(frame, pd.DataFrame):
        raise TypeError(f"frame must be a pandas DataFrame of data-contract rows; got {type(frame).__name__}")
    missing = [c for c in REQUIRED_CIR_COLUMNS if c not in frame.columns]
    if missing:
        raise DataValidationError(
            f"frame lacks column(s) {missing}: CIR representations need the data-contract columns "
            f"{list(REQUIRED_CIR_COLUMNS)} (and cir_im for complex CIRs); simulate with store_cir=True or import "
            "a dataset that records CIRs"
        )
    null = frame["cir_re"].isna().to_numpy()
    if null.any():
        raise DataValidationError(
            f"column cir_re is null in {row_label(frame, int(np.flatnonzero(null)[0]))}; drop rows without CIRs first"
        )
    for col in ("cir_period_ns", "fp_index"):
        v = pd.to_numeric(frame[col], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(v) | ((v <= 0) if col == "cir_period_ns" else (v < 0))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            what = "a positive sample period in ns" if col == "cir_period_ns" else "a finite CIR sample index >= 0"
            raise DataValidationError(f"column {col} must be {what}; {row_label(frame, i)} has {frame[col].iloc[i]!r}")

def stack_cir(frame: pd.DataFrame, column: str, pos: np.ndarray) -> np.ndarray:
    values = frame[column].to_numpy()[pos]
    arr = np.stack([np.asarray(v, dtype=np.float64) for v in values])
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        i = int(pos[np.flatnonzero(~finite)[0]])
        raise DataValidationError(f"column {column} has NaN or inf samples in {row_label(frame, i)}")
    return arr

def magnitude_only_rows(frame: pd.DataFrame, pos: np.ndarray) -> np.ndarray:
    """Rows of ``frame.iloc[pos]`` without ``cir_im`` (a magnitude-only CIR of a complex chip)."""
    if "cir_im" not in frame.columns:
        return np.ones(len(pos), dtype=bool)
    return frame["cir_im"].iloc[pos].isna().to_numpy()

def cir_amplitude(frame: pd.DataFrame, pos: np.ndarray, device) -> np.ndarray:
    """Amplitude (envelope) of the CIRs of ``frame.iloc[pos]``, one device, one tap count.

    Parameters
    ----------
    frame : DataFrame
        Data-contract rows (``cir_re``, ``cir_im``).
    pos : ndarray of int
        Row positions, all of ``device`` with the same tap count.
    device : DeviceProfile
        Gives ``cir_kind``.

    Returns
    -------
    ndarray of float64, shape (len(pos), taps)
        ``|re + j im|`` (complex_baseband), the Hilbert envelope of the RF scan
        (rf_real), or the reported non-negative envelope (energy; see the module
        docstring), in the chip's native units.
    """
    re = stack_cir(frame, "cir_re", pos)
    kind = device.cir_kind
    if kind == "complex_baseband":
        mag = magnitude_only_rows(frame, pos)
        if mag.any():  # magnitude-only CIRs (e.g. eWINE): cir_re already is |h| (the contract: >= 0)
            neg = mag & (re.min(axis=1) < 0)
            if neg.any():
                i = int(pos[np.flatnonzero(neg)[0]])
                raise DataValidationError(
                    f"column cir_im is null in {row_label(frame, i)} and cir_re has negative samples, but device "
                    f"{device.id!r} reports complex CIRs: store the imaginary part in cir_im, or |h| in cir_re "
                    "(a magnitude-only CIR)")
        if mag.all():
            return re
        im = np.zeros_like(re)
        im[~mag] = stack_cir(frame, "cir_im", pos[~mag])
        return np.where(mag[:, None], re, np.sqrt(re * re + im * im))
    if kind == "rf_real":
        # analytic signal of the real RF scan: |x + j H{x}| is the pulse envelope, the
        # counterpart of |h| of a complex-baseband receiver
        from scipy.signal import hilbert  # lazy: scipy.signal is slow to import

        return np.abs(hilbert(re, axis=1))
    return np.abs(re)  # energy detector: the reported envelope sqrt(energy)

def noise_floor(power: np.ndarray, fp: np.ndarray, period_ns: float, *, guard_ns: float = 20.0,
                min_noise_ns: float = 10.0) -> np.ndarray:
    """Mean noise power of each row, from the taps more than ``guard_ns`` before the TOA.

    Robust mean: samples above 10x the row's median of that region are dropped
    (a stray or wrapped-around path; for exponential noise power only 0.1 % of
    noise samples exceed it), the rest averaged.  The mean, not the median,
    because the noise power's distribution differs between chips (exponential
    for a coherent receiver, a two-tone average for 3db, smoothed by the
    equalisation) while its mean is what "dB over noise" refers to.  Rows whose
    noise region is shorter than ``min_noise_ns`` use the lower half of their
    whole buffer instead.

    Parameters
    ----------
    power : ndarray of shape (n, taps)
        Power samples (any unit).
    fp : ndarray of shape (n,)
        Fractional TOA index, samples.
    period_ns : float
        Sample period, ns.

    Returns
    -------
    ndarray of float64, shape (n,)
        Mean noise power per sample (unit of ``power``); positive (floored at
        the smallest positive normal float).
    """
    n, taps = power.shape
    k = np.arange(taps)[None, :]
    region = k < (fp - guard_ns / period_ns)[:, None]
    short = region.sum(axis=1) * period_ns < min_noise_ns
    if short.any():  # lower half of the whole buffer
        half = power <= np.median(power, axis=1, keepdims=True)
        region = np.where(short[:, None], half, region)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        masked = np.where(region, power, np.nan)
        med = np.nanmedian(masked, axis=1)
        keep = region & (power <= 10.0 * med[:, None])
        noise = np.where(keep, power, 0.0).sum(axis=1) / np.maximum(keep.sum(axis=1), 1)
    return np.maximum(noise, np.finfo(float).tiny)

# ---------------------------------------------------------------- uwbml.features.representation
def _native_cir(frame: pd.DataFrame, pos: np.ndarray, device) -> tuple[np.ndarray, str]:
    """CIR as reported (complex for DW) and the :mod:`uwbml.features.cir` kind (as the P4 pipeline).

    A magnitude-only row of a complex chip becomes ``|h| + 0j``: the P4 / extended features use
    the magnitude only, so they are the same as from the complex samples."""
    re = stack_cir(frame, "cir_re", pos)
    if device.cir_kind == "complex_baseband":
        cir_amplitude(frame, pos, device)  # validates cir_im (or the magnitude-only rule)
        mag = magnitude_only_rows(frame, pos)
        im = np.zeros_like(re)
        if (~mag).any():
            im[~mag] = stack_cir(frame, "cir_im", pos[~mag])
        return re + 1j * im, "amplitude"
    return re, "energy" if device.cir_kind == "energy" else "amplitude"

# ---------------------------------------------------------------- uwbml.models.predictor
def _cir_kinds(devices: np.ndarray) -> dict[str, str]:
    return {d: get_device(d).cir_kind for d in pd.unique(devices)}

def cir_row_status(frame: pd.DataFrame) -> np.ndarray:
    """Per-row validity of the CIR inputs, before any representation runs.

    Returns
    -------
    ndarray of object (str), shape (n,)
        ``"ok"`` or one of the reasons in :data:`PRED_STATUS`.
    """
    n = len(frame)
    status = np.full(n, "ok", dtype=object)
    if n == 0:
        return status
    devices = frame["device"].astype(str).to_numpy()
    kinds = _cir_kinds(devices)
    re = frame["cir_re"].to_numpy(dtype=object)
    has_re = ~frame["cir_re"].isna().to_numpy()
    lengths = np.fromiter(
        (len(x) if h else 0 for x, h in zip(re, has_re, strict=True)), dtype=np.int64, count=n
    )
    # a NaN or inf anywhere in a buffer makes its float64 sum non-finite
    sums = np.fromiter(
        (
            float(np.sum(x, dtype=np.float64)) if ln else np.nan
            for x, ln in zip(re, lengths, strict=True)
        ),
        dtype=np.float64,
        count=n,
    )
    bad = has_re & ((lengths == 0) | ~np.isfinite(sums))
    complex_rows = np.array([kinds[d] == "complex_baseband" for d in devices])
    if complex_rows.any():
        # a complex chip's row without cir_im is a magnitude-only CIR (the contract: every
        # cir_re sample >= 0, e.g. eWINE); with a negative sample it is missing its imaginary part
        has_im = (~frame["cir_im"].isna().to_numpy()) if "cir_im" in frame.columns else np.zeros(n, dtype=bool)
        idx = np.flatnonzero(complex_rows & has_re)
        mins = np.fromiter((float(np.min(re[i])) if lengths[i] else np.nan for i in idx[~has_im[idx]]),
                           dtype=np.float64, count=int((~has_im[idx]).sum()))
        status[idx[~has_im[idx]][~(mins >= 0)]] = "missing_cir"
        if "cir_im" in frame.columns:
            im = frame["cir_im"].to_numpy(dtype=object)
            for i in idx[has_im[idx]]:
                x = im[i]
                if len(x) != lengths[i] or not np.isfinite(np.sum(x, dtype=np.float64)):
                    bad[i] = True
    period = pd.to_numeric(frame["cir_period_ns"], errors="coerce").to_numpy(dtype=np.float64)
    with np.errstate(invalid="ignore"):
        bad |= ~(period > 0)
    status[bad] = "invalid_cir"
    status[~has_re] = "missing_cir"
    fp = pd.to_numeric(frame["fp_index"], errors="coerce").to_numpy(dtype=np.float64)
    ok = status == "ok"
    status[ok & ~np.isfinite(fp)] = "missing_fp_index"
    ok = status == "ok"
    with np.errstate(invalid="ignore"):
        status[ok & ((fp < 0) | (fp >= lengths))] = "fp_index_out_of_range"
    return status

# ---------------------------------------------------------------- representation methods
REQUIRED_CIR_COLUMNS = ("device", "cir_re", "cir_period_ns", "fp_index")


def extended_extra(cir, kind, period, fp) -> dict[str, np.ndarray]:
    stats = cir_statistics(cir, period, fp, kind)
    amp = np.abs(cir)
    power = amp * amp if kind == "amplitude" else amp
    noise = noise_floor(power, fp, period)
    start = np.floor(fp)[:, None]
    excess = np.where(np.arange(power.shape[1])[None, :] >= start, power / noise[:, None] - 1.0, 0.0).sum(axis=1)
    return {"first_last_ns": stats["first_last_ns"], "noise_energy_db": power_db(np.maximum(excess, 1.0))}

def _no_extra(cir, kind, period, fp):
    return {}


class _Rep:
    def __init__(self, keys, extra):
        self._keys, self._extra = keys, extra

    def transform(self, frame: pd.DataFrame) -> np.ndarray:
        out = np.zeros((len(frame), len(self._keys)), dtype=np.float32)
        for dev, period, pos in device_groups(frame):
            cir, kind = _native_cir(frame, pos, dev)
            fp = check_fp_index(frame, pos, cir.shape[1])
            f = p4_features(cir, period, fp, kind=kind)
            f.update(self._extra(cir, kind, period, fp))
            out[pos] = np.column_stack([np.asarray(f[k], dtype=float) for k in self._keys])
        return np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)  # undefined (zero-energy rows) -> 0

def p4_transform(frame: pd.DataFrame) -> np.ndarray:
    """``P4Features().transform(frame)`` of 41ebd01."""
    return _Rep(P4_FEATURES, _no_extra).transform(frame)


def extended_transform(frame: pd.DataFrame) -> np.ndarray:
    """``ExtendedFeatures().transform(frame)`` of 41ebd01."""
    return _Rep(EXTENDED_FEATURES, extended_extra).transform(frame)


# ---------------------------------------------------------------- uwbml.features.cir_windows (windows)
def _resample(values: np.ndarray, fp: np.ndarray, native_period_ns: float, before: int, after: int,
              period_ns: float) -> np.ndarray:
    """Linear interpolation of ``values`` (n, taps) onto ``fp + (j - before) * period_ns``; outside -> 0."""
    n, taps = values.shape
    offsets = (np.arange(before + after) - before) * (period_ns / native_period_ns)
    x = fp[:, None] + offsets[None, :]
    inside = (x >= 0) & (x <= taps - 1)
    i0 = np.clip(np.floor(x).astype(np.int64), 0, taps - 2)
    w = np.clip(x - i0, 0.0, 1.0)
    a0 = np.take_along_axis(values, i0, axis=1)
    a1 = np.take_along_axis(values, i0 + 1, axis=1)
    return np.where(inside, a0 * (1.0 - w) + a1 * w, 0.0)


def toa_window(frame: pd.DataFrame, before: int = 30, after: int = 10, period_ns: float = 1.0) -> np.ndarray:
    """TOA-aligned CIR amplitude window (P3: 30 samples before, 10 after the TOA at 1 ns).

    Parameters
    ----------
    frame : DataFrame
        Data-contract rows with ``device``, ``cir_re`` (``cir_im``),
        ``cir_period_ns`` and ``fp_index``; devices may be mixed.
    before, after : int
        Grid samples before and from the TOA on.
    period_ns : float
        Grid spacing, ns.

    Returns
    -------
    ndarray of float32, shape (n, before + after)
        :func:`cir_amplitude` (native units) linearly interpolated at
        ``fp_index + (j - before) * period_ns`` (sample ``before`` is the TOA);
        grid points outside the buffer are 0.

    Raises
    ------
    ValueError
        Missing columns, null / NaN CIR, unknown device, ``fp_index`` outside the
        buffer (the message names the column and the first bad row).
    """
    before, after, period_ns = check_window(before, after, period_ns)
    out = np.zeros((len(frame), before + after), dtype=np.float32)
    for dev, native, pos in device_groups(frame):
        amp = cir_amplitude(frame, pos, dev)
        fp = check_fp_index(frame, pos, amp.shape[1])
        out[pos] = _resample(amp, fp, native, before, after, period_ns)
    return out


def agnostic_power(frame: pd.DataFrame, before: int, after: int, *, period_ns: float = 1.0,
                   reference_sigma_ns: float | None = None, guard_ns: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """Equalised power over the own noise floor on a TOA-aligned grid (linear, not dB).

    Parameters
    ----------
    frame : DataFrame
        Data-contract rows (devices may be mixed).
    before, after : int
        Grid samples before / from the TOA on.
    period_ns : float
        Grid spacing, ns.
    reference_sigma_ns : float, optional
        Envelope std of the reference pulse (default :func:`reference_pulse_sigma_ns`).
    guard_ns : float
        Noise region ends this long before the TOA (:func:`noise_floor`).

    Returns
    -------
    snr : ndarray of float64, shape (n, before + after)
        Smoothed power / noise floor (1 = the mean noise power); 0 outside the buffer.
    smoothing_ns : ndarray of float64, shape (n,)
        Gaussian kernel std applied to each row's power profile, ns.
    """
    before, after, period_ns = check_window(before, after, period_ns)
    ref = reference_pulse_sigma_ns() if reference_sigma_ns is None else float(reference_sigma_ns)
    out = np.zeros((len(frame), before + after))
    smoothing = np.zeros(len(frame))
    for dev, native, pos in device_groups(frame):
        amp = cir_amplitude(frame, pos, dev)
        fp = check_fp_index(frame, pos, amp.shape[1])
        power = amp * amp
        k_ns = equalisation_sigma_ns(dev.pulse_sigma_s * 1e9, ref)
        if k_ns > 0:
            power = gaussian_filter1d(power, k_ns / native, axis=1, mode="nearest", truncate=4.0)
        noise = noise_floor(power, fp, native, guard_ns=guard_ns)
        out[pos] = _resample(power / noise[:, None], fp, native, before, after, period_ns)
        smoothing[pos] = k_ns
    return out, smoothing


# ---------------------------------------------------------------- uwbml.features.diagnostics
def _from_cir(frame: pd.DataFrame, registers) -> dict[str, np.ndarray]:
    """``FP_AMPLk`` / ``STD_NOISE`` read off complex-baseband CIRs (NaN elsewhere), one pass."""
    out = {r: np.full(len(frame), np.nan) for r in registers}
    if not {"cir_re", "cir_im", "fp_index", "cir_period_ns", "device"} <= set(frame.columns):
        return out
    has = (frame["cir_re"].notna() & frame["cir_im"].notna()).to_numpy().copy()
    fp = _column(frame, "fp_index")
    has &= np.isfinite(fp)
    if not has.any():
        return out
    keys = pd.DataFrame({
        "d": frame["device"].astype(str).to_numpy(),
        "t": frame["cir_re"].map(lambda x: len(x) if x is not None else 0).to_numpy(),
        "p": np.round(_column(frame, "cir_period_ns"), 9),
    })
    rows = np.flatnonzero(has)
    for (dev, taps, period), sub in keys.iloc[rows].groupby(["d", "t", "p"], sort=False).indices.items():
        pos = rows[sub]
        try:
            if get_device(dev).cir_kind != "complex_baseband" or taps < 8 or not period > 0:
                continue
        except Exception:  # noqa: BLE001 - unknown device: no CIR reading, the row is just missing it
            continue
        re = np.stack([np.asarray(v, dtype=np.float64) for v in frame["cir_re"].to_numpy()[pos]])
        im = np.stack([np.asarray(v, dtype=np.float64) for v in frame["cir_im"].to_numpy()[pos]])
        if re.shape != im.shape:
            continue
        fl = np.floor(fp[pos]).astype(np.int64)
        r = np.arange(len(pos))
        for reg in registers:
            if reg.startswith("fp_ampl"):
                idx = fl + int(reg[-1])
                inside = (idx >= 0) & (idx < taps)
                vals = np.full(len(pos), np.nan)
                vals[inside] = np.hypot(re[r[inside], idx[inside]], im[r[inside], idx[inside]])
            else:  # noise_std: per-quadrature std of the taps before the guard
                end = fl - int(np.ceil(_NOISE_GUARD_NS / period))
                mask = np.arange(taps)[None, :] < end[:, None]
                z = np.where(mask, 1.0, np.nan)
                with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # rows without noise taps -> NaN
                    sd = np.sqrt((np.nanvar(re * z, axis=1) + np.nanvar(im * z, axis=1)) / 2.0)
                vals = np.where(mask.sum(axis=1) >= 16, sd, np.nan)
            out[reg][pos] = vals
    return out
