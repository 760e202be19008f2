"""From propagation rays to what a chip reports: CIR, leading-edge TOA, diagnostics.

Pipeline for a batch of links and one device (all vectorised over the batch):

1. **Pulse shaping and sampling** (:func:`render_cir`): every ray is a copy of
   the device pulse (Gaussian envelope of the profile's X-dB bandwidth, see
   :attr:`DeviceProfile.pulse_sigma_s`, or the profile's sampled
   ``pulse_template`` when it has one) delayed by its propagation delay,
   rotated by the carrier phase ``exp(-j 2 pi f_c tau)`` and sampled on the
   device's CIR grid, with the true first path placed at the buffer index the
   chip uses (profile ``toa.first_path_index``).  Coherent chips report the
   complex baseband CIR; energy-detection chips (3db, BFSK) the mean energy of
   the two tones; RF-sampling chips (TDSR) the real passband waveform.
2. **Noise** at the SNR the link budget gives (:meth:`DeviceProfile.snr_per_tap_db`).
3. **Leading-edge detection** (:func:`detect_first_path`): strongest sample,
   back-search window, threshold ``max(NTM * noise, min_peak_ratio * peak)``,
   linear interpolation of the crossing, minus the crossing lead calibrated at
   a reference SNR (:func:`crossing_lead_taps`).  A direct path attenuated
   below the threshold is skipped and a later path is taken: this is where NLOS
   ranging errors come from (P3 sec. 5.2, thesis sec. 3.3.2).
4. **Diagnostics** in native units (:func:`diagnostics`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..channel.link import LinkChannel
from ..devices.profile import DeviceProfile
from ..errors import InvalidValueError
from ..rng import RNGLike, as_generator, gaussian_fill

__all__ = [
    "CirBatch",
    "render_cir",
    "add_noise",
    "detection_statistic",
    "detect_first_path",
    "crossing_lead_taps",
    "noise_power_mw",
    "tx_power_mw",
    "ray_floor_gain",
    "detect_in_window",
    "simulate_direction",
    "render_cir_window",
    "noisy_planes",
]


def tx_power_mw(device: DeviceProfile) -> float:
    return 10.0 ** ((device.link.tx_power_dbm + 2 * device.link.antenna_gain_dbi) / 10.0)


def noise_power_mw(device: DeviceProfile) -> float:
    """Noise power per CIR sample (mW), so that a path of power P has peak SNR P / noise."""
    return 10.0 ** ((device.noise_floor_dbm - device.link.processing_gain_db) / 10.0)


#: rays this far (dB) under the per-sample noise power are not rendered (< 5 % of the noise)
RAY_FLOOR_DB = 13.0

#: the pulse envelope is evaluated where it exceeds this fraction of its peak (-80 dB)
PULSE_FLOOR = 1e-4


def _half_width_taps(device: DeviceProfile) -> int:
    if device.pulse_template is not None:  # the template is zero outside its span
        return int(np.ceil(device.pulse_template.half_span_ns / device.cir_period_ns)) + 1
    reach = device.pulse_sigma_s * np.sqrt(2.0 * np.log(1.0 / PULSE_FLOOR))
    return int(np.ceil(reach / device.cir_period_s))


def render_cir(
    channel: LinkChannel,
    device: DeviceProfile,
    first_path_index: np.ndarray,
    *,
    n_taps: int | None = None,
    freq_offset_hz: float = 0.0,
    kind: str | None = None,
) -> np.ndarray:
    """Noiseless CIR of every link, in sqrt(mW) (complex) or the RF waveform (real).

    Parameters
    ----------
    channel : LinkChannel
    device : DeviceProfile
    first_path_index : ndarray of shape (n,)
        Fractional buffer index at which the geometric time of flight lands.
    n_taps : int, optional
        Buffer length (default: the profile's).
    freq_offset_hz : float
        Carrier offset from the centre frequency (one BFSK tone).
    kind : "complex_baseband" | "rf_real", optional
        Default: ``rf_real`` for RF-sampling devices, complex otherwise.

    Returns
    -------
    ndarray of shape (n, n_taps)
        complex128 (baseband) or float64 (RF).

    See Also
    --------
    render_cir_window : the same CIR without the leading all-zero taps.
    """
    taps_n = int(n_taps or device.cir_taps)
    first, win = render_cir_window(
        channel, device, first_path_index, n_taps=taps_n, freq_offset_hz=freq_offset_hz, kind=kind
    )
    out = np.zeros((channel.n, taps_n), dtype=np.complex128 if np.iscomplexobj(win) else np.float64)
    out[:, first:] = win
    return out


def render_cir_window(
    channel: LinkChannel,
    device: DeviceProfile,
    first_path_index: np.ndarray,
    *,
    n_taps: int | None = None,
    freq_offset_hz: float = 0.0,
    kind: str | None = None,
) -> tuple[int, np.ndarray]:
    """Noiseless CIR of every link on the taps that can hold signal.

    Every ray arrives at or after the earliest one of the batch, so the
    buffer taps before ``first_tap`` (the earliest pulse's first tap) are
    exactly zero for every link and are neither stored nor summed.  With the
    DW1000's first path at tap ~745 of 1016 this skips ~70 % of the buffer.

    Parameters are those of :func:`render_cir`.

    Returns
    -------
    first_tap : int
        Buffer index of the window's first column (``n_taps`` when no ray
        is seen).
    window : ndarray of shape (n, n_taps - first_tap)
        complex64 (baseband) or float32 (RF); ``render_cir(...)[:, first_tap:]``.
    """
    n = channel.n
    taps_n = int(n_taps or device.cir_taps)
    kind = kind or ("rf_real" if device.cir_kind == "rf_real" else "complex_baseband")
    dtype = np.float32 if kind == "rf_real" else np.complex64
    T = device.cir_period_s
    W = _half_width_taps(device)
    fc = device.centre_freq_hz + freq_offset_hz
    row = channel.row
    x = first_path_index[row] + (channel.delay_s - channel.tof_s[row]) / T
    g = channel.gain * np.sqrt(tx_power_mw(device))
    # rendered: rays whose padded-buffer indices base+1 .. base+2W stay inside the padded
    # row, and not more than RAY_FLOOR_DB under the per-sample noise (nor zero rays).  The
    # others stay in the arrays with a zero amplitude (cheaper than compacting them out).
    floor = noise_power_mw(device) * 10.0 ** (-RAY_FLOOR_DB / 10.0)
    seen = (x >= -1.0) & (x < taps_n) & (g.real**2 + g.imag**2 >= floor)
    if not seen.any():
        return taps_n, np.zeros((n, 0), dtype=dtype)
    x_min = float(np.min(x, where=seen, initial=np.inf))
    if not seen.all():
        x = np.where(seen, x, x_min)
        g = np.where(seen, g, 0.0)
    # pulse values from a table over the fractional position (1/256 tap, < 0.02 % error)
    base = np.floor(x)
    qf = ((x - base) * _TABLE_STEPS).astype(np.intp)
    first = max(0, int(np.floor(x_min)) - W + 1)
    width = taps_n - first
    # row buffer padded by W on both sides so every contribution lands in range: tap
    # base-W+1+j goes to padded column base+1+j-first.  Arrays are (2W, rays): the
    # long axis last keeps numpy's inner loops long.
    pad_n = width + 2 * W
    at = row * pad_n + (base.astype(np.intp) + 1 - first)  # flat padded index of tap j = 0
    if kind == "rf_real":
        env = np.take(_pulse_table_t(device, W), qf, axis=1)  # (2W, rays) at taps base-W+1+j
        dt = np.take(np.ascontiguousarray(table_dt(device, W).T), qf, axis=1)  # time offsets (s) of the same taps
        vals = env * np.cos(np.float32(2 * np.pi * fc) * dt + np.angle(g).astype(np.float32))
        vals *= np.abs(g).astype(np.float32)
    else:
        # carrier rotation exp(-j 2 pi fc tau): its phase is reduced to one cycle in float64
        # first, so single-precision sin/cos lose < 1e-6 rad (a complex128 exp costs ~20x more)
        cycles = fc * channel.delay_s
        cycles -= np.floor(cycles)
        theta = (2 * np.pi * cycles).astype(np.float32)
        a = np.empty(len(theta), dtype=np.complex64)
        np.cos(theta, out=a.real)
        np.sin(theta, out=a.imag)
        np.negative(a.imag, out=a.imag)
        a *= g.astype(np.complex64)
        # the pulse table as complex64 (a real pulse: env + 0j), gathered and rotated in place:
        # the same complex64 product the real table times ``a`` gives, without the float32 ->
        # complex64 cast of every (2W, rays) element
        vals = np.take(_pulse_table_c(device, W), qf, axis=1)
        vals *= a
    buf = np.zeros(n * pad_n, dtype=dtype)
    for j in range(2 * W):  # tap j of every ray: the same indices into a shifted view
        np.add.at(buf[j:], at, vals[j])
    return first, buf.reshape(n, pad_n)[:, W : W + width]


_TABLE_STEPS = 256
_TABLES: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def _tables(device: DeviceProfile, W: int) -> tuple[np.ndarray, np.ndarray]:
    """Pulse values (float32 Gaussian envelope, or complex64 template) and their time offsets (s)
    at taps ``floor(x) - W + 1 .. floor(x) + W`` for ``_TABLE_STEPS`` fractional positions."""
    key = (device.cir_period_s, device.pulse_sigma_s, W, device.pulse_template)
    if key not in _TABLES:
        frac = (np.arange(_TABLE_STEPS) + 0.5) / _TABLE_STEPS
        k = np.arange(-W + 1, W + 1)  # tap offsets from floor(x)
        dt = (k[None, :] - frac[:, None]) * device.cir_period_s
        if device.pulse_template is not None:
            tpl = device.pulse_template.values(dt * 1e9)
            env = tpl.astype(np.complex64) if device.pulse_template.im else tpl.real.astype(np.float32)
        else:
            env = np.exp(-0.5 * (dt / device.pulse_sigma_s) ** 2).astype(np.float32)
        _TABLES[key] = (env, dt.astype(np.float32))
    return _TABLES[key]


def _pulse_table(device: DeviceProfile, W: int) -> np.ndarray:
    return _tables(device, W)[0]


_LAYOUTS: dict[tuple, np.ndarray] = {}


def _pulse_table_t(device: DeviceProfile, W: int) -> np.ndarray:
    """:func:`_pulse_table` transposed, C-contiguous: (2W, steps), one row per tap offset."""
    return _layout(device, W, "t")


def _pulse_table_c(device: DeviceProfile, W: int) -> np.ndarray:
    """:func:`_pulse_table_t` as complex64 (a real pulse gets a zero imaginary part)."""
    return _layout(device, W, "c")


def _layout(device: DeviceProfile, W: int, which: str) -> np.ndarray:
    key = (device.cir_period_s, device.pulse_sigma_s, W, device.pulse_template, which)
    if key not in _LAYOUTS:
        t = np.ascontiguousarray(_pulse_table(device, W).T)
        _LAYOUTS[key] = t if which == "t" else t.astype(np.complex64)
    return _LAYOUTS[key]


def table_dt(device: DeviceProfile, W: int) -> np.ndarray:
    return _tables(device, W)[1]


def add_noise(cir: np.ndarray, noise_std: float, rng: np.random.Generator, *, first_tap: int = 0) -> np.ndarray:
    """White Gaussian noise; ``noise_std`` is per real dimension.  Returns complex64 / float32.

    Parameters
    ----------
    cir : ndarray
        Noiseless samples; with ``first_tap`` the window of shape
        ``(n, n_taps - first_tap)`` of a buffer whose earlier taps are zero
        (as :func:`render_cir_window` returns it).
    noise_std : float
    rng : Generator
    first_tap : int
        Buffer index of ``cir``'s first column; the result has
        ``first_tap + cir.shape[-1]`` columns.
    """
    shape = cir.shape if first_tap == 0 else (cir.shape[0], first_tap + cir.shape[1])
    out = np.empty(shape, dtype=np.complex64 if np.iscomplexobj(cir) else np.float32)
    gaussian_fill(out.view(np.float32), noise_std, rng)  # complex: interleaved re, im
    out[..., first_tap:] += cir
    return out


def noisy_planes(
    clean: np.ndarray,
    first_tap: int,
    n_taps: int,
    noise_std: float,
    rng: np.random.Generator,
    *,
    out: list[np.ndarray] | None = None,
) -> list[np.ndarray]:
    """Noisy CIR as float32 planes: ``[real, imag]`` of a complex CIR, ``[waveform]`` of a real one.

    The same samples as :func:`add_noise`, stored planar (the layout of the
    data contract's ``cir_re`` / ``cir_im``), so that no interleaved copy is
    made.

    Parameters
    ----------
    clean : ndarray of shape (n, n_taps - first_tap)
        Noiseless window (:func:`render_cir_window`), complex64 or float32.
    first_tap, n_taps : int
        Buffer index of ``clean``'s first column, buffer length.
    noise_std : float
        Noise standard deviation per real dimension.
    rng : Generator
    out : list of ndarray of shape (n, n_taps), optional
        C-contiguous float32 planes to fill (e.g. rows of the output table).
    """
    parts = [clean.real, clean.imag] if np.iscomplexobj(clean) else [clean]
    planes = out if out is not None else [np.empty((clean.shape[0], n_taps), dtype=np.float32) for _ in parts]
    for plane, part in zip(planes, parts, strict=True):
        gaussian_fill(plane, noise_std, rng)
        plane[:, first_tap:] += part
    return planes


def detection_statistic(cir_kind: str, samples) -> np.ndarray:
    """Non-negative statistic the leading-edge detector thresholds.

    ``complex_baseband``: magnitude; ``rf_real``: absolute value; ``energy``:
    the energy samples themselves.
    """
    if cir_kind == "energy":
        return samples
    return np.abs(samples)


@dataclass(frozen=True)
class Detection:
    """Leading-edge detector output per CIR (shape (n,) each)."""

    toa_index: np.ndarray  # fractional taps, crossing lead removed
    crossing_index: np.ndarray  # raw interpolated crossing
    le_tap: np.ndarray  # first tap above threshold
    peak_index: np.ndarray
    peak_value: np.ndarray
    threshold: np.ndarray
    noise_level: np.ndarray  # native statistic noise std (amplitude kinds) or energy std
    noise_mean: np.ndarray
    detected: np.ndarray  # bool


def _noise_stats(cir_kind: str, stat: np.ndarray, window: int):
    w = slice(0, window)
    if cir_kind == "complex_baseband":
        std = np.sqrt(0.5 * np.mean(np.square(stat[:, w]), axis=1))  # stat = |samples|
        return np.zeros_like(std), std
    if cir_kind == "rf_real":
        std = np.sqrt(np.mean(np.square(stat[:, w]), axis=1))  # stat = |samples|
        return np.zeros_like(std), std
    e = stat[:, w]
    return e.mean(axis=1), e.std(axis=1)


def detect_first_path(
    samples: np.ndarray,
    device: DeviceProfile,
    *,
    noise: tuple[np.ndarray, np.ndarray] | None = None,
    lead_taps: float | None = None,
    statistic: np.ndarray | None = None,
) -> Detection:
    """Leading-edge (first-path) detection on a batch of CIRs.

    Parameters
    ----------
    samples : ndarray of shape (n, taps)
        Complex baseband, real RF or energy samples, as ``device.cir_kind``.
    device : DeviceProfile
    noise : (mean, std), optional
        Known noise statistics of the detection statistic (otherwise
        estimated from the first ``toa.noise_window`` samples, as the chip does).
    lead_taps : float, optional
        Crossing lead to remove (default: :func:`crossing_lead_taps`).
    statistic : ndarray of shape (n, taps), optional
        ``detection_statistic(device.cir_kind, samples)`` when the caller has
        it already; ``samples`` is then not used (may be None).
    """
    cfg = device.toa
    kind = device.cir_kind
    stat = detection_statistic(kind, samples) if statistic is None else statistic
    n, taps_n = stat.shape
    if noise is None:
        mu, sd = _noise_stats(kind, stat, min(cfg.noise_window, taps_n // 2))
    else:
        mu, sd = (np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in noise)
    peak_idx = np.argmax(stat, axis=1)
    peak = stat[np.arange(n), peak_idx]
    thr = np.maximum(mu + cfg.noise_threshold_multiple * sd, cfg.min_peak_ratio * peak)
    # back search: the first sample over the threshold in [max(peak - back, 1), peak],
    # looked for in that window only (gathered, not masked over the whole buffer)
    back = int(round(cfg.back_search_ns / device.cir_period_ns))
    start = np.maximum(peak_idx - back, 1)
    r = np.arange(n)
    above, w0 = _back_window_above(stat, r, start, peak_idx, thr, back + 1)
    detected = above.any(axis=1)
    le = np.where(detected, w0 + np.argmax(above, axis=1), peak_idx)
    s1 = stat[r, le]
    s0 = stat[r, np.maximum(le - 1, 0)]
    # fractional crossing between the last sample under and the first over the threshold.
    # "linear" interpolates the amplitude (the plain leading-edge detector; on a pulse
    # sampled at ~2 sigma it leaves a sampling-phase ripple of ~0.1 sample rms, part of the
    # chip's LOS jitter); "log" interpolates the log amplitude, a parabola on a Gaussian
    # edge, which cuts that ripple ~3x
    with np.errstate(divide="ignore", invalid="ignore"):
        if cfg.interpolation == "log":
            l0, l1, lt = np.log(np.maximum(s0, 1e-30)), np.log(np.maximum(s1, 1e-30)), np.log(thr)
            frac = np.where((s1 > s0) & (s0 < thr), (lt - l0) / (l1 - l0), 1.0)
        else:
            frac = np.where((s1 > s0) & (s0 < thr), (thr - s0) / (s1 - s0), 1.0)
    crossing = le - 1 + np.clip(frac, 0.0, 1.0)
    lead = crossing_lead_taps(device) if lead_taps is None else lead_taps
    return Detection(
        toa_index=crossing + lead,
        crossing_index=crossing,
        le_tap=le,
        peak_index=peak_idx,
        peak_value=peak,
        threshold=thr,
        noise_level=sd,
        noise_mean=mu,
        detected=detected & (peak >= mu + cfg.noise_threshold_multiple * sd),
    )


def _back_window_above(stat, r, start, peak_idx, thr, wlen):
    """Where ``stat`` reaches ``thr`` in ``[start, peak_idx]`` of each row, on a window of ``wlen`` taps.

    Returns ``(above, w0)``: ``above[i, k]`` is ``stat[i, w0[i] + k] >= thr[i]``
    for the taps ``w0[i] + k`` inside ``[start[i], peak_idx[i]]`` (False
    elsewhere), ``w0`` the window starts (``start`` moved back so the window
    ends inside the buffer; ``peak_idx - start < wlen``).  The windows are
    copied out of a strided view, one contiguous slice per row.
    """
    taps_n = stat.shape[1]
    k = np.arange(wlen)
    if taps_n < wlen:  # a buffer shorter than the back search: gather tap by tap
        cols = start[:, None] + k
        win = np.take_along_axis(stat, np.minimum(cols, taps_n - 1), axis=1)
        return (win >= thr[:, None]) & (cols <= peak_idx[:, None]), start
    w0 = np.minimum(start, taps_n - wlen)
    win = np.lib.stride_tricks.sliding_window_view(stat, wlen, axis=1)[r, w0]
    above = win >= thr[:, None]
    above &= k >= (start - w0)[:, None]
    above &= k <= (peak_idx - w0)[:, None]
    return above, w0


def energy_samples(tones: list[np.ndarray]) -> np.ndarray:
    """Non-coherent energy detection: mean energy over the BFSK tones."""
    return sum(np.abs(t) ** 2 for t in tones) / len(tones)


def expected_noise_stats(device: DeviceProfile) -> tuple[float, float]:
    """(mean, std) of the detection statistic's noise (the chip's long-run estimate)."""
    s2 = noise_power_mw(device)
    if device.cir_kind == "energy":
        k = max(1, len(device.fsk_tone_offsets_hz))
        return s2, s2 / np.sqrt(k)
    return 0.0, np.sqrt(s2 / 2.0)


_LEAD_CACHE: dict[str, float] = {}
_LEAD_LAST: dict[int, tuple[DeviceProfile, float]] = {}


def crossing_lead_taps(device: DeviceProfile, n_phases: int = 64) -> float:
    """How far (taps) the threshold crossing precedes a clean path at the calibration SNR.

    Computed by running the detector on noiseless single-path CIRs at
    ``toa.calibration_snr_db`` over ``n_phases`` sub-sample positions: the
    same constant an antenna-delay calibration at a reference distance removes.
    """
    # the JSON key is exact but costs ~30 us; the detector asks per batch, so remember the
    # last profile object seen as well (profiles are frozen)
    last = _LEAD_LAST.get(n_phases)
    if last is not None and last[0] is device:
        return last[1]
    key = f"{n_phases}:{device.model_dump_json()}"
    if key not in _LEAD_CACHE:
        _LEAD_CACHE[key] = _crossing_lead(device, n_phases)
    _LEAD_LAST[n_phases] = (device, _LEAD_CACHE[key])
    return _LEAD_CACHE[key]


def _crossing_lead(device: DeviceProfile, n_phases: int) -> float:
    from ..channel.link import RAY_DIRECT

    taps_n = device.cir_taps
    f0 = 0.5 * sum(device.toa.first_path_index) + np.arange(n_phases) / n_phases
    p_mw = noise_power_mw(device) * 10.0 ** (device.toa.calibration_snr_db / 10.0) / tx_power_mw(device)
    ch = LinkChannel(
        n=n_phases,
        row=np.arange(n_phases),
        delay_s=np.full(n_phases, 1e-8),
        gain=np.full(n_phases, np.sqrt(p_mw), dtype=complex),
        kind=np.full(n_phases, RAY_DIRECT, np.int8),
        distance_m=np.full(n_phases, 3.0),
        tof_s=np.full(n_phases, 1e-8),
        direct_excess_delay_s=np.zeros(n_phases),
        direct_attenuation_db=np.zeros(n_phases),
        direct_present=np.ones(n_phases, bool),
    )
    samples = _clean_samples(ch, device, f0, taps_n)
    det = detect_first_path(samples, device, noise=expected_noise_stats(device), lead_taps=0.0)
    return float(np.mean(f0 - det.crossing_index))


def _clean_samples(ch: LinkChannel, device: DeviceProfile, f0: np.ndarray, taps_n: int) -> np.ndarray:
    if device.cir_kind == "energy":
        tones = [render_cir(ch, device, f0, n_taps=taps_n, freq_offset_hz=f) for f in device.fsk_tone_offsets_hz or (0.0,)]
        return energy_samples(tones)
    return render_cir(ch, device, f0, n_taps=taps_n)


def ray_floor_gain(device: DeviceProfile) -> float:
    """Power gain under which a ray is invisible to this receiver (for the channel)."""
    return noise_power_mw(device) * 10.0 ** (-RAY_FLOOR_DB / 10.0) / tx_power_mw(device)


def _noise_estimate_draw(device: DeviceProfile, n: int, rng: np.random.Generator):
    """Sampling distribution of the chip's noise estimate over ``toa.noise_window`` samples.

    Complex noise: the variance estimate over M samples is sigma^2 chi2_{2M} / (2M),
    i.e. Gamma(M, 1/M) * sigma^2; real: Gamma(M/2, 2/M).  For energy samples the
    mean and std estimates are drawn from their normal approximations.
    """
    M = device.toa.noise_window
    mu, sd = expected_noise_stats(device)
    if device.cir_kind == "complex_baseband":
        return np.zeros(n), sd * np.sqrt(rng.gamma(M, 1.0 / M, size=n))
    if device.cir_kind == "rf_real":
        return np.zeros(n), sd * np.sqrt(rng.gamma(M / 2.0, 2.0 / M, size=n))
    mu_hat = mu + sd / np.sqrt(M) * rng.standard_normal(n)
    sd_hat = sd * (1.0 + rng.standard_normal(n) / np.sqrt(2.0 * M))
    return mu_hat, np.maximum(sd_hat, 0.1 * sd)


def signal_floor_std(device: DeviceProfile, clean_peak: np.ndarray) -> np.ndarray | None:
    """Per-row std (per real dimension) of the signal-dependent CIR noise floor, or None.

    ``device.link.cir_dynamic_range_db`` = DR: the floor's power is the clean peak
    power minus DR dB, i.e. std = ``peak * 10^(-DR/20) / sqrt(2)`` per real
    dimension of a complex CIR (``peak * 10^(-DR/20)`` for a real one).
    """
    dr = device.link.cir_dynamic_range_db
    if dr is None:
        return None
    if device.cir_kind == "energy":
        raise InvalidValueError(
            f"device {device.id!r}: link.cir_dynamic_range_db applies to coherent CIRs only, "
            f"not cir_kind 'energy'"
        )
    dims = 2.0 if device.cir_kind == "complex_baseband" else 1.0
    return np.asarray(clean_peak, float) * 10.0 ** (-dr / 20.0) / np.sqrt(dims)


def add_signal_floor(arrays: list[np.ndarray], floor_std: np.ndarray, rng: np.random.Generator) -> None:
    """Add, in place, white noise of per-row std ``floor_std`` (per real dimension) to each
    array of shape ``(n, taps)`` (float32 planes or complex64 samples)."""
    extra = np.asarray(floor_std, dtype=np.float32)[:, None]
    for a in arrays:
        noise = np.empty_like(a)
        gaussian_fill(noise.view(np.float32), 1.0, rng)
        a += noise * extra


def detect_in_window(
    noiseless,
    device: DeviceProfile,
    centre_index: np.ndarray,
    rng: RNGLike,
    *,
    first_tap: int = 0,
    extra_noise_std: np.ndarray | None = None,
    noise_std: np.ndarray | None = None,
) -> Detection:
    """Second direction of an exchange: same channel, fresh noise, detection only.

    Only the samples the detector looks at (the back-search window before
    ``centre_index`` plus a margin) get noise; the noise estimate is drawn from
    its exact sampling distribution (:func:`_noise_estimate_draw`).  Equivalent
    in distribution to rendering a full second CIR, at ~5 % of the cost.

    Parameters
    ----------
    noiseless : ndarray of shape (n, taps - first_tap), or a list of them (BFSK tones)
        The noiseless CIR (or its window from :func:`render_cir_window`).
    device : DeviceProfile
    centre_index : ndarray of int, shape (n,)
        Buffer index around which to detect (the first direction's peak).
    rng : Generator, int or None
    first_tap : int
        Buffer index of ``noiseless``'s first column; earlier taps are zero.
    extra_noise_std : ndarray of shape (n,), optional
        Per-row noise std (per real dimension) added to the thermal noise: the
        signal-dependent floor of :func:`signal_floor_std` (coherent CIRs).
    noise_std : ndarray of shape (n,), optional
        Per-row noise std (per real dimension) replacing the link budget's
        thermal noise (the profile's ``accumulator`` model); white, without
        the model's DC offset.
    """
    rng = as_generator(rng)
    back = int(round(device.toa.back_search_ns / device.cir_period_ns))
    lo_m, hi_m = back + 4, 4
    tones = noiseless if isinstance(noiseless, list) else [noiseless]
    taps_n = first_tap + tones[0].shape[1]
    n = tones[0].shape[0]
    start = np.clip(centre_index - lo_m, 0, taps_n - (lo_m + hi_m + 1))
    idx = start[:, None] + np.arange(lo_m + hi_m + 1)[None, :]
    sd = np.sqrt(noise_power_mw(device) / 2.0)
    if noise_std is None:
        win = [add_noise(_taps_at(t, idx, first_tap), sd, rng) for t in tones]
    else:
        win = [_taps_at(t, idx, first_tap).astype(np.complex64 if np.iscomplexobj(t) else np.float32) for t in tones]
        add_signal_floor(win, noise_std, rng)  # white noise of a per-row std
    noise = _noise_estimate_draw(device, n, rng)
    base = sd if noise_std is None else np.asarray(noise_std, float)
    if noise_std is not None:
        noise = (noise[0], noise[1] * base / sd)
    if extra_noise_std is not None:
        add_signal_floor(win, extra_noise_std, rng)
        noise = (noise[0], noise[1] * np.sqrt(1.0 + (np.asarray(extra_noise_std, float) / base) ** 2))
    samples = energy_samples(win) if device.cir_kind == "energy" else win[0]
    det = detect_first_path(samples, device, noise=noise)
    off = start.astype(float)
    return Detection(
        toa_index=det.toa_index + off,
        crossing_index=det.crossing_index + off,
        le_tap=det.le_tap + start,
        peak_index=det.peak_index + start,
        peak_value=det.peak_value,
        threshold=det.threshold,
        noise_level=det.noise_level,
        noise_mean=det.noise_mean,
        detected=det.detected,
    )


def _taps_at(window: np.ndarray, idx: np.ndarray, first_tap: int) -> np.ndarray:
    """Samples at buffer indices ``idx`` (n, k) of a CIR stored from ``first_tap`` on."""
    col = idx - first_tap
    if window.shape[1] == 0:
        return np.zeros(idx.shape, dtype=window.dtype)
    vals = np.take_along_axis(window, np.clip(col, 0, window.shape[1] - 1), axis=1)
    return np.where(col >= 0, vals, 0) if first_tap else vals


@dataclass(frozen=True)
class CirBatch:
    """One direction of a ranging exchange for every link."""

    samples: np.ndarray  # (n, taps): complex / real / energy, in sqrt(mW) or mW units
    detection: Detection
    first_path_index: np.ndarray  # true geometric first-path index


def simulate_direction(
    channel: LinkChannel,
    device: DeviceProfile,
    first_path_index: np.ndarray,
    rng: RNGLike,
    *,
    noiseless: np.ndarray | list[np.ndarray] | None = None,
) -> tuple[CirBatch, np.ndarray | list[np.ndarray]]:
    """Render (or reuse the noiseless render), add noise, detect. Returns (batch, noiseless)."""
    rng = as_generator(rng)
    taps_n = device.cir_taps
    sd = np.sqrt(noise_power_mw(device) / 2.0)
    if device.cir_kind == "energy":
        if noiseless is None:
            noiseless = [
                render_cir(channel, device, first_path_index, n_taps=taps_n, freq_offset_hz=f)
                for f in device.fsk_tone_offsets_hz or (0.0,)
            ]
        samples = energy_samples([add_noise(t, sd, rng) for t in noiseless])
    else:
        if noiseless is None:
            noiseless = render_cir(channel, device, first_path_index, n_taps=taps_n)
        samples = add_noise(noiseless, sd, rng)
    det = detect_first_path(samples, device)
    return CirBatch(samples=samples, detection=det, first_path_index=first_path_index), noiseless
