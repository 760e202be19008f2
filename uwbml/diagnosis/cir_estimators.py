"""Estimators of the CIR-level loop's simulator effects from measured CIRs alone.

Where an accumulator dump shows a quantity directly, the effect behind it is
estimated from the measured rows of the fit sessions without simulating
(:mod:`uwbml.diagnosis.cir_effects` wraps these as the loop's candidates):

* :func:`estimate_pulse_template` -- the chip's pulse (equivalent-time average of
  first paths aligned at sub-tap resolution);
* :func:`estimate_first_path_quantiles` -- where the first path lands in the buffer;
* :func:`estimate_saturation_level`, :func:`estimate_symbols_available` -- the
  accumulator's stop level and the symbols the preamble offers (Kaplan-Meier,
  saturated rows censored);
* :func:`estimate_noise_model` -- thermal noise against RXPACC, self-noise and a
  peak-proportional floor;
* :func:`estimate_dc_offset`, :func:`estimate_noise_filter` -- the DC offset per
  symbol and the noise colours;
* :func:`median_delay_profile` -- the typical power-delay profile in absolute units;
* :func:`estimate_centre_frequency` -- the RF channel from the recorded channel number.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from ..devices import DeviceProfile, get_device
from ..errors import InvalidValueError
from ..features.cir_shape import check_cir_frame, diag_values
from .cir_setup import CirSetup, sim_conditions

__all__ = ["setup_device",
    "CHANNEL_CENTRE_HZ",
    "estimate_pulse_template",
    "estimate_first_path_quantiles",
    "estimate_symbols_available",
    "estimate_saturation_level",
    "estimate_noise_model",
    "estimate_dc_offset",
    "estimate_noise_filter",
    "coloured_share",
    "estimate_centre_frequency",
    "median_delay_profile",
    "pulse_energy_ns",
]

#: DW1000 channel number -> centre frequency, Hz (DW1000 UM Table 59; the same in
#: ``../shared/reference/dw1000_diagnostics.yaml``, ``channels``)
CHANNEL_CENTRE_HZ: Mapping[int, float] = {1: 3494.4e6, 2: 3993.6e6, 3: 4492.8e6, 4: 3993.6e6, 5: 6489.6e6, 7: 6489.6e6}

#: taps more than this before the first path are noise (the features' ``guard_ns``)
_GUARD_NS = 20.0
#: quantiles stored for an empirical distribution (every 5 %)
_N_QUANTILES = 21


# ---------------------------------------------------------------------------
# measured CIRs as arrays
# ---------------------------------------------------------------------------
def _planes(frame: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    from ..features.cir_shape import cir_planes as planes

    return planes(frame)


def _noise_taps(frame: pd.DataFrame, re: np.ndarray) -> np.ndarray:
    """Mask of the noise taps (more than ``_GUARD_NS`` before the first path), shape (n, taps)."""
    period = frame["cir_period_ns"].to_numpy(dtype=float)
    fp = frame["fp_index"].to_numpy(dtype=float)
    end = np.floor(fp) - np.ceil(_GUARD_NS / period)
    return np.arange(re.shape[1])[None, :] < end[:, None]


def _noise_stats(frame: pd.DataFrame):
    """Per row: DC (complex mean of the noise taps), de-meaned per-quadrature noise std,
    number of noise taps, and the de-meaned noise taps (zeros outside the mask)."""
    re, im = _planes(frame)
    mask = _noise_taps(frame, re)
    m = mask.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        dc = (np.where(mask, re, 0.0).sum(axis=1) + 1j * np.where(mask, im, 0.0).sum(axis=1)) / m
        x = np.where(mask, (re + 1j * im) - dc[:, None], 0.0)
        sd = np.sqrt((np.abs(x) ** 2).sum(axis=1) / (2.0 * m))
    return dc, sd, m, x, mask


def _rxpacc(frame: pd.DataFrame) -> np.ndarray:
    n = diag_values(frame, "RXPACC")
    if not np.isfinite(n).any():
        raise InvalidValueError("the measured rows report no RXPACC (diag key 'RXPACC'): the accumulator effects need it")
    return n


def _max_component(frame: pd.DataFrame) -> np.ndarray:
    re, im = _planes(frame)
    return np.maximum(np.abs(re), np.abs(im)).max(axis=1)


def _quantiles(x: np.ndarray) -> list[float]:
    x = x[np.isfinite(x)]
    return [float(v) for v in np.quantile(x, np.linspace(0.0, 1.0, _N_QUANTILES))]


def setup_device(setup: CirSetup, frame: pd.DataFrame) -> DeviceProfile:
    """The setup's device, else the profile of the rows' first ``device`` (``dw1000`` without the column)."""
    if setup.device is not None:
        return setup.device
    return get_device(str(frame["device"].iloc[0]) if "device" in frame.columns else "dw1000")


# ---------------------------------------------------------------------------
# data-driven estimators
# ---------------------------------------------------------------------------
def _equivalent_time_average(vals, offs, delta, gain, oversample: int, half_span_taps: int) -> np.ndarray:
    """Average of ``vals / gain`` (rows, taps at ``offs``) placed at times ``offs - delta`` (taps)
    on a grid of ``1 / oversample`` taps over ``+-half_span_taps``; empty bins interpolated."""
    t = offs[None, :] - delta[:, None]
    b = np.round(t * oversample).astype(np.int64).ravel()
    keep = np.abs(b) <= half_span_taps * oversample
    b = b[keep] + half_span_taps * oversample
    nb = 2 * half_span_taps * oversample + 1
    v = (vals / gain[:, None]).ravel()[keep]
    cnt = np.bincount(b, minlength=nb)
    mean = np.bincount(b, weights=v.real, minlength=nb) + 1j * np.bincount(b, weights=v.imag, minlength=nb)
    grid = np.arange(nb)
    full = cnt > 0
    mean = np.where(full, mean / np.maximum(cnt, 1), 0.0)
    return np.interp(grid, grid[full], mean[full].real) + 1j * np.interp(grid, grid[full], mean[full].imag)


def estimate_pulse_template(
    frame: pd.DataFrame,
    *,
    setup: CirSetup | None = None,
    conditions: Sequence[str] = ("los",),
    half_span_taps: int = 8,
    oversample: int = 8,
    min_peak_to_noise_db: float = 25.0,
    min_rows: int = 20,
    refine: int = 2,
) -> dict[str, Any]:
    """The chip's pulse as seen in measured CIRs whose first path is their strongest.

    Equivalent-time sampling: in every selected row (condition in
    ``conditions`` -- mapped through ``setup.condition_map`` -- first local
    maximum at or after ``floor(fp_index) + 1`` is the CIR's maximum, at least
    ``min_peak_to_noise_db`` above the noise) the first-path peak is located
    to a fraction of a tap by a parabola through the log magnitudes of its
    three taps, the CIR is rotated so that the peak tap is real and positive
    and divided by its magnitude, and its taps within ``half_span_taps + 1``
    of the peak are placed at their times from the fitted peak.  Since the
    sub-tap offset is uniform over rows, the samples cover the pulse densely;
    they are averaged on a grid of ``1 / oversample`` taps (empty bins
    interpolated), which keeps the pulse and averages out the noise, the DC
    offset and the multipath (random phase against the first path across
    geometries).  ``refine`` times, every row is then re-aligned on that
    template (the sub-tap shift and complex gain of the least-squares fit of
    the template to its taps: the parabola is exact for a Gaussian peak only)
    and the average taken again.  The result is normalised to magnitude 1 and
    phase 0 at its centre and tapered to zero over the outer quarter
    (half-cosine).

    Parameters
    ----------
    frame : DataFrame
        Measured data-contract rows with CIRs.
    setup : CirSetup, optional
        For the condition map (default :class:`CirSetup`).
    conditions : sequence of str
        Simulator conditions whose rows are used.
    half_span_taps : int
        Half length of the template, taps.
    oversample : int
        Grid points per tap.
    min_peak_to_noise_db : float
    min_rows : int
        Fewer usable rows raise.

    Returns
    -------
    dict
        ``{"device.pulse_template": {step_ns, re, im, source}}`` (override keys).

    Raises
    ------
    ValueError
        Fewer than ``min_rows`` usable rows.
    """
    check_cir_frame(frame)
    setup = setup or CirSetup()
    sim_cond = np.array([setup.condition_map.get(c, c) for c in sim_conditions(frame)])
    sub = frame[np.isin(sim_cond, list(conditions))]
    if len(sub) < min_rows:
        raise InvalidValueError(f"estimate_pulse_template: {len(sub)} rows of condition(s) {list(conditions)}; need {min_rows}")
    re, im = _planes(sub)
    h = re + 1j * im
    amp = np.abs(h)
    n, taps = amp.shape
    r = np.arange(n)
    period = float(np.median(sub["cir_period_ns"].to_numpy(dtype=float)))
    fl = np.floor(sub["fp_index"].to_numpy(dtype=float)).astype(np.int64)
    # the first path's peak: the strongest tap within 8 of the leading edge (a sidelobe of the
    # pulse before its peak may be a local maximum of its own)
    seg_idx = np.clip(fl[:, None] + np.arange(9), 1, taps - 2)
    k1 = seg_idx[r, np.argmax(np.take_along_axis(amp, seg_idx, axis=1), axis=1)]
    _, sd, _, _, _ = _noise_stats(sub)
    with np.errstate(divide="ignore", invalid="ignore"):
        pnr = 20.0 * np.log10(amp[r, k1] / (np.sqrt(2.0) * sd))
        window = (np.arange(taps)[None, :] >= fl[:, None]) & (np.arange(taps)[None, :] < fl[:, None] + 150)
        strongest = amp[r, k1] >= np.where(window, amp, 0.0).max(axis=1)
        l0, lm, lp = np.log(amp[r, k1]), np.log(amp[r, k1 - 1]), np.log(amp[r, k1 + 1])
        curv = lm - 2.0 * l0 + lp
        delta = np.clip(np.where(curv < 0, 0.5 * (lm - lp) / curv, 0.0), -0.5, 0.5)
    use = strongest & (pnr >= min_peak_to_noise_db) & np.isfinite(delta)
    if use.sum() < min_rows:
        raise InvalidValueError(
            f"estimate_pulse_template: {int(use.sum())} rows have a first path that is their strongest and "
            f">= {min_peak_to_noise_db} dB above the noise; need {min_rows}"
        )
    h, k1, delta = h[use], k1[use], delta[use]
    s = half_span_taps + 1
    offs = np.arange(-s, s + 1)
    vals = np.take_along_axis(h, np.clip(k1[:, None] + offs, 0, taps - 1), axis=1)
    r = np.arange(len(h))
    # first pass: divide by the peak the parabola puts between the taps (not by the peak tap,
    # which would flatten the top: every row's peak tap would read 1 wherever it sits), with
    # the phase of the complex samples interpolated (quadratically) to the same point
    hm, h0, hp = (h[r, k1 + j] for j in (-1, 0, 1))
    lm, l0, lp = np.log(np.abs(hm)), np.log(np.abs(h0)), np.log(np.abs(hp))
    curv, slope = lm - 2.0 * l0 + lp, 0.5 * (lp - lm)
    peak = np.exp(l0 - np.where(curv < 0, slope**2 / (2.0 * curv), 0.0))
    at = h0 + 0.5 * delta * (hp - hm) + 0.5 * delta**2 * (hp - 2.0 * h0 + hm)
    gain = peak * at / np.abs(at)
    nb = 2 * half_span_taps * oversample + 1
    grid_t = (np.arange(nb) - nb // 2) / oversample  # taps from the peak
    mean = _equivalent_time_average(vals, offs, delta, gain, oversample, half_span_taps)
    # refinement: the parabola through three log magnitudes is exact for a Gaussian peak only;
    # re-align every row on the current template (least squares over a grid of sub-tap shifts,
    # with a complex gain per row and shift) and average again
    shifts = np.linspace(-0.6, 0.6, 49)
    for _ in range(refine):
        tmpl = np.interp(offs[None, :] - shifts[:, None], grid_t, mean.real, left=0.0, right=0.0) + 1j * np.interp(
            offs[None, :] - shifts[:, None], grid_t, mean.imag, left=0.0, right=0.0)  # (shifts, taps)
        cross = vals @ np.conj(tmpl).T  # (rows, shifts): <h, p>
        norm = (np.abs(tmpl) ** 2).sum(axis=1)
        best = np.argmax(np.abs(cross) ** 2 / norm[None, :], axis=1)
        delta = shifts[best]  # the peak, in taps from k1, as the current template places it
        gain = cross[r, best] / norm[best]  # h ~ gain * template: the row's amplitude and phase
        mean = _equivalent_time_average(vals, offs, delta, gain, oversample, half_span_taps)
    c = nb // 2
    mean = mean * np.exp(-1j * np.angle(mean[c])) / np.abs(mean[c])
    # taper the outer quarter so that the truncated pulse ends at zero
    u = np.abs(np.arange(nb) - c) / c
    mean = mean * np.where(u <= 0.75, 1.0, 0.5 * (1.0 + np.cos(np.pi * (u - 0.75) / 0.25)))
    return {"device.pulse_template": {
        "step_ns": period / oversample,
        "re": [float(x) for x in mean.real],
        "im": [float(x) for x in mean.imag],
        "source": f"estimate_pulse_template: {int(use.sum())} measured rows of {sorted(set(conditions))}",
    }}


def estimate_first_path_quantiles(
    frame: pd.DataFrame, *, setup: CirSetup | None = None, conditions: Sequence[str] = ("los",)
) -> dict[str, Any]:
    """Where the chip puts the first path in its buffer: quantiles of the measured LOS
    ``fp_index`` plus the simulated device's crossing lead (``fp_index`` is the leading
    edge, :func:`uwbml.sim.cir.crossing_lead_taps` before the path itself).

    Returns
    -------
    dict
        ``{"device.toa.first_path_index_quantiles": [21 values]}``.
    """
    from ..sim.cir import crossing_lead_taps

    setup = setup or CirSetup()
    sim_cond = np.array([setup.condition_map.get(c, c) for c in sim_conditions(frame)])
    fp = frame["fp_index"].to_numpy(dtype=float)[np.isin(sim_cond, list(conditions))]
    if fp.size < 10:
        raise InvalidValueError(f"estimate_first_path_quantiles: {fp.size} rows of condition(s) {list(conditions)}; need 10")
    dev = setup_device(setup, frame)
    q = np.asarray(_quantiles(fp)) + crossing_lead_taps(dev)
    return {"device.toa.first_path_index_quantiles": [float(x) for x in np.clip(q, 0.0, dev.cir_taps - 5.0)]}


def estimate_saturation_level(frame: pd.DataFrame, *, min_share: float = 0.1, width: float = 0.01) -> float | None:
    """The accumulator level at which accumulation stops, native units, or None.

    A chip that stops accumulating when its largest component reaches a level
    ``L`` reports largest components in ``[L, L + one symbol)``: a spike in their
    distribution.  The spike is taken around the 90th percentile ``m90`` of the
    rows' largest components: the rows within ``width`` (relative) below
    ``m90`` or above it; if they are at least ``min_share`` of the rows, ``L`` is
    their minimum, else there is no saturation (None).
    """
    m = _max_component(frame)
    m90 = float(np.percentile(m, 90))
    spike = (m >= m90 * (1.0 - width)) & (m <= m90 * (1.0 + width))
    if spike.mean() < min_share:
        return None
    return float(m[spike].min())


def estimate_symbols_available(frame: pd.DataFrame, *, saturation_level: float | None) -> list[float]:
    """Quantiles of the symbols the preamble offers, from RXPACC with saturation as censoring.

    A row that did not saturate (largest component under ``saturation_level``)
    shows the symbols offered; one that saturated only that more were offered
    than it used.  Keeping the unsaturated rows alone would bias the estimate
    low (a longer preamble makes a row more likely to saturate), so the
    distribution is the Kaplan-Meier estimate with the saturated rows as
    right-censored (E. L. Kaplan and P. Meier, J. Am. Stat. Assoc. 53:457,
    1958).  Quantiles beyond the last uncensored value (a censored upper tail)
    are that value.  All rows are uncensored when ``saturation_level`` is None.
    """
    n = _rxpacc(frame)
    ok = np.isfinite(n)
    event = np.ones(len(n), bool) if saturation_level is None else _max_component(frame) < saturation_level
    x, e = n[ok], event[ok]
    if e.sum() < 5:  # (nearly) every row saturated: the longest accumulations bound it from below
        return _quantiles(x[x >= np.percentile(x, 90)])
    order = np.lexsort((~e, x))  # at ties, events before censorings (censored rows still at risk)
    xs, es = x[order], e[order]
    at_risk = len(xs) - np.arange(len(xs))
    cdf = 1.0 - np.cumprod(np.where(es, 1.0 - 1.0 / at_risk, 1.0))
    xe, fe = xs[es], cdf[es]
    probs = np.linspace(0.0, 1.0, _N_QUANTILES)
    idx = np.searchsorted(fe, probs - 1e-12, side="left")
    return [float(v) for v in xe[np.minimum(idx, len(xe) - 1)]]


def _noise_rows(frame: pd.DataFrame) -> dict[str, np.ndarray]:
    """Per row: RXPACC ``n``, peak magnitude ``pk``, de-meaned noise std per quadrature ``sd``
    and noise-tap count ``m`` (rows usable for a noise fit in ``ok``)."""
    n = _rxpacc(frame)
    _, sd, m, _, _ = _noise_stats(frame)
    re, im = _planes(frame)
    pk = np.sqrt(re**2 + im**2).max(axis=1)
    ok = np.isfinite(n) & (n > 0) & np.isfinite(sd) & (sd > 0) & (m >= 16)
    if ok.sum() < 10:
        raise InvalidValueError(f"the noise fit needs 10 rows with RXPACC and a noise window; {int(ok.sum())} have both")
    return {"n": n, "pk": pk, "sd": sd, "m": m, "ok": ok}


def estimate_noise_model(frame: pd.DataFrame, *, ref_symbols: float | None = None) -> dict[str, Any]:
    """Native noise against RXPACC and the peak: ``sd^2 = a N + e pk^2 / N + c pk^2``.

    Three physical parts of the noise in an accumulator dump (per quadrature,
    de-meaned, taps more than 20 ns before the first path), over ``N``
    accumulated symbols and the dump's peak ``pk``:

    * thermal noise, independent over the symbols: variance ``a N`` (std
      exponent 0.5, not fitted) -- ``noise_std`` at ``noise_ref_symbols``;
    * self-noise, a per-symbol interference proportional to the per-symbol peak
      ``pk / N`` that adds up incoherently: variance ``e pk^2 / N`` --
      ``self_noise_db = 10 log10 e``;
    * a floor proportional to the peak itself (AGC and coarse quantisation):
      variance ``c pk^2`` -- the link budget's ``cir_dynamic_range_db =
      -10 log10(2 c)``.

    ``a, e, c >= 0`` are non-negative least squares on the relative residuals
    (each row's equation divided by its ``sd^2``); a part fitted as 0 is off.
    The std of the log residuals, less the sampling scatter of a std from
    ``M`` complex taps (``1 / (4 M)`` in log variance), is the row-to-row
    spread.

    Returns
    -------
    dict
        ``accumulator``: ``noise_std`` (native), ``noise_ref_symbols`` (the
        median RXPACC unless given), ``noise_rxpacc_exponent`` (0.5),
        ``noise_spread_db``, ``self_noise_db`` (or None);
        ``cir_dynamic_range_db``: dB, or None without a floor.
    """
    from scipy.optimize import nnls

    r = _noise_rows(frame)
    ok = r["ok"]
    n, pk, sd, m = r["n"][ok], r["pk"][ok], r["sd"][ok], r["m"][ok]
    terms = np.c_[n, pk**2 / n, pk**2]
    (a, e, c), _ = nnls(terms / sd[:, None] ** 2, np.ones(len(sd)))
    model = terms @ np.array([a, e, c])
    resid = np.log(sd) - 0.5 * np.log(model)
    spread = np.sqrt(max(np.var(resid) - np.mean(1.0 / (4.0 * m)), 0.0))
    nref = float(np.median(n)) if ref_symbols is None else float(ref_symbols)
    acc = {"noise_std": float(np.sqrt(max(a, 1e-12) * nref)), "noise_ref_symbols": nref,
           "noise_rxpacc_exponent": 0.5, "noise_spread_db": float(20.0 / np.log(10.0) * spread),
           "self_noise_db": float(10.0 * np.log10(e)) if e > 0 else None}
    return {"accumulator": acc, "cir_dynamic_range_db": float(-10.0 * np.log10(2.0 * c)) if c > 0 else None}


def estimate_dc_offset(frame: pd.DataFrame) -> dict[str, Any]:
    """DC offset per accumulated symbol: the median of each row's noise-tap mean over its
    RXPACC (re, im), and the robust row-to-row std (1.4826 MAD, mean of re and im) less
    the sampling scatter of a mean of ``M`` noise taps (``sd / sqrt(M)`` over ``N``)."""
    n = _rxpacc(frame)
    dc, sd, m, _, _ = _noise_stats(frame)
    ok = np.isfinite(n) & (n > 0) & np.isfinite(dc) & (m >= 16)
    if ok.sum() < 10:
        raise InvalidValueError(f"estimate_dc_offset: {int(ok.sum())} rows with RXPACC and a noise window; need 10")
    d = dc[ok] / n[ok]
    med = complex(np.median(d.real), np.median(d.imag))
    mad = 0.5 * (np.median(np.abs(d.real - med.real)) + np.median(np.abs(d.imag - med.imag))) * 1.4826
    sampling = np.mean((sd[ok] / np.sqrt(m[ok]) / n[ok]) ** 2)
    return {"dc_per_symbol": [float(med.real), float(med.imag)],
            "dc_spread_per_symbol": float(np.sqrt(max(mad**2 - sampling, 0.0)))}


def _zero_phase_fir(r: np.ndarray, lags: int) -> np.ndarray:
    """``2 lags + 1`` taps of the zero-phase filter ``IFFT(sqrt(max(S, 0)))`` whose output
    has the autocorrelation ``r[0..lags]`` (``r[-k] = r[k]*``): ``S`` is its spectrum."""
    nfft = 256
    acf = np.zeros(nfft, dtype=np.complex128)
    acf[: lags + 1] = r
    acf[nfft - lags :] = np.conj(r[1:][::-1])
    h = np.fft.ifft(np.sqrt(np.maximum(np.fft.fft(acf).real, 0.0)))
    return np.r_[h[nfft - lags :], h[: lags + 1]]


def estimate_noise_filter(
    frame: pd.DataFrame, *, lags: int = 4, shares: tuple[np.ndarray, np.ndarray] | None = None
) -> dict[str, list[float]]:
    """Colouring FIRs whose output has the measured noise autocorrelation.

    Each row's complex autocorrelation ``r[k] = sum x[t + k] x*[t] / sum |x[t]|^2``
    of its de-meaned noise taps (``k = 1 .. lags``, pairs of noise taps only)
    is ``s_t r_t[k] + s_s r_s[k]``: the shares ``shares = (s_t, s_s)`` of the
    row's noise power that are thermal and self-noise (:func:`coloured_share`
    for :func:`estimate_noise_model`'s parts; the peak-proportional floor is
    white) times the colour of each.  ``r_t`` and ``r_s`` are least squares
    over the rows (``r_t`` alone, every row all thermal, when ``shares`` is
    None or the self-noise share does not vary).  Each colour's spectrum
    ``S(f) = sum_k r[k] exp(-j 2 pi f k)`` (``r[0] = 1``) gives the zero-phase
    filter ``IFFT(sqrt(max(S, 0)))``, truncated to ``2 lags + 1`` taps (the
    simulator normalises it to unit power gain).

    Returns
    -------
    dict
        ``noise_filter_re`` / ``_im`` and, with a self-noise share,
        ``self_noise_filter_re`` / ``_im``.
    """
    _, _, _, x, mask = _noise_stats(frame)
    n = len(x)
    s_t, s_s = (np.ones(n), np.zeros(n)) if shares is None else (np.asarray(v, float) for v in shares)
    ok = np.isfinite(s_t) & np.isfinite(s_s) & (mask.sum(axis=1) >= 16)
    if ok.sum() < 10:
        raise InvalidValueError(f"estimate_noise_filter: {int(ok.sum())} rows with a noise window; need 10")
    x, mask, s_t, s_s = x[ok], mask[ok], s_t[ok], s_s[ok]
    design = np.c_[s_t, s_s]
    two = np.ptp(s_s) > 0.05 and np.linalg.matrix_rank(design) == 2
    p0 = (np.abs(x) ** 2).sum(axis=1)
    r_t = np.ones(lags + 1, dtype=np.complex128)
    r_s = np.ones(lags + 1, dtype=np.complex128)
    for k in range(1, lags + 1):  # a few lags: each a vectorised sum over every row and tap
        pair = mask[:, k:] & mask[:, : mask.shape[1] - k]
        rk = np.where(pair, x[:, k:] * np.conj(x[:, : x.shape[1] - k]), 0.0).sum(axis=1) / p0
        if two:
            c = np.linalg.lstsq(design, rk, rcond=None)[0]
            r_t[k], r_s[k] = c[0], c[1]
        else:
            r_t[k] = (s_t * rk).sum() / (s_t**2).sum()
    out = {}
    for name, r in (("noise_filter", r_t), ("self_noise_filter", r_s)) if two else (("noise_filter", r_t),):
        taps = _zero_phase_fir(r, lags)
        out[f"{name}_re"] = [float(v) for v in taps.real]
        out[f"{name}_im"] = [float(v) for v in taps.imag]
    return out


def coloured_share(frame: pd.DataFrame, setup: CirSetup, device_id: str | None) -> tuple[np.ndarray, np.ndarray] | None:
    """Per measured row, the shares of the noise power that are thermal and self-noise under
    the setup's accumulator noise model and CIR noise floor (None: no accumulator noise model)."""
    acc = setup.get("device.accumulator", device_id)
    if acc is None or acc.noise_std is None:
        return None
    r = _noise_rows(frame)
    thermal = acc.noise_std**2 * (r["n"] / acc.noise_ref_symbols) ** (2 * acc.noise_rxpacc_exponent)
    dr = setup.get("device.link.cir_dynamic_range_db", device_id)
    floor = 0.0 if dr is None else r["pk"] ** 2 * 10.0 ** (-dr / 10.0) / 2.0
    self_noise = 0.0 if acc.self_noise_db is None else 10.0 ** (acc.self_noise_db / 10.0) * r["pk"] ** 2 / r["n"]
    total = thermal + floor + self_noise
    return thermal / total, self_noise / total


def pulse_energy_ns(dev: DeviceProfile) -> float:
    """``integral |p(t)|^2 dt`` (ns) of the device pulse (peak 1): the tap power a dense field of
    unit power density per ns produces."""
    if dev.pulse_template is not None:
        tpl = dev.pulse_template
        t = np.arange(-tpl.half_span_ns, tpl.half_span_ns + 1e-9, tpl.step_ns / 4.0)
        return float(np.sum(np.abs(tpl.values(t)) ** 2) * tpl.step_ns / 4.0)
    return float(dev.pulse_sigma_s * 1e9 * np.sqrt(np.pi))  # Gaussian envelope exp(-t^2 / 2 s^2)


def median_delay_profile(
    frame: pd.DataFrame, dev: DeviceProfile, *, gain_db: float, max_delay_ns: float = 150.0, block_taps: int = 10,
    row_scale: np.ndarray | None = None,
):
    """Typical noise-subtracted tap power after the first path, as a power gain re the
    transmitted power (each row times ``row_scale``, shape (len(frame),), where given).

    Each row's taps ``k`` after ``floor(fp_index)`` give ``(|h_k - dc|^2 - 2 sd^2) /
    (N 10^((A + gain_db) / 20))^2 / P_tx`` (UM 4.7.1's scale, ``dc`` and ``sd`` from
    the noise taps, ``N`` = RXPACC); they are averaged over blocks of
    ``block_taps`` taps and the median over the rows is taken per block (the
    median, because a few links with a strong late cluster dominate a mean).

    Returns
    -------
    tau_ns : ndarray
        Delay of each block's centre after the first path (ns).
    gain : ndarray
        Median block power gain per tap.
    """
    from ..sim.cir import tx_power_mw

    pf = dev.power_formula
    if pf is None:
        raise InvalidValueError(f"device {dev.id!r} has no power_formula: the tap powers have no absolute scale")
    n = _rxpacc(frame)
    dc, sd, _, _, _ = _noise_stats(frame)
    re, im = _planes(frame)
    period = float(np.median(frame["cir_period_ns"].to_numpy(dtype=float)))
    k = int(np.round(max_delay_ns / period))
    if len(frame) == 0:
        raise InvalidValueError("median_delay_profile: no rows")
    fl = np.floor(frame["fp_index"].to_numpy(dtype=float)).astype(np.int64)
    idx = np.clip(fl[:, None] + np.arange(k), 0, re.shape[1] - 1)
    h = np.take_along_axis(re, idx, axis=1) + 1j * np.take_along_axis(im, idx, axis=1) - dc[:, None]
    scale = (n * 10.0 ** ((pf.a_db + gain_db) / 20.0)) ** 2 * tx_power_mw(dev)
    p = (np.abs(h) ** 2 - 2.0 * sd[:, None] ** 2) / scale[:, None]
    if row_scale is not None:
        p = p * np.asarray(row_scale, dtype=float)[:, None]
    p = p[np.isfinite(p).all(axis=1)]
    nb = k // block_taps
    blocks = p[:, : nb * block_taps].reshape(len(p), nb, block_taps).mean(axis=2)
    return (np.arange(nb) + 0.5) * block_taps * period, np.median(blocks, axis=0)


def estimate_centre_frequency(frame: pd.DataFrame) -> float | None:
    """Centre frequency of the recorded channel (``diag`` key ``Chan``, DW1000 UM Table 59)."""
    ch = diag_values(frame, "Chan")
    ch = ch[np.isfinite(ch)]
    if ch.size == 0:
        return None
    vals, counts = np.unique(ch.astype(int), return_counts=True)
    return CHANNEL_CENTRE_HZ.get(int(vals[np.argmax(counts)]))
