"""Receiver-level CIR features: what a DW1000 engineer reads off an accumulator dump.

The six shape features of :mod:`uwbml.features.cir_shape` describe the channel
(delays, spreads, energies relative to the noise).  The features here describe
the *receiver* that produced the dump -- its noise, its pulse, where it puts the
first path, how it scales and saturates the accumulator -- so that a two-sample
test between measured and simulated CIRs (:mod:`uwbml.diagnosis.cir_level`) can
point at the simulator effect that is missing (issue 13, item 5).

Every feature is computed from the complex CIR ``h[k] = re[k] + j im[k]`` (tap
``k``, period ``T`` ns), the chip's first-path index ``fp`` (fractional taps,
``fl = floor(fp)``), the preamble symbol count ``N`` (``RXPACC``, from the
``diag`` map; NaN when not reported) and the noise power per tap ``s2`` (median
``|h|^2 / ln 2`` of the taps more than ``guard_ns`` before ``fp``, the same
estimate as the shape features):

==========================  =====================  ==================================================
feature                     unit                   definition
==========================  =====================  ==================================================
``peak_to_noise_db``        dB                     ``10 log10(max|h|^2 / s2)`` over the window
                                                   ``[fl, fl + window_ns)``
``fp_index``                taps                   ``fp``: where the chip put the first path in the
                                                   buffer
``fp_to_peak_db``           dB (<= 0)              ``20 log10(max(|h[fl+1]|, |h[fl+2]|, |h[fl+3]|) /
                                                   max|h|)``: the DW1000's FP_AMPL1..3 taps against
                                                   the peak (DW1000 UM 7.2.18)
``fp_width_ns``             ns                     full width at half maximum of the first local
                                                   maximum of ``|h|`` at or after ``fl + 1``
``pre_fp_db``               dB re ``s2``           ``10 log10(mean |h|^2 / s2)`` over
                                                   ``[fl - 16, fl - 3]``: leakage / pulse sidelobes
                                                   before the leading edge (0 dB: noise only)
``tail_slope_db_per_ns``    dB/ns                  least-squares slope of ``10 log10`` of the mean
                                                   power of ten 8-tap blocks from the peak + 4 taps
                                                   (the diffuse tail's decay; noise included)
``tail_level_db``           dB re ``s2``           ``10 log10(mean |h|^2 / s2)`` over
                                                   ``[fl + 50 ns, fl + window_ns)``: late diffuse level
``noise_lag1_corr``         1                      ``Re sum x[k+1] x*[k] / sum |x[k]|^2`` of the
                                                   de-meaned noise taps ``x``: noise colour (0: white)
``dc_offset_db``            dB re ``s2``           ``10 log10(|mean h|^2 / s2)`` over the noise taps:
                                                   a DC offset accumulated with the preamble
                                                   (white noise of ``M`` taps: about ``-10 log10 M``)
``rxpacc``                  symbols                ``N``
``noise_per_sqrt_rxpacc``   native / sqrt(symbol)  ``sqrt(s2 / 2) / sqrt(N)``: per-quadrature noise
                                                   std over ``sqrt(N)`` (constant if the accumulator
                                                   adds independent noise per symbol)
``peak_per_rxpacc_db``      dB re 1 native/symbol  ``20 log10(max|h| / N)``: amplitude per
                                                   accumulated symbol (the scale of UM 4.7.1's
                                                   ``F / N``)
``saturated_taps``          taps                   number of taps with ``max(|re[k]|, |im[k]|) >=
                                                   saturation_level`` (native units, default 2^14)
==========================  =====================  ==================================================

Native-unit features (the last four) compare like with like only when both
sides report the same device's raw accumulator units; the simulator writes
them in the profile's native scale (``cir_native_scale`` / ``power_formula``).
The default ``saturation_level`` of 2^14 = 16384 is where the DW1000 dumps of
Kolakowski 2018 stop growing (80 % of their rows have their largest component
in 16384..16511, none above 16511): an observation, not a documented register
value; the simulator's own saturation level is fitted separately
(:func:`uwbml.diagnosis.cir_effects.estimate_saturation_level`).  A count
rather than the largest component itself, because that sits in a spike a
fraction of a dB wide whose IQR would make any Wasserstein/IQR comparison
meaningless.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CIR_RECEIVER_FEATURES", "SATURATION_LEVEL", "receiver_features"]

#: receiver-level CIR features (units and definitions in the module docstring)
CIR_RECEIVER_FEATURES: tuple[str, ...] = (
    "peak_to_noise_db",
    "fp_index",
    "fp_to_peak_db",
    "fp_width_ns",
    "pre_fp_db",
    "tail_slope_db_per_ns",
    "tail_level_db",
    "noise_lag1_corr",
    "dc_offset_db",
    "rxpacc",
    "noise_per_sqrt_rxpacc",
    "peak_per_rxpacc_db",
    "saturated_taps",
)

#: default accumulator component level counted as saturated, native units (see above)
SATURATION_LEVEL = 16384.0

#: taps searched after ``fl + 1`` for the first local maximum, and either side of it for
#: the half-maximum crossings (a DW1000 pulse is ~2 taps wide; 16 covers a merged pair)
_FP_SEARCH_TAPS = 16
#: pre-first-path window: ``fl - 16 .. fl - 3`` (the leading edge itself starts ~2 taps
#: before the threshold crossing at 40 dB peak-to-noise)
_PRE_FP_TAPS = (16, 3)
#: diffuse-tail blocks: ten blocks of 8 taps (80 ns) from the peak + 4 taps
_TAIL_BLOCKS, _TAIL_BLOCK_TAPS, _TAIL_START_TAPS = 10, 8, 4
#: the late-tail level starts this long after the first path (ns)
_TAIL_LEVEL_START_NS = 50.0


def _gather(values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``values[i, idx[i, j]]`` with the indices clipped into the row."""
    return np.take_along_axis(values, np.clip(idx, 0, values.shape[1] - 1), axis=1)


def _db(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return 10.0 * np.log10(x)


def _first_path_width(amp: np.ndarray, fl: np.ndarray) -> np.ndarray:
    """FWHM (taps) of the first local maximum of ``amp`` at or after ``fl + 1``."""
    n = len(amp)
    r = np.arange(n)
    s = _FP_SEARCH_TAPS
    seg = _gather(amp, fl[:, None] + 1 + np.arange(s + 1))
    is_max = seg[:, :-1] >= seg[:, 1:]
    j1 = np.where(is_max.any(axis=1), np.argmax(is_max, axis=1), s - 1)
    k1 = fl + 1 + j1
    half = 0.5 * amp[r, np.clip(k1, 0, amp.shape[1] - 1)]
    # left: the last tap under half the maximum in [k1 - s, k1), interpolated up to the crossing
    left = _gather(amp, k1[:, None] - s + np.arange(s))
    below_l = left < half[:, None]
    jl = s - 1 - np.argmax(below_l[:, ::-1], axis=1)
    kl = k1 - s + jl
    a0, a1 = amp[r, np.clip(kl, 0, None)], amp[r, np.clip(kl + 1, 0, amp.shape[1] - 1)]
    # right: the first tap under half the maximum in (k1, k1 + s], interpolated back
    right = _gather(amp, k1[:, None] + 1 + np.arange(s))
    below_r = right < half[:, None]
    kr = k1 + 1 + np.argmax(below_r, axis=1)
    b0, b1 = amp[r, np.clip(kr - 1, 0, amp.shape[1] - 1)], amp[r, np.clip(kr, 0, amp.shape[1] - 1)]
    with np.errstate(divide="ignore", invalid="ignore"):
        tl = kl + np.clip((half - a0) / (a1 - a0), 0.0, 1.0)
        tr = kr - 1 + np.clip((b0 - half) / (b0 - b1), 0.0, 1.0)
    ok = below_l.any(axis=1) & below_r.any(axis=1) & (half > 0)
    return np.where(ok, tr - tl, np.nan)


def receiver_features(
    re: np.ndarray,
    im: np.ndarray,
    period_ns: float,
    fp: np.ndarray,
    rxpacc: np.ndarray,
    *,
    noise_mask: np.ndarray,
    sigma2: np.ndarray,
    window_ns: float = 150.0,
    saturation_level: float = SATURATION_LEVEL,
) -> dict[str, np.ndarray]:
    """The :data:`CIR_RECEIVER_FEATURES` of CIRs sharing one tap count and period.

    Parameters
    ----------
    re, im : ndarray of shape (n, taps)
        Real and imaginary parts in native units (``im`` zeros for a real CIR).
    period_ns : float
        Tap period, ns.
    fp : ndarray of shape (n,)
        First-path index (fractional taps), clipped into the buffer.
    rxpacc : ndarray of shape (n,)
        Preamble symbols accumulated (NaN where not reported).
    noise_mask : ndarray of bool, shape (n, taps)
        The noise taps (more than ``guard_ns`` before the first path).
    sigma2 : ndarray of shape (n,)
        Noise power per tap (NaN where there are too few noise taps).
    window_ns : float
        Length of the signal window after ``floor(fp)``, ns.
    saturation_level : float
        Component level (native units) counted as saturated.

    Returns
    -------
    dict of str -> ndarray of shape (n,)
        One entry per :data:`CIR_RECEIVER_FEATURES`.
    """
    n, taps = re.shape
    k = np.arange(taps)[None, :]
    amp = np.sqrt(re**2 + im**2)
    power = amp**2
    fl = np.floor(fp).astype(np.int64)
    win = (k >= fl[:, None]) & (k < fl[:, None] + max(2, int(np.round(window_ns / period_ns))))
    amp_w = np.where(win, amp, 0.0)
    a_max = amp_w.max(axis=1)
    k_max = np.argmax(amp_w, axis=1)
    out: dict[str, np.ndarray] = {}
    with np.errstate(divide="ignore", invalid="ignore"):
        out["peak_to_noise_db"] = _db(a_max**2 / sigma2)
        out["fp_index"] = np.asarray(fp, dtype=float)
        fp_amp = _gather(amp, fl[:, None] + np.arange(1, 4)).max(axis=1)
        out["fp_to_peak_db"] = 2.0 * _db(fp_amp / a_max)
        out["fp_width_ns"] = _first_path_width(amp, fl) * period_ns
        lo, hi = _PRE_FP_TAPS
        pre = _gather(power, fl[:, None] + np.arange(-lo, -hi + 1))
        out["pre_fp_db"] = _db(pre.mean(axis=1) / sigma2)

        # diffuse tail: block powers from just after the peak, their dB-vs-delay slope
        b, w = _TAIL_BLOCKS, _TAIL_BLOCK_TAPS
        blocks = _gather(power, k_max[:, None] + _TAIL_START_TAPS + np.arange(b * w)).reshape(n, b, w).mean(axis=2)
        y = _db(blocks / sigma2[:, None])
        t = (_TAIL_START_TAPS + w * np.arange(b) + 0.5 * (w - 1)) * period_ns
        tc = t - t.mean()
        out["tail_slope_db_per_ns"] = ((y - y.mean(axis=1, keepdims=True)) * tc).sum(axis=1) / (tc**2).sum()
        late = (k >= fl[:, None] + int(np.round(_TAIL_LEVEL_START_NS / period_ns))) & win
        out["tail_level_db"] = _db(np.where(late, power, 0.0).sum(axis=1) / late.sum(axis=1) / sigma2)

        # noise: DC offset and lag-1 correlation of the de-meaned noise taps
        m = noise_mask.sum(axis=1)
        dc_re = np.where(noise_mask, re, 0.0).sum(axis=1) / m
        dc_im = np.where(noise_mask, im, 0.0).sum(axis=1) / m
        out["dc_offset_db"] = _db((dc_re**2 + dc_im**2) / sigma2)
        xr = np.where(noise_mask, re - dc_re[:, None], 0.0)
        xi = np.where(noise_mask, im - dc_im[:, None], 0.0)
        pair = noise_mask[:, 1:] & noise_mask[:, :-1]  # both taps of the pair are noise taps
        lag1 = np.where(pair, xr[:, 1:] * xr[:, :-1] + xi[:, 1:] * xi[:, :-1], 0.0).sum(axis=1)
        out["noise_lag1_corr"] = lag1 / (xr**2 + xi**2).sum(axis=1)

        # native units: symbols, noise per sqrt(symbol), amplitude per symbol, saturation
        nsym = np.where(rxpacc > 0, rxpacc, np.nan).astype(float)
        out["rxpacc"] = nsym
        out["noise_per_sqrt_rxpacc"] = np.sqrt(sigma2 / 2.0) / np.sqrt(nsym)
        out["peak_per_rxpacc_db"] = 2.0 * _db(a_max / nsym)
        out["saturated_taps"] = (np.maximum(np.abs(re), np.abs(im)) >= saturation_level).sum(axis=1).astype(float)
    bad = ~np.isfinite(sigma2) | (a_max <= 0)
    for key in out:
        if key not in ("fp_index", "rxpacc", "saturated_taps"):  # defined without a noise window
            out[key] = np.where(bad, np.nan, out[key])
    return out
