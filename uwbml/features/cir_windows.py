"""CIR buffers seen the same way for every chip: row checks, amplitudes, TOA-aligned windows and the
device-agnostic power profile (the signal processing under :mod:`uwbml.features.representation`).

* :func:`cir_amplitude` -- ``|h|`` of complex baseband CIRs, the Hilbert envelope of an RF-sampled
  real scan, the reported envelope of an energy detector;
* :func:`toa_window` -- P3's window: samples before / after the chip's fractional TOA on a common
  grid (1 ns by default);
* :func:`agnostic_power` -- the device-agnostic power window (pulse equalised to the reference
  pulse, :func:`noise_floor`-normalised dB; the design is in :mod:`uwbml.features.representation`);
* :func:`calibrated_toa` -- the TOA in ns with the chip's CIR offset;
* :func:`check_cir_frame`, :func:`check_fp_index`, :func:`check_window` -- the errors that name the
  row, column and fix for bad CIR rows.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter1d

from ..devices import get_device, list_devices
from ..errors import DataValidationError, InvalidValueError, UnknownDeviceError

__all__ = [
    "agnostic_power",
    "calibrated_toa",
    "check_cir_frame",
    "check_fp_index",
    "check_window",
    "cir_amplitude",
    "device_groups",
    "equalisation_sigma_ns",
    "magnitude_only_rows",
    "noise_floor",
    "power_db",
    "reference_pulse_sigma_ns",
    "row_label",
    "stack_cir",
    "toa_window",
    "REQUIRED_CIR_COLUMNS",
]

#: the columns every CIR representation reads
REQUIRED_CIR_COLUMNS = ("device", "cir_re", "cir_period_ns", "fp_index")


# ---------------------------------------------------------------------------
# validation and CIR amplitude
# ---------------------------------------------------------------------------
def row_label(frame: pd.DataFrame, pos: int) -> str:
    return f"row {pos} (index {frame.index[pos]!r})"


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


def check_fp_index(frame: pd.DataFrame, pos: np.ndarray, taps: int) -> np.ndarray:
    fp = frame["fp_index"].to_numpy(dtype=float)[pos]
    bad = fp > taps - 1
    if bad.any():
        i = int(pos[np.flatnonzero(bad)[0]])
        raise DataValidationError(
            f"column fp_index must lie inside the CIR buffer [0, {taps - 1}]; {row_label(frame, i)} has {fp[bad][0]!r}"
        )
    return fp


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


def check_window(before: int, after: int, period_ns: float) -> tuple[int, int, float]:
    if int(before) != before or int(after) != after or before < 0 or after < 0 or before + after < 1:
        raise InvalidValueError(f"before and after must be non-negative integers with before + after >= 1; got {before!r}, {after!r}")
    if not np.isfinite(period_ns) or period_ns <= 0:
        raise InvalidValueError(f"period_ns must be a positive grid spacing in ns; got {period_ns!r}")
    return int(before), int(after), float(period_ns)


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


# ---------------------------------------------------------------------------
# device-agnostic power profile
# ---------------------------------------------------------------------------
def reference_pulse_sigma_ns(devices: tuple[str, ...] | None = None) -> float:
    """Envelope std (ns) of the widest Gaussian pulse among ``devices`` (default: all registered)."""
    ids = tuple(devices) if devices is not None else tuple(list_devices())
    return max(get_device(d).pulse_sigma_s for d in ids) * 1e9


def equalisation_sigma_ns(device_sigma_ns: float, reference_sigma_ns: float) -> float:
    """Std (ns) of the Gaussian that smooths a power profile from ``device_sigma_ns`` to the reference.

    A Gaussian envelope of std ``s`` has a power profile of std ``s / sqrt(2)``;
    variances add under convolution, so ``k = sqrt((s_ref**2 - s**2) / 2)``
    (0 when the device pulse is at least as wide as the reference).

    Examples
    --------
    >>> round(equalisation_sigma_ns(0.6, 1.0), 6)
    0.565685
    """
    return float(np.sqrt(max(reference_sigma_ns**2 - device_sigma_ns**2, 0.0) / 2.0))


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


def power_db(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return 10.0 * np.log10(x)


def calibrated_toa(frame: pd.DataFrame) -> np.ndarray:
    """``fp_index`` moved by each chip's constant detection lead (samples): the path arrival.

    A leading-edge detector crosses its threshold :func:`uwbml.sim.cir.crossing_lead_taps`
    samples before a clean path at its calibration SNR -- the constant an antenna-delay
    calibration removes from the range.  Adding it aligns every chip's window on the path
    itself instead of on a chip-specific point of the pulse's flank (3db: 3.4 ns, DW1000:
    1.4 ns, TDSR: 1.8 ns), without looking at the data.
    """
    from ..sim.cir import crossing_lead_taps

    check_cir_frame(frame)
    profiles = _profiles(frame)
    devices = frame["device"].astype(str).to_numpy()
    lead = np.zeros(len(frame))
    for dev, prof in profiles.items():
        lead[devices == dev] = crossing_lead_taps(prof)
    return frame["fp_index"].to_numpy(dtype=float) + lead
