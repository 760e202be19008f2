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

from typing import Any

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter1d

from ..devices import get_device, list_devices
from ..errors import DataValidationError, InvalidTypeError, InvalidValueError, UnknownDeviceError
from . import cir_kernels as _k
from .cir_kernels import Scratch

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
    "cir_block",
    "CirBlocks",
    "CirRows",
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
        raise InvalidTypeError(f"frame must be a pandas DataFrame of data-contract rows; got {type(frame).__name__}")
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
    """Positions of rows sharing device, tap count and period (a few groups, never rows).

    Yields ``(profile, period_ns, pos)`` in the order of each group's first row."""
    check_cir_frame(frame)
    profiles = _profiles(frame)
    dev_code, devs = pd.factorize(frame["device"].astype(str).to_numpy())
    values = frame["cir_re"].to_numpy()
    taps = np.fromiter(map(len, values), dtype=np.int64, count=len(values))
    per_code, periods = pd.factorize(np.round(frame["cir_period_ns"].to_numpy(dtype=float), 9))
    if not len(values):
        return
    _, first, inverse = np.unique(np.stack([dev_code, taps, per_code], axis=1), axis=0, return_index=True,
                                  return_inverse=True)
    inverse = inverse.reshape(-1)
    groups = np.split(np.argsort(inverse, kind="stable"), np.cumsum(np.bincount(inverse))[:-1])
    for g in np.argsort(first):
        pos = groups[g]
        yield profiles[devs[dev_code[pos[0]]]], float(periods[per_code[pos[0]]]), pos


class CirBlocks:
    """The CIR buffers of a frame, copied out of their row arrays once: one (rows, taps) block
    per column and buffer length.

    :func:`uwbml.models.predictor.cir_row_status` checks the rows on these blocks and the
    representations read their CIRs from them (``cir_blocks=`` of :func:`cir_block` and the
    functions above it), so :meth:`Predictor.correct <uwbml.models.Predictor.correct>` copies
    each buffer once.  :meth:`subset` re-indexes them for ``frame.iloc[idx]``.
    """

    def __init__(self, frame: pd.DataFrame, columns: tuple[str, ...] = ("cir_re", "cir_im")):
        self._cols: dict[str, tuple] = {}
        n = len(frame)
        for c in columns:
            if c not in frame.columns:
                continue
            values = frame[c].to_numpy(dtype=object)
            present = ~frame[c].isna().to_numpy()
            lengths = np.zeros(n, dtype=np.int64)
            lengths[present] = np.fromiter(map(len, values[present]), dtype=np.int64, count=int(present.sum()))
            block_of = np.full(n, -1, dtype=np.int64)
            row_in = np.zeros(n, dtype=np.int64)
            blocks = []
            for length in np.unique(lengths[present & (lengths > 0)]):  # a few buffer lengths, not rows
                rows = np.flatnonzero(present & (lengths == length))
                block = np.concatenate(values[rows]).reshape(len(rows), int(length))
                if block.dtype.kind not in "fiu":
                    block = block.astype(np.float64)
                block_of[rows] = len(blocks)
                row_in[rows] = np.arange(len(rows))
                blocks.append(block)
            self._cols[c] = (present, lengths, block_of, row_in, blocks, [None] * len(blocks))

    def subset(self, idx: np.ndarray) -> CirBlocks:
        """The blocks of ``frame.iloc[idx]`` (no copy of the buffers)."""
        out = object.__new__(CirBlocks)
        out._cols = {c: (p[idx], ln[idx], b[idx], r[idx], blocks, sums)
                     for c, (p, ln, b, r, blocks, sums) in self._cols.items()}
        return out

    def has(self, column: str) -> bool:
        return column in self._cols

    def lengths(self, column: str) -> np.ndarray:
        """Buffer length of every row (0 where the value is null)."""
        return self._cols[column][1]

    def take(self, column: str, rows: np.ndarray) -> np.ndarray | None:
        """The buffers of ``rows`` as one array (None unless they share one length)."""
        _, _, block_of, row_in, blocks, _ = self._cols[column]
        b = block_of[rows]
        if not len(rows) or b[0] < 0 or (b != b[0]).any():
            return None
        block, r = blocks[b[0]], row_in[rows]
        if len(r) == len(block) and (r == np.arange(len(r))).all():
            return block
        return block[r]

    def row_sums(self, column: str, rows: np.ndarray) -> np.ndarray:
        """Per row a sum of the buffer that is finite iff its float64 sum is (NaN: no buffer)."""
        _, _, block_of, row_in, blocks, sums = self._cols[column]
        out = np.full(len(rows), np.nan)
        b = block_of[rows]
        for k in np.unique(b[b >= 0]):
            if sums[k] is None:
                block = blocks[k]
                # the block's own sum (float32 for stored CIRs) is finite iff every sample is,
                # unless it overflows: only those rows need the float64 sum
                s = block.sum(axis=1)
                recheck = ~np.isfinite(s)
                s = s.astype(np.float64)
                if recheck.any():
                    s[recheck] = block[recheck].sum(axis=1, dtype=np.float64)
                sums[k] = s
            sel = b == k
            out[sel] = sums[k][row_in[rows[sel]]]
        return out

    def row_mins(self, column: str, rows: np.ndarray) -> np.ndarray:
        """Per-row minimum of the buffer (NaN: no buffer)."""
        _, _, block_of, row_in, blocks, _ = self._cols[column]
        out = np.full(len(rows), np.nan)
        b = block_of[rows]
        for k in np.unique(b[b >= 0]):
            sel = b == k
            out[sel] = blocks[k][row_in[rows[sel]]].min(axis=1)
        return out


def cir_block(frame: pd.DataFrame, column: str, pos: np.ndarray, cir_blocks: CirBlocks | None = None) -> np.ndarray:
    """The buffers of ``frame[column].iloc[pos]`` (one length) as one (len(pos), taps) array, dtype kept.

    One ``np.concatenate`` over the row arrays (float32 as stored) instead of a conversion
    per row, or the rows of ``cir_blocks`` (the same values); the values are those of
    :func:`stack_cir` before its cast to float64.

    Raises
    ------
    DataValidationError
        NaN or inf samples (names the column and the first bad row).
    """
    arr = None if cir_blocks is None or not cir_blocks.has(column) else cir_blocks.take(column, pos)
    if arr is not None:
        finite = np.isfinite(cir_blocks.row_sums(column, pos))
        if not finite.all():
            i = int(pos[np.flatnonzero(~finite)[0]])
            raise DataValidationError(f"column {column} has NaN or inf samples in {row_label(frame, i)}")
        return arr
    values = frame[column].to_numpy()[pos]
    lengths = np.fromiter(map(len, values), dtype=np.int64, count=len(values))
    if len(values) == 0 or (lengths != lengths[0]).any():
        arr = np.stack([np.asarray(v, dtype=np.float64) for v in values])  # numpy's own error
    else:
        arr = np.concatenate(values).reshape(len(values), int(lengths[0]))
        if arr.dtype.kind not in "fiu":
            arr = arr.astype(np.float64)
    if arr.dtype.kind == "f" and not np.isfinite(arr.sum(axis=1)).all():  # NaN/inf (or an overflow) somewhere
        finite = np.isfinite(arr).all(axis=1)
        if not finite.all():
            i = int(pos[np.flatnonzero(~finite)[0]])
            raise DataValidationError(f"column {column} has NaN or inf samples in {row_label(frame, i)}")
    return arr


def stack_cir(frame: pd.DataFrame, column: str, pos: np.ndarray) -> np.ndarray:
    """:func:`cir_block` as float64."""
    return cir_block(frame, column, pos).astype(np.float64, copy=False)


def magnitude_only_rows(frame: pd.DataFrame, pos: np.ndarray) -> np.ndarray:
    """Rows of ``frame.iloc[pos]`` without ``cir_im`` (a magnitude-only CIR of a complex chip)."""
    if "cir_im" not in frame.columns:
        return np.ones(len(pos), dtype=bool)
    return frame["cir_im"].iloc[pos].isna().to_numpy()


class CirRows:
    """The validated CIR buffers of one device group (one tap count), as stored (float32).

    ``re`` and ``im`` (zeros on magnitude-only rows; None for a real-valued chip) of shape
    (len(pos), taps); :meth:`amplitude` gives :func:`cir_amplitude` of any subset of them,
    so a long batch can be processed in chunks that fit the CPU cache.

    Raises
    ------
    DataValidationError
        NaN/inf samples, or a complex chip's row without ``cir_im`` whose ``cir_re`` is not a
        magnitude (negative samples); the message names the column and the first bad row.
    """

    def __init__(self, frame: pd.DataFrame, pos: np.ndarray, device, cir_blocks: CirBlocks | None = None):
        self.kind = device.cir_kind
        self.re = cir_block(frame, "cir_re", pos, cir_blocks)
        self.im = None
        self.mag = np.zeros(len(pos), dtype=bool)
        if self.kind != "complex_baseband":
            return
        mag = self.mag = magnitude_only_rows(frame, pos)
        if mag.any():  # magnitude-only CIRs (e.g. eWINE): cir_re already is |h| (the contract: >= 0)
            neg = mag & (self.re.min(axis=1) < 0)
            if neg.any():
                i = int(pos[np.flatnonzero(neg)[0]])
                raise DataValidationError(
                    f"column cir_im is null in {row_label(frame, i)} and cir_re has negative samples, but device "
                    f"{device.id!r} reports complex CIRs: store the imaginary part in cir_im, or |h| in cir_re "
                    "(a magnitude-only CIR)")
        if mag.all():
            self.im = np.zeros_like(self.re)
        elif mag.any():
            im = cir_block(frame, "cir_im", pos[~mag], cir_blocks)
            self.im = np.zeros(self.re.shape, dtype=np.result_type(self.re, im))
            self.im[~mag] = im
        else:
            self.im = cir_block(frame, "cir_im", pos, cir_blocks)

    @property
    def taps(self) -> int:
        return self.re.shape[1]

    def amplitude_at(self, rows: np.ndarray | slice, *taps: np.ndarray) -> list[np.ndarray]:
        """``np.take_along_axis(self.amplitude(rows), t, axis=1)`` for each ``t`` of ``taps``, computing
        only those samples (a sample's amplitude depends on that sample alone, except for the
        Hilbert envelope, computed once)."""
        if self.kind == "rf_real":
            amp = self.amplitude(rows)
            return [np.take_along_axis(amp, t, axis=1) for t in taps]
        re_rows = self.re[rows]
        im_rows = self.im[rows] if self.kind == "complex_baseband" else None
        mag = self.mag[rows]
        out = []
        for t in taps:
            re = np.take_along_axis(re_rows, t, axis=1).astype(np.float64)
            if im_rows is None:
                out.append(np.abs(re))
            elif mag.all():
                out.append(re)
            else:
                im = np.take_along_axis(im_rows, t, axis=1).astype(np.float64)
                out.append(np.where(mag[:, None], re, np.sqrt(re * re + im * im)))
        return out

    def amplitude(self, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """:func:`cir_amplitude` of ``rows`` (positions into this group), float64."""
        re = self.re[rows].astype(np.float64)
        if self.kind == "complex_baseband":
            mag = self.mag[rows]
            if mag.all():
                return re
            im = self.im[rows].astype(np.float64)
            return np.where(mag[:, None], re, np.sqrt(re * re + im * im))
        if self.kind == "rf_real":
            # analytic signal of the real RF scan: |x + j H{x}| is the pulse envelope, the
            # counterpart of |h| of a complex-baseband receiver
            from scipy.signal import hilbert  # lazy: scipy.signal is slow to import

            return np.abs(hilbert(re, axis=1))
        return np.abs(re)  # energy detector: the reported envelope sqrt(energy)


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
    return CirRows(frame, pos, device).amplitude()


def check_fp_index(frame: pd.DataFrame, pos: np.ndarray, taps: int) -> np.ndarray:
    fp = frame["fp_index"].to_numpy(dtype=float)[pos]
    bad = fp > taps - 1
    if bad.any():
        i = int(pos[np.flatnonzero(bad)[0]])
        raise DataValidationError(
            f"column fp_index must lie inside the CIR buffer [0, {taps - 1}]; {row_label(frame, i)} has {fp[bad][0]!r}"
        )
    return fp


def _grid(fp: np.ndarray, taps: int, native_period_ns: float, before: int, after: int, period_ns: float):
    """Where ``fp + (j - before) * period_ns`` falls in the buffer: inside mask, left tap, weight."""
    offsets = (np.arange(before + after) - before) * (period_ns / native_period_ns)
    x = fp[:, None] + offsets[None, :]
    inside = (x >= 0) & (x <= taps - 1)
    i0 = np.clip(np.floor(x).astype(np.int64), 0, taps - 2)
    w = np.clip(x - i0, 0.0, 1.0)
    return inside, i0, w


def _interpolate(a0: np.ndarray, a1: np.ndarray, inside: np.ndarray, w: np.ndarray) -> np.ndarray:
    return np.where(inside, a0 * (1.0 - w) + a1 * w, 0.0)


def _resample(values: np.ndarray, fp: np.ndarray, native_period_ns: float, before: int, after: int,
              period_ns: float) -> np.ndarray:
    """Linear interpolation of ``values`` (n, taps) onto ``fp + (j - before) * period_ns``; outside -> 0."""
    inside, i0, w = _grid(fp, values.shape[1], native_period_ns, before, after, period_ns)
    a0 = np.take_along_axis(values, i0, axis=1)
    a1 = np.take_along_axis(values, i0 + 1, axis=1)
    return _interpolate(a0, a1, inside, w)


def check_window(before: int, after: int, period_ns: float) -> tuple[int, int, float]:
    if int(before) != before or int(after) != after or before < 0 or after < 0 or before + after < 1:
        raise InvalidValueError(f"before and after must be non-negative integers with before + after >= 1; got {before!r}, {after!r}")
    if not np.isfinite(period_ns) or period_ns <= 0:
        raise InvalidValueError(f"period_ns must be a positive grid spacing in ns; got {period_ns!r}")
    return int(before), int(after), float(period_ns)


def toa_window(frame: pd.DataFrame, before: int = 30, after: int = 10, period_ns: float = 1.0, *,
               cir_blocks: CirBlocks | None = None) -> np.ndarray:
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
    cir_blocks : CirBlocks, optional
        The frame's buffers, already stacked (:class:`CirBlocks`).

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
        rows = CirRows(frame, pos, dev, cir_blocks)
        fp = check_fp_index(frame, pos, rows.taps)
        for lo in range(0, len(pos), _k.CHUNK_ROWS):  # rows are independent: chunks that fit the cache
            sl = slice(lo, lo + _k.CHUNK_ROWS)
            inside, i0, w = _grid(fp[sl], rows.taps, native, before, after, period_ns)
            a0, a1 = rows.amplitude_at(sl, i0, i0 + 1)
            out[pos[sl]] = _interpolate(a0, a1, inside, w)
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


def _masked_median(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``np.nanmedian(np.where(mask, values, nan), axis=1)`` (NaN for an empty row), without
    nanmedian's Python call per row.

    The masked-out samples of a row become ``m_lo`` times -inf and the rest +inf, with
    ``m_lo`` chosen so that the row's middle order statistics land at the same column
    ``K = (w - 1) // 2`` for every row; one ``np.partition`` at ``K`` then gives the lower
    middle value and the minimum right of ``K`` the upper one.  The median is their mean
    ``(a + b) / 2`` as numpy computes it (``a`` itself for an odd count).
    """
    n, w = values.shape
    count = mask.sum(axis=1)
    K = (w - 1) // 2
    m_lo = K - (count - 1) // 2  # in [0, w - count]: the -inf fillers before the row's values
    rank_out = np.cumsum(~mask, axis=1) - 1  # position of a masked-out sample among its row's
    return _middle(_fill_outside(values, mask, rank_out < m_lo[:, None]), K, count)


def _fill_outside(values: np.ndarray, mask: np.ndarray, low: np.ndarray) -> np.ndarray:
    """``values`` where ``mask``, else -inf where ``low`` and +inf elsewhere, in ``values``' dtype."""
    inf = values.dtype.type(np.inf)
    return np.where(mask, values, np.where(low, -inf, inf))


def _middle(filled: np.ndarray, K: int, count: np.ndarray, width: int | None = None) -> np.ndarray:
    """The median of the ``count`` finite-ranked values of each row of :func:`_masked_median`'s array
    (partitioned in place).

    ``width`` is the width nanmedian saw: below 600 columns numpy takes a masked-array median
    that returns ``(a + a) / 2`` for an odd count (the same number unless ``2a`` overflows)."""
    filled.partition(K, axis=1)
    part = filled
    a = part[:, K]
    b = part[:, K + 1 :].min(axis=1) if K + 1 < part.shape[1] else a
    width = filled.shape[1] if width is None else width
    with np.errstate(invalid="ignore", over="ignore"):
        med = np.where(count % 2 == 1, (a + a) / 2 if width < 600 else a, (a + b) / 2)
    return np.where(count > 0, med, np.nan)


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
    if not np.issubdtype(power.dtype, np.floating):
        power = power.astype(float)
    fp = np.asarray(fp)
    noise = np.empty(n)
    sc = Scratch()
    for lo in range(0, n, _k.CHUNK_ROWS):  # rows are independent; chunks keep the temporaries in cache
        sl = slice(lo, lo + _k.CHUNK_ROWS)
        noise[sl] = _noise_floor(power[sl], fp[sl], period_ns, guard_ns, min_noise_ns, sc)
    return np.maximum(noise, np.finfo(float).tiny)


def chunk_noise_floor(power: np.ndarray, fp: np.ndarray, period_ns: float, scratch: Scratch) -> np.ndarray:
    """:func:`noise_floor` (default guard) of one chunk of float64 rows, with the buffers of ``scratch``."""
    return np.maximum(_noise_floor(power, fp, period_ns, 20.0, 10.0, scratch), np.finfo(float).tiny)


def _noise_floor(power, fp, period_ns, guard_ns, min_noise_ns, sc: Scratch) -> np.ndarray:
    """:func:`noise_floor` of one chunk (before the floor at the smallest normal float)."""
    n, taps = power.shape
    k = np.arange(taps)
    limit = fp - guard_ns / period_ns
    # the noise region k < limit is a prefix of each row: its length
    length = np.where(np.isnan(limit), 0, np.clip(np.ceil(np.nan_to_num(limit, posinf=taps, neginf=0)), 0, taps))
    length = length.astype(np.int64)
    short = length * period_ns < min_noise_ns
    # nanmedian skips NaN samples, so such a row's region is no prefix: the general path (a
    # non-finite row sum flags it, and an inf-only row, which that path handles as well)
    nan_rows = ~np.isfinite(power.sum(axis=1))
    general = short | nan_rows | (length == 0)
    noise = np.empty(n)
    fast = np.flatnonzero(~general)
    if fast.size:
        # prefix rows: the median over columns 0 .. width - 1, the sums over the full row
        width = int(length[fast].max())
        p, L = (power, length) if fast.size == n else (power[fast], length[fast])
        head = p[:, :width]
        K = (width - 1) // 2
        m_lo = K - (L - 1) // 2  # -inf fillers right after each row's region, then +inf
        # columns band .. width - 1 are outside some row's region; all before it are inside every row's
        band = int(L.min())
        col = k[None, band:width]
        filled = sc.array("nf_filled", head.shape, head.dtype)
        np.copyto(filled, head)
        inf = filled.dtype.type(np.inf)
        np.copyto(filled[:, band:], -inf, where=(col >= L[:, None]) & (col < (L + m_lo)[:, None]))
        np.copyto(filled[:, band:], inf, where=col >= (L + m_lo)[:, None])
        med = _middle(filled, K, L, taps)
        keep = sc.array("nf_keep", head.shape, bool)
        with np.errstate(invalid="ignore"):
            np.less_equal(head, 10.0 * med[:, None], out=keep)
        keep[:, band:] &= col < L[:, None]
        drop = np.logical_not(keep, out=sc.array("nf_drop", head.shape, bool))
        kept = sc.padded("sum", len(fast), taps, 0, width, 0.0, power.dtype)  # zeros after: the reference's row
        np.copyto(kept[:, :width], head)
        np.copyto(kept[:, :width], 0.0, where=drop)
        noise[fast] = kept.sum(axis=1) / np.maximum(np.count_nonzero(keep, axis=1), 1)
    slow = np.flatnonzero(general)
    if slow.size:
        p = power[slow]
        region = k[None, :] < limit[slow, None]
        sh = short[slow]
        if sh.any():  # lower half of the whole buffer
            half = p[sh] <= np.median(p[sh], axis=1, keepdims=True)
            region[sh] = half
        with np.errstate(invalid="ignore"):
            med = _masked_median(p, region & ~np.isnan(p))  # width taps: as nanmedian saw it
            keep = region & (p <= 10.0 * med[:, None])
        noise[slow] = np.where(keep, p, 0.0).sum(axis=1) / np.maximum(keep.sum(axis=1), 1)
    return noise


def agnostic_power(frame: pd.DataFrame, before: int, after: int, *, period_ns: float = 1.0,
                   reference_sigma_ns: float | None = None, guard_ns: float = 20.0,
                   cir_blocks: CirBlocks | None = None) -> tuple[np.ndarray, np.ndarray]:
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
    cir_blocks : CirBlocks, optional
        The frame's buffers, already stacked (:class:`CirBlocks`).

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
    sc = Scratch()
    for dev, native, pos in device_groups(frame):
        rows = CirRows(frame, pos, dev, cir_blocks)
        fp = check_fp_index(frame, pos, rows.taps)
        k_ns = equalisation_sigma_ns(dev.pulse_sigma_s * 1e9, ref)
        for lo in range(0, len(pos), _k.CHUNK_ROWS):  # rows are independent: chunks that fit the cache
            sl = slice(lo, lo + _k.CHUNK_ROWS)
            amp = rows.amplitude(sl)
            power = amp * amp
            if k_ns > 0:
                power = gaussian_filter1d(power, k_ns / native, axis=1, mode="nearest", truncate=4.0)
            noise = np.maximum(_noise_floor(power, fp[sl], native, guard_ns, 10.0, sc), np.finfo(float).tiny)
            out[pos[sl]] = _resample(power / noise[:, None], fp[sl], native, before, after, period_ns)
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
