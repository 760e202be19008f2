"""CIR features compared between measured and simulated CIRs (issue 3 / issue 13, CIR level).

:func:`cir_level_features` reduces every CIR of a data-contract frame -- measured
or simulated, by the same code path -- to six scale-free shape features,
:data:`CIR_LEVEL_FEATURES` (energy over the CIR's own noise floor, significant peak
count, rise time, mean excess delay, RMS delay spread and first-path-to-peak delay),
and thirteen receiver-level features, :data:`~uwbml.features.cir_receiver.CIR_RECEIVER_FEATURES`
(peak-to-noise ratio, first-path position, amplitude and width, pre-first-path
leakage, diffuse-tail slope and level, noise colour and DC offset, preamble symbol
count, noise and amplitude per symbol, largest accumulator component);
:data:`CIR_ALL_FEATURES` is both.  Used by :mod:`uwbml.diagnosis.cir_level`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..errors import InvalidTypeError, InvalidValueError
from .cir import significant_peaks
from .cir_receiver import CIR_RECEIVER_FEATURES, SATURATION_LEVEL, receiver_features

__all__ = ["cir_planes", "CIR_LEVEL_FEATURES", "CIR_RECEIVER_FEATURES", "CIR_ALL_FEATURES", "cir_level_features", "check_cir_frame",
           "diag_values"]

#: the CIR shape features compared between measurement and simulation
CIR_LEVEL_FEATURES: tuple[str, ...] = (
    "energy",
    "peak_count",
    "rise_time_ns",
    "med_ns",
    "rms_delay_spread_ns",
    "fp_to_peak_ns",
)

#: the shape features and the receiver-level features, the set the CIR-level loop compares
CIR_ALL_FEATURES: tuple[str, ...] = CIR_LEVEL_FEATURES + CIR_RECEIVER_FEATURES

_CIR_COLUMNS = ("cir_re", "cir_period_ns", "fp_index")

#: rows per block of the feature computation: bounds the (rows, taps) float64 temporaries
#: (~20 of them) to a few hundred MB for 1016-tap CIRs
_BLOCK_ROWS = 1024


# ---------------------------------------------------------------------------
# features
# ---------------------------------------------------------------------------
def check_cir_frame(frame: pd.DataFrame) -> None:
    if not isinstance(frame, pd.DataFrame):
        raise InvalidTypeError(f"frame must be a pandas DataFrame of data-contract rows; got {type(frame).__name__}")
    missing = [c for c in _CIR_COLUMNS if c not in frame.columns]
    if missing:
        raise InvalidValueError(
            f"frame has no CIRs: column(s) {missing} missing; CIR-level diagnosis needs the data-contract "
            "columns cir_re (and cir_im for complex CIRs), cir_period_ns and fp_index (simulate with "
            "store_cir=True or import a dataset that records CIRs)"
        )
    if len(frame) == 0:
        raise InvalidValueError("frame is empty: CIR-level diagnosis needs at least one row")
    if frame["cir_re"].isna().any():
        bad = int(np.flatnonzero(frame["cir_re"].isna().to_numpy())[0])
        raise InvalidValueError(f"frame column cir_re is null in row {bad} (0-based); drop rows without CIRs first")


def _stack(values: np.ndarray) -> np.ndarray:
    return np.stack([np.asarray(v, dtype=np.float32) for v in values]) if len(values) else np.empty((0, 0), np.float32)


def cir_planes(frame: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """``(re, im)`` as float64 arrays of shape (n, taps) (``im`` zeros for a real CIR)."""
    re = _stack(frame["cir_re"].to_numpy()).astype(np.float64)
    if "cir_im" in frame.columns and frame["cir_im"].notna().all():
        return re, _stack(frame["cir_im"].to_numpy()).astype(np.float64)
    return re, np.zeros_like(re)


def _amplitude(frame: pd.DataFrame) -> np.ndarray:
    """``|cir_re + j cir_im|`` as float64, shape (n, taps) (one tap count per call)."""
    re, im = cir_planes(frame)
    return np.sqrt(re**2 + im**2)


def diag_values(frame: pd.DataFrame, key: str) -> np.ndarray:
    """The ``diag`` map's ``key`` of every row as float64 (NaN where absent).

    Parameters
    ----------
    frame : DataFrame
        Data-contract rows; ``diag`` holds dicts or lists of ``(key, value)``
        pairs (what pyarrow's map type converts to).
    key : str
        Native diagnostic name (e.g. ``"RXPACC"``).

    Raises
    ------
    ValueError
        ``diag`` holds something that is not a string -> number map.
    """
    import pyarrow as pa
    import pyarrow.compute as pc

    from ..io.parquet import diag_arrow

    if "diag" not in frame.columns:
        return np.full(len(frame), np.nan)
    try:
        arr = diag_arrow(frame["diag"])
        if arr is None:
            arr = pa.array(frame["diag"].tolist(), type=pa.map_(pa.string(), pa.float64()))
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError) as exc:
        raise InvalidValueError(f"frame column diag is not a map of diagnostic name -> number: {exc}") from exc
    return pc.map_lookup(arr, pa.scalar(key, pa.string()), "first").to_numpy(zero_copy_only=False).astype(float)


def _prefix_median(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Median of ``values[i, mask[i]]`` per row (NaN for an empty mask), without a loop over
    rows: the masked-out entries sort to the end as +inf."""
    m = mask.sum(axis=1)
    srt = np.sort(np.where(mask, values, np.inf), axis=1)
    r = np.arange(len(values))
    lo, hi = np.maximum((m - 1) // 2, 0), np.maximum(m // 2, 0)
    with np.errstate(invalid="ignore"):
        med = 0.5 * (srt[r, lo] + srt[r, np.minimum(hi, values.shape[1] - 1)])
    return np.where(m > 0, med, np.nan)


def _group_features(re, im, rxpacc, period_ns, fp, *, guard_ns, window_ns, moment_threshold_db, rel_height,
                    min_separation_ns, saturation_level):
    """Features of CIRs sharing one tap count and period (see :func:`cir_level_features`)."""
    amp = np.sqrt(re**2 + im**2)
    n, taps = amp.shape
    k = np.arange(taps)[None, :]
    fp = np.clip(fp, 0.0, taps - 1.0)
    start = np.floor(fp).astype(np.int64)[:, None]
    # noise floor: median power of the taps well before the first path; |h|^2 of complex
    # Gaussian noise is exponential, whose median is sigma^2 ln 2 (robust to the odd
    # wrapped-around late path at the start of a circular accumulator)
    noise_end = start - int(np.ceil(guard_ns / period_ns))
    noise_mask = k < noise_end
    power = amp**2
    sigma2 = _prefix_median(power, noise_mask) / np.log(2.0)
    sigma2 = np.where((noise_mask.sum(axis=1) >= 16) & (sigma2 > 0), sigma2, np.nan)
    p = power / sigma2[:, None]  # power in units of the mean noise power per tap

    stop = start + max(2, int(np.round(window_ns / period_ns)))
    win = (k >= start) & (k < stop)
    tau_ns = (k - fp[:, None]) * period_ns

    out = {}
    # energy: noise-subtracted signal energy in the window over the noise power per tap
    excess = np.where(win, p - 1.0, 0.0).sum(axis=1)
    out["energy"] = 10.0 * np.log10(np.maximum(excess, 1.0))

    # peak count: P3 significant peaks of the windowed magnitude
    amp_w = np.where(win, amp, 0.0)
    out["peak_count"] = significant_peaks(
        amp_w, period_ns, rel_height=rel_height, min_separation_ns=min_separation_ns
    ).sum(axis=1).astype(float)

    # strongest tap in the window and the first-path-to-peak delay
    a_max = amp_w.max(axis=1)
    k_max = np.argmax(amp_w, axis=1)
    out["fp_to_peak_ns"] = (k_max - fp) * period_ns

    # rise time: 10 % -> 90 % of the window maximum.  The 90 % point is the first window tap
    # at or above 0.9 max; the 10 % point is the last crossing of 0.1 max before it, searched
    # back to `guard_ns` before the first path (the chip's first path is a threshold
    # crossing, which can sit after the 10 % level of a strong pulse)
    rows = np.arange(n)
    lo = start - int(np.ceil(guard_ns / period_ns))
    hi_mask = win & (amp >= 0.9 * a_max[:, None])
    k90 = np.argmax(hi_mask, axis=1)
    below = (amp < 0.1 * a_max[:, None]) & (k >= lo) & (k < k90[:, None])
    has_below = below.any(axis=1)
    k10 = np.where(has_below, taps - 1 - np.argmax(below[:, ::-1], axis=1), np.maximum(lo[:, 0], 0))
    a10, a10n = amp[rows, k10], amp[rows, np.minimum(k10 + 1, taps - 1)]
    with np.errstate(invalid="ignore", divide="ignore"):
        frac10 = np.where(has_below & (a10n > a10), (0.1 * a_max - a10) / (a10n - a10), 0.0)
        a90p, a90 = amp[rows, np.maximum(k90 - 1, 0)], amp[rows, k90]
        frac90 = np.where((k90 > 0) & (a90 > a90p) & (a90p < 0.9 * a_max), (0.9 * a_max - a90p) / (a90 - a90p), 1.0)
    t10 = k10 + np.clip(frac10, 0.0, 1.0)
    t90 = k90 - 1 + np.clip(frac90, 0.0, 1.0)
    out["rise_time_ns"] = np.maximum(t90 - t10, 0.0) * period_ns

    # MED / RMS delay spread of the taps at least `moment_threshold_db` above the noise
    # (noise subtracted), delays from the first path (P3 sec. 5.3 moments)
    thr = 10.0 ** (moment_threshold_db / 10.0)
    pw = np.where(win & (p >= thr), p - 1.0, 0.0)
    e = pw.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        med = (pw * tau_ns).sum(axis=1) / e
        rms = np.sqrt((pw * (tau_ns - med[:, None]) ** 2).sum(axis=1) / e)
    out["med_ns"] = np.where(e > 0, med, np.nan)
    out["rms_delay_spread_ns"] = np.where(e > 0, rms, np.nan)

    bad = ~np.isfinite(sigma2) | (a_max <= 0)
    for key in out:
        out[key] = np.where(bad, np.nan, out[key])
    out.update(receiver_features(re, im, period_ns, fp, rxpacc, noise_mask=noise_mask, sigma2=sigma2,
                                 window_ns=window_ns, saturation_level=saturation_level))
    return out


def cir_level_features(
    frame: pd.DataFrame,
    *,
    guard_ns: float = 20.0,
    window_ns: float = 150.0,
    moment_threshold_db: float = 10.0,
    rel_height: float = 0.25,
    min_separation_ns: float = 2.0,
    rxpacc_key: str = "RXPACC",
    saturation_level: float = SATURATION_LEVEL,
) -> pd.DataFrame:
    """CIR shape and receiver features per data-contract row (:data:`CIR_ALL_FEATURES`).

    The six shape features (:data:`CIR_LEVEL_FEATURES`) are scale-free -- each
    a delay or a power relative to the CIR's own noise floor -- so raw
    accumulator integers and simulator units compare directly:

    * noise floor ``sigma^2``: median of ``|h|^2`` over the taps more than
      ``guard_ns`` before ``fp_index``, divided by ``ln 2`` (median of an
      exponential variable); rows with fewer than 16 such taps get NaN;
    * window: taps ``floor(fp_index)`` to ``floor(fp_index) + window_ns``;
    * ``energy``: ``10 log10(sum(|h|^2 / sigma^2 - 1))`` over the window, dB
      re the noise power of one tap (noise-subtracted, floored at 0 dB);
    * ``peak_count``: significant peaks (P3 rule: local maxima above
      ``rel_height`` of the window maximum, ``min_separation_ns`` apart) in the
      window;
    * ``rise_time_ns``: 10 % to 90 % rise of ``|h|`` towards the window
      maximum: from the last up-crossing of 10 % (searched back to
      ``guard_ns`` before the first path) to the first tap at 90 %, linearly
      interpolated between taps;
    * ``med_ns``, ``rms_delay_spread_ns``: mean excess delay and RMS delay
      spread of the noise-subtracted power of the window taps at least
      ``moment_threshold_db`` above the noise floor, delays from ``fp_index``;
    * ``fp_to_peak_ns``: ``(argmax |h| in the window - fp_index) * period``.

    Parameters
    ----------
    frame : DataFrame
        Data-contract rows with ``cir_re`` (and ``cir_im``), ``cir_period_ns``
        and ``fp_index``; several tap counts / periods are handled group-wise.
    guard_ns, window_ns, moment_threshold_db, rel_height, min_separation_ns : float
        See above.
    rxpacc_key : str
        ``diag`` key of the preamble symbol count (the DW1000's ``RXPACC``);
        the per-symbol features are NaN where it is absent.
    saturation_level : float
        Accumulator component level (native units) counted by ``saturated_taps``.

    Returns
    -------
    DataFrame of shape (n, 19 [+ 2])
        :data:`CIR_ALL_FEATURES` (the receiver features are defined in
        :mod:`uwbml.features.cir_receiver`), plus ``condition`` and ``session``
        copied from ``frame`` when present; same index as ``frame``.

    Raises
    ------
    ValueError
        The frame has no CIR columns or a null CIR.
    """
    check_cir_frame(frame)
    taps = frame["cir_re"].map(len).to_numpy()
    period = np.round(frame["cir_period_ns"].to_numpy(dtype=float), 6)
    fp = frame["fp_index"].to_numpy(dtype=float)
    rxpacc = diag_values(frame, rxpacc_key)
    res = {k: np.full(len(frame), np.nan) for k in CIR_ALL_FEATURES}
    keys = pd.DataFrame({"t": taps, "p": period})
    for (_, per), pos in keys.groupby(["t", "p"]).indices.items():  # a few groups, not rows
        for a in range(0, len(pos), _BLOCK_ROWS):
            blk = pos[a : a + _BLOCK_ROWS]
            re, im = cir_planes(frame.iloc[blk])
            g = _group_features(
                re, im, rxpacc[blk], float(per), fp[blk], guard_ns=guard_ns, window_ns=window_ns,
                moment_threshold_db=moment_threshold_db, rel_height=rel_height, min_separation_ns=min_separation_ns,
                saturation_level=saturation_level,
            )
            for key, v in g.items():
                res[key][blk] = v
    out = pd.DataFrame(res, index=frame.index)
    for col in ("condition", "session"):
        if col in frame.columns:
            out[col] = frame[col].to_numpy()
    return out
