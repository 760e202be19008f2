"""The CIR simulator's changed functions as they were before issue 18 made the generator faster.

Verbatim copies (docstrings dropped), at commit 53ca0ac, of the functions issue 18 changed and of
the unchanged ones that call them (``render_cir``, ``crossing_lead_taps`` and its helpers,
``detect_in_window``, ``_taps_at``, ``simulate_links``), so the legacy pipeline runs on legacy code
from the channel draw to the table:
``uwbml/channel/sv.py``: ``sv_rays``, ``_ray_delays_ns``;
``uwbml/channel/link.py``: ``_environment``, ``propagate``, ``_phasor``;
``uwbml/sim/cir.py``: ``render_cir``, ``render_cir_window``, ``detect_first_path``, ``crossing_lead_taps``, ``_crossing_lead``, ``_clean_samples``, ``detect_in_window``, ``_taps_at``;
``uwbml/sim/simulator.py``: ``_diag_column``, ``_base_columns``, ``simulate_links``, ``_simulate_cir``, ``_cir_block``;
plus the two crossing-lead caches of ``uwbml/sim/cir.py`` (so the legacy detector calibrates
its own lead).  Relative imports inside a body are made absolute.  Everything they call that issue 18 left unchanged is imported from the package.
tests/test_simulator_equivalence.py checks that the package gives the same tables, bit for bit.
"""

# ruff: noqa
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pyarrow as pa

from uwbml.channel.ground import ground_reflection
from uwbml.channel.link import RAY_DIFFRACTED, RAY_DIFFUSE, RAY_DIRECT, RAY_GROUND, ChannelConfig, LinkChannel, _environments, check_distances
from uwbml.channel.obstacles import Material, load_materials
from uwbml.channel.pathloss import SPEED_OF_LIGHT_M_S, free_space_path_loss_db, multipath_to_direct_ratio_db
from uwbml.channel.reverb import diffuse_tail_rays
from uwbml.channel.sv import TDL_RATE_PER_NS, SVRays, _starts, load_environment
from uwbml.devices import DeviceProfile, get_device
from uwbml.errors import ConfigError, InvalidValueError, SimulationError
from uwbml.rng import RNGLike, as_generator, gaussian_fill
from uwbml.sim.accumulator import accumulator_planes, draw_quantiles, self_noise_std
from uwbml.sim.cir import (
    RAY_FLOOR_DB, Detection, _TABLE_STEPS, _half_width_taps, _noise_estimate_draw, _noise_stats, _pulse_table,
    add_noise, add_signal_floor, detection_statistic, energy_samples, expected_noise_stats, noise_power_mw,
    noisy_planes, ray_floor_gain, signal_floor_std, table_dt, tx_power_mw,
)
from uwbml.sim.config import SimulationConfig
from uwbml.sim.effects import apply_effects, build_effects
from uwbml.sim.empirical import draw_range_errors
from uwbml.sim.simulator import (
    BLOCK_ROWS, SimResult, _accumulate, _default_threads, _diag_quantities, _effects_offsets, _finish,
    _first_path_draw, _magnitude, _native_scale, _noisy_stop, _repeat_channel, _reported_cir, _row_max,
    _strongest_excess_taps, _cir_column, expand_repeats,
)


# ---- uwbml/channel/sv.py -------------------------------------------------------------


def sv_rays(
    params: SVParams,
    n: int,
    rng: np.random.Generator,
    *,
    max_clusters: int = 8,
    ray_window_gamma: float = 7.0,
    dynamic_range_db: float = 35.0,
    max_excess_delay_ns: float = 300.0,
    min_relative_power=None,
    drop_first: bool = False,
) -> SVRays:
    if n <= 0:
        raise InvalidValueError(f"n must be positive, got {n}")
    p = params
    L = int(max_clusters)
    n_cl = np.clip(rng.poisson(p.Lmean, size=n), 1, L)
    if p.nlos == 2 and p.lambda_mode == 2:
        n_cl[:] = 1  # reference code: single cluster for CM8
    gaps = rng.exponential(1.0 / p.Lam, size=(n, L))
    T = np.cumsum(gaps, axis=1)
    if p.nlos != 1:
        T -= gaps[:, :1]  # first cluster arrives with the direct path
    gamma_l = p.Kgamma * T + p.gamma_0  # (n, L)
    omega = np.exp(-T / p.Gam) * 10.0 ** (rng.normal(0.0, p.sigma_cluster, size=(n, L)) / 10.0)
    rising = p.nlos == 2 and p.chi is not None
    if rising:
        gamma_l[:, 0] = p.gamma_1
    cl_valid = (np.arange(L)[None, :] < n_cl[:, None]) & (T < max_excess_delay_ns)
    cl_valid[:, 0] = True
    peak = np.where(cl_valid, omega / gamma_l, 0.0)
    floor = peak.max(axis=1, keepdims=True) * 10.0 ** (-dynamic_range_db / 10.0)
    if min_relative_power is not None:
        # expected total energy of a realisation: sum over clusters of Omega_l / mean gap
        expected_total = np.where(cl_valid, omega, 0.0).sum(axis=1, keepdims=True) / p.mean_ray_gap_ns()
        rel = np.asarray(min_relative_power, dtype=float).reshape(n, 1)
        floor = np.maximum(floor, rel * expected_total)
    with np.errstate(divide="ignore"):
        span = gamma_l * np.log(np.maximum(peak, 1e-300) / floor)
    span = np.clip(span, 0.0, ray_window_gamma * gamma_l)
    span = np.where(cl_valid, np.minimum(span, max_excess_delay_ns - T), -1.0)
    span[:, 0] = np.maximum(span[:, 0], 0.0)
    use = span >= 0.0  # (n, L) clusters that get rays

    gap_ns = p.mean_ray_gap_ns()
    # rays to draw per cluster: enough to cover the span with high probability
    # (mean + 4 sd of a Poisson count, +1 for the ray at the cluster arrival)
    mu = np.where(use, span / gap_ns, 0.0)
    count = np.where(use, np.ceil(mu + 4.0 * np.sqrt(mu) + 2.0), 0).astype(np.int64)
    if p.lambda_mode == 2:
        count = np.where(use, np.floor(span * TDL_RATE_PER_NS) + 1, 0).astype(np.int64)
    # a segment is one cluster that gets rays; segments are in (realisation, cluster) order
    # and every realisation's first segment is its cluster 0 (always used)
    seg = np.flatnonzero(count.ravel())  # segment id = realisation * L + cluster
    first_cluster = seg % L == 0
    seg_count = count.ravel()[seg]
    seg_start = _starts(seg_count)
    tau = _ray_delays_ns(p, rng, seg_start, seg_count)
    # delays grow within a segment, so the rays inside its span are a prefix of it
    # (never empty: the first ray sits at 0 and spans are >= 0)
    inside = tau <= np.repeat(span.ravel()[seg], seg_count)
    if drop_first:
        inside[seg_start[first_cluster]] = False
    kept = np.add.reduceat(inside, seg_start, dtype=np.int64)
    tau = tau[inside]
    first_ray = _starts(kept)  # index of each kept cluster's first ray

    # per-cluster quantities expanded to rays by repetition (segments are contiguous)
    T_k = np.repeat(T.ravel()[seg], kept)
    g_k = np.repeat(gamma_l.ravel()[seg], kept)
    om_k = np.repeat(omega.ravel()[seg], kept)
    mean_pow = om_k / g_k * np.exp(-tau / g_k)
    if rising:
        # rising first cluster (reference model, nlos 2), with gamma := gamma_1
        g1, gr, chi = p.gamma_1, p.gamma_rise, p.chi
        first = om_k * (1 - chi * np.exp(-tau / gr)) * np.exp(-tau / g1) * (g1 + gr) / g1 / (g1 + gr * (1 - chi))
        l_idx = np.repeat(seg % L, kept)
        mean_pow = np.where(l_idx == 0, first, mean_pow)
    # m ~ LogNormal(m0, sigma_m0) as exp(m0 + sigma_m0 z) in single precision (a shape
    # parameter): torch's float32 normals are ~5x cheaper than numpy's lognormal
    z = gaussian_fill(np.empty(len(tau), dtype=np.float32), 1.0, rng)
    m = np.exp(np.float32(p.m0) + np.float32(p.sigma_m0) * z)
    if p.m0_sp is not None and p.sfading_mode in (1, 2):
        # m0_sp for the first ray (sfading 1) or every cluster's first ray (sfading 2);
        # a dropped first ray is not there to get it
        sp = first_cluster if p.sfading_mode == 1 else np.ones(len(seg), dtype=bool)
        if drop_first:
            sp = sp & ~first_cluster
        m[first_ray[sp]] = p.m0_sp
    np.maximum(m, 0.5, out=m)
    power = rng.standard_gamma(m)
    power *= mean_pow
    power /= m
    return SVRays(
        n_rays=np.bincount(seg // L, weights=kept, minlength=n).astype(np.int64),
        excess_delay_s=(T_k + tau) * 1e-9,
        power=power,
        phase_rad=rng.uniform(0.0, 2 * np.pi, size=len(tau)),
    )


def _ray_delays_ns(p: SVParams, rng: np.random.Generator, seg_start: np.ndarray, seg_count: np.ndarray) -> np.ndarray:
    total = int(seg_count.sum())
    if p.lambda_mode == 2:
        return (np.arange(total) - np.repeat(seg_start, seg_count)) / TDL_RATE_PER_NS
    e = rng.standard_exponential(total)
    if p.lambda_mode == 1:
        e /= np.where(rng.random(total) < p.beta, p.lambda_1, p.lambda_2)
    else:
        e /= p.lambda_
    e[seg_start] = 0.0  # first ray at the cluster arrival
    cs = np.cumsum(e)
    return cs - np.repeat(cs[seg_start], seg_count)

# ---- uwbml/channel/link.py -----------------------------------------------------------


def _environment(name: str) -> tuple[dict, object]:
    envs = _environments()
    if name not in envs:
        raise ConfigError(f"unknown environment {name!r}; known: {', '.join(sorted(envs))}")
    e = envs[name]
    return e, load_environment(e["sv"])


def propagate(
    distance_m,
    condition,
    centre_freq_hz: float,
    rng: RNGLike = None,
    *,
    config: ChannelConfig | None = None,
    horizontal_distance_m=None,
    height_a_m=None,
    height_b_m=None,
    thickness_m=None,
    materials: dict[str, Material] | None = None,
    ray_floor_gain=None,
) -> LinkChannel:
    rng = as_generator(rng)
    cfg = config or ChannelConfig()
    d = np.asarray(distance_m, dtype=float)
    n = d.shape[0]
    cond = np.asarray(condition).astype(str)
    if cond.shape != (n,):
        raise InvalidValueError(f"condition must have shape ({n},), got {cond.shape}")
    check_distances(d)
    mats = materials or load_materials(cfg.materials_file)
    groups = np.unique(cond)
    unknown = sorted(set(groups) - set(mats))
    if unknown:
        raise ConfigError(f"unknown condition(s) {unknown}; known materials: {', '.join(sorted(mats))}")
    env, sv = _environment(cfg.environment)
    if cfg.sv_overrides:
        unknown = sorted(set(cfg.sv_overrides) - set(type(sv).model_fields))
        if unknown:
            raise ConfigError(f"channel.sv_overrides: unknown S-V parameter(s) {unknown}; known: {sorted(type(sv).model_fields)}")
        sv = type(sv).model_validate({**sv.model_dump(), **cfg.sv_overrides})
    tof = d / SPEED_OF_LIGHT_M_S

    # direct path: Friis + log-normal shadowing of the whole link
    shadow_db = rng.normal(0.0, env.get("shadowing_db", 0.0), size=n)
    dp_pow = 10.0 ** (-(free_space_path_loss_db(d, centre_freq_hz) + shadow_db) / 10.0)

    # diffuse multipath (without the S-V's first ray: the direct path takes its place)
    k0 = env["k0_db"] if cfg.k0_db is None else cfg.k0_db
    ratio = 10.0 ** (multipath_to_direct_ratio_db(d, k0, sv.n_pl or 2.0) / 10.0)
    min_rel = None
    if ray_floor_gain is not None:
        min_rel = np.broadcast_to(np.asarray(ray_floor_gain, dtype=float), (n,)) / (dp_pow * ratio)
    # the diffuse rays of link i are contiguous, in link order, so per-link values reach
    # them by np.repeat(., counts) (no gathers)
    rays = sv_rays(
        sv,
        n,
        rng,
        dynamic_range_db=cfg.dynamic_range_db,
        max_excess_delay_ns=cfg.max_excess_delay_ns,
        min_relative_power=min_rel,
        drop_first=True,
    )
    counts = rays.n_rays
    m_row = np.repeat(np.arange(n), counts)
    m_tau = rays.excess_delay_s
    m_pow = rays.power
    m_ph = rays.phase_rad
    # The S-V power-delay profile does not depend on distance, but a ray delayed by tau
    # travelled c*tau further than the direct path and so spread more: relative to the
    # distance at which the PDP is representative (pdp_reference_distance_m), a ray at
    # link distance d is weighted by [d/(d + c tau) * (d_ref + c tau)/d_ref]^2 (Friis on the
    # excess path).  Without it, at 1 m a reflection 15 m longer can match the direct path,
    # which no room allows.
    d_ref = float(env.get("pdp_reference_distance_m", 5.0))
    ctau = m_tau * SPEED_OF_LIGHT_M_S
    dm = np.repeat(d, counts)
    m_pow *= np.square(dm / (dm + ctau) * (d_ref + ctau) / d_ref)
    tot = np.bincount(m_row, weights=m_pow, minlength=n)
    scale = np.divide(dp_pow * ratio, tot, out=np.zeros(n), where=tot > 0)
    m_pow *= np.repeat(scale, counts)

    # obstacles, per material (a handful of groups, never a loop over links); a per-link
    # value that is 0 dB / 0 s outside the group leaves the other links' rays unchanged
    dp_delay = np.zeros(n)
    dp_att = np.zeros(n)
    present = np.ones(n, dtype=bool)
    thick = None if thickness_m is None else np.asarray(thickness_m, dtype=float)
    extra_rows, extra_tau, extra_pow = [], [], []
    for name in groups:
        mat = mats[name]
        idx = np.flatnonzero(cond == name)
        k = len(idx)
        s = np.ones(k)
        if mat.reference_thickness_m and thick is not None:
            t = thick[idx]
            s = np.where(np.isfinite(t) & (t > 0), t / mat.reference_thickness_m, 1.0)
        ex = mat.excess_delay_m.draw(rng, k, positive=True) * s / SPEED_OF_LIGHT_M_S
        att = mat.direct_attenuation_db.draw(rng, k, positive=True) * s
        dp_delay[idx] = ex
        dp_att[idx] = att
        if mat.blocks_direct:
            present[idx] = False
        if mat.multipath_delayed:
            ex_full = np.zeros(n)
            ex_full[idx] = ex
            at_full = np.zeros(n)
            at_full[idx] = mat.multipath_attenuation_db.draw(rng, k, positive=True) * s
            m_tau += np.repeat(ex_full, counts)
            m_pow *= np.repeat(10.0 ** (-at_full / 10.0), counts)
        if mat.early_block_ns > 0:
            ea = np.zeros(n)
            ea[idx] = mat.early_attenuation_db.draw(rng, k, positive=True)
            in_grp = np.zeros(n, dtype=bool)
            in_grp[idx] = True
            early = np.flatnonzero(np.repeat(in_grp, counts) & (m_tau < mat.early_block_ns * 1e-9))
            m_pow[early] *= 10.0 ** (-ea[m_row[early]] / 10.0)
        if mat.diffraction is not None:
            dfr = mat.diffraction
            for _ in range(dfr.n_paths):
                extra_rows.append(idx)
                extra_tau.append(dfr.excess_delay_m.draw(rng, k, positive=True) / SPEED_OF_LIGHT_M_S)
                extra_pow.append(dp_pow[idx] * 10.0 ** (dfr.relative_gain_db.draw(rng, k) / 10.0))

    dp_gain = np.sqrt(dp_pow * 10.0 ** (-dp_att / 10.0)) * present
    rows = [np.arange(n), m_row]
    taus = [tof + dp_delay, np.repeat(tof, counts) + m_tau]
    gains = [dp_gain.astype(complex), _phasor(np.sqrt(m_pow), m_ph)]
    kinds = [np.full(n, RAY_DIRECT, np.int8), np.full(len(m_row), RAY_DIFFUSE, np.int8)]
    for r, t, p in zip(extra_rows, extra_tau, extra_pow, strict=True):
        rows.append(r)
        taus.append(tof[r] + t)
        gains.append(_phasor(np.sqrt(p), rng.uniform(0, 2 * np.pi, len(r))))
        kinds.append(np.full(len(r), RAY_DIFFRACTED, np.int8))
    if cfg.diffuse_tail is not None:  # the room's steady reverberant tail (uwbml.channel.reverb)
        t_row, t_tau, t_gain = diffuse_tail_rays(
            cfg.diffuse_tail, tof, rng, max_excess_delay_ns=cfg.max_excess_delay_ns, min_gain=ray_floor_gain
        )
        rows.append(t_row)
        taus.append(t_tau)
        gains.append(t_gain)
        kinds.append(np.full(len(t_row), RAY_DIFFUSE, np.int8))
    if cfg.ground.enabled and horizontal_distance_m is not None and height_a_m is not None and height_b_m is not None:
        gd, gg, _ = ground_reflection(
            horizontal_distance_m, height_a_m, height_b_m, eps_r=cfg.ground.eps_r, polarisation=cfg.ground.polarisation
        )
        # the reflected ray crosses the same obstruction as the direct one
        rows.append(np.arange(n))
        taus.append(tof + gd + dp_delay)
        gains.append(np.sqrt(dp_pow * 10.0 ** (-dp_att / 10.0)) * gg * present)
        kinds.append(np.full(n, RAY_GROUND, np.int8))
    return LinkChannel(
        n=n,
        row=np.concatenate(rows).astype(np.int64),
        delay_s=np.concatenate(taus),
        gain=np.concatenate(gains),
        kind=np.concatenate(kinds),
        distance_m=d,
        tof_s=tof,
        direct_excess_delay_s=dp_delay,
        direct_attenuation_db=np.where(present, dp_att, np.inf),
        direct_present=present,
    )


def _phasor(amplitude: np.ndarray, phase_rad: np.ndarray) -> np.ndarray:
    ph = np.asarray(phase_rad, dtype=np.float32)
    out = np.empty(len(ph), dtype=np.complex128)
    out.real = amplitude * np.cos(ph)
    out.imag = amplitude * np.sin(ph)
    return out

# ---- uwbml/sim/cir.py ----------------------------------------------------------------
_LEAD_CACHE: dict[str, float] = {}
_LEAD_LAST: dict[int, tuple] = {}


def render_cir(
    channel: LinkChannel,
    device: DeviceProfile,
    first_path_index: np.ndarray,
    *,
    n_taps: int | None = None,
    freq_offset_hz: float = 0.0,
    kind: str | None = None,
) -> np.ndarray:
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
    env = np.take(np.ascontiguousarray(_pulse_table(device, W).T), qf, axis=1)  # (2W, rays) at taps base-W+1+j
    if kind == "rf_real":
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
        a.real = np.cos(theta)
        a.imag = -np.sin(theta)
        a *= g.astype(np.complex64)
        vals = env * a
    buf = np.zeros(n * pad_n, dtype=dtype)
    for j in range(2 * W):  # tap j of every ray: the same indices into a shifted view
        np.add.at(buf[j:], at, vals[j])
    return first, buf.reshape(n, pad_n)[:, W : W + width]


def detect_first_path(
    samples: np.ndarray,
    device: DeviceProfile,
    *,
    noise: tuple[np.ndarray, np.ndarray] | None = None,
    lead_taps: float | None = None,
    statistic: np.ndarray | None = None,
) -> Detection:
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
    cols = start[:, None] + np.arange(back + 1)
    win = np.take_along_axis(stat, np.minimum(cols, taps_n - 1), axis=1)
    above = (win >= thr[:, None]) & (cols <= peak_idx[:, None])
    detected = above.any(axis=1)
    le = np.where(detected, start + np.argmax(above, axis=1), peak_idx)
    r = np.arange(n)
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


def crossing_lead_taps(device: DeviceProfile, n_phases: int = 64) -> float:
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
    from uwbml.channel.link import RAY_DIRECT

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
    col = idx - first_tap
    if window.shape[1] == 0:
        return np.zeros(idx.shape, dtype=window.dtype)
    vals = np.take_along_axis(window, np.clip(col, 0, window.shape[1] - 1), axis=1)
    return np.where(col >= 0, vals, 0) if first_tap else vals

# ---- uwbml/sim/simulator.py ----------------------------------------------------------


def _diag_column(device: DeviceProfile, quantities: dict[str, np.ndarray], n: int) -> pa.Array:
    specs = [s for s in device.diagnostics if s.quantity in quantities]
    k = len(specs)
    keys = pa.array(np.tile(np.array([s.name for s in specs], dtype=object), n), type=pa.string())
    vals = np.stack([quantities[s.quantity] for s in specs], axis=1).astype(np.float64).ravel() if k else np.zeros(0)
    offsets = pa.array(np.arange(n + 1, dtype=np.int32) * k, type=pa.int32())
    return pa.MapArray.from_arrays(offsets, keys, pa.array(vals, type=pa.float64()))


def _base_columns(links: LinkBatch, device: DeviceProfile, dataset: str) -> dict[str, pa.Array]:
    n = len(links)
    d = links.true_distance_m
    return {
        "dataset": pa.array(np.full(n, dataset, dtype=object), type=pa.string()),
        "session": pa.array(links.session.astype(object), type=pa.string()),
        "epoch": pa.array(links.epoch.astype(np.int64)),
        "time_s": pa.array(links.time_s.astype(np.float64)),
        "device": pa.array(np.full(n, device.id, dtype=object), type=pa.string()),
        "anchor_id": pa.array(links.anchor_id.astype(object), type=pa.string()),
        "anchor_x_m": pa.array(links.anchor_pos_m[:, 0]),
        "anchor_y_m": pa.array(links.anchor_pos_m[:, 1]),
        "anchor_z_m": pa.array(links.anchor_pos_m[:, 2]),
        "tag_id": pa.array(links.tag_id.astype(object), type=pa.string()),
        "tag_x_m": pa.array(links.tag_pos_m[:, 0]),
        "tag_y_m": pa.array(links.tag_pos_m[:, 1]),
        "tag_z_m": pa.array(links.tag_pos_m[:, 2]),
        "true_distance_m": pa.array(d),
        "los": pa.array(links.condition == "los"),
        "condition": pa.array(links.condition.astype(object), type=pa.string()),
    }


def simulate_links(
    links: LinkBatch,
    device: DeviceProfile | str,
    rng: RNGLike = None,
    *,
    config: SimulationConfig | None = None,
    effects=None,
    repeats: int = 1,
    interval_s: float = 0.2,
    dataset: str = "sim",
    materials=None,
    n_threads: int | None = None,
) -> SimResult:
    rng = as_generator(rng)
    dev = get_device(device)
    cfg = config or SimulationConfig(devices=(dev.id,))
    if effects is None:
        effects = build_effects(list(cfg.effects))
    if len(links) == 0:
        raise SimulationError("simulate_links got an empty LinkBatch")
    if cfg.mode == "ideal":
        rows, _ = expand_repeats(links, repeats, interval_s)
        extra = rows.extra or {}
        if "simulated_error_m" not in extra:  # a perfect channel and chip make no range error
            rows = rows.with_(extra={**extra, "simulated_error_m": np.zeros(len(rows))})
        off, truth = _effects_offsets(effects, rows, dev, rng, len(rows))
        cols = _base_columns(rows, dev, dataset)
        for name in ("rx_power_dbm", "fp_power_dbm"):
            v = getattr(rows, name)
            if v is not None:
                cols[name] = pa.array(np.asarray(v, np.float32))
        return _finish(cols, rows.true_distance_m + off, truth, {})
    if cfg.mode == "empirical":
        rows, _ = expand_repeats(links, repeats, interval_s)
        n = len(rows)
        err = draw_range_errors(rows.condition, rng, family=cfg.empirical_family)
        rows = rows.with_(extra={**(rows.extra or {}), "simulated_error_m": err})
        off, truth = _effects_offsets(effects, rows, dev, rng, n)
        truth = {"truth_error_model_m": err, **truth}
        cols = _base_columns(rows, dev, dataset)
        return _finish(cols, rows.true_distance_m + err + off, truth, {})
    if cfg.fresh_channel_per_repeat and repeats > 1:
        links, _ = expand_repeats(links, repeats, interval_s)
        repeats = 1
    return _simulate_cir(links, dev, rng, cfg, effects, repeats, interval_s, dataset, materials, n_threads)


def _simulate_cir(links, dev, rng, cfg, effects, repeats, interval_s, dataset, materials=None, n_threads=None) -> SimResult:
    check_distances(links.true_distance_m)  # before the blocks, so the row named is the batch's
    rows, src = expand_repeats(links, repeats, interval_s)
    n = len(rows)
    per_block = max(1, BLOCK_ROWS // repeats)  # links per block
    blocks = [(a, min(a + per_block, len(links))) for a in range(0, len(links), per_block)]
    streams = rng.spawn(len(blocks))
    taps_n = dev.cir_taps
    cir_re = np.empty((n, taps_n), dtype=np.float32) if cfg.store_cir else None
    cir_im = np.empty((n, taps_n), dtype=np.float32) if cfg.store_cir and dev.cir_kind == "complex_baseband" else None
    crossing_lead_taps(dev)  # calibrate once, before any thread needs it

    def run(k: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        a, b = blocks[k]
        rs = slice(a * repeats, b * repeats)
        return _cir_block(
            links.take(np.arange(a, b)), dev, streams[k], cfg, materials, repeats,
            None if cir_re is None else cir_re[rs], None if cir_im is None else cir_im[rs],
        )

    threads = min(n_threads or _default_threads(), len(blocks))
    if threads > 1:
        with ThreadPoolExecutor(max_workers=threads) as pool:
            parts = list(pool.map(run, range(len(blocks))))
    else:
        parts = [run(k) for k in range(len(blocks))]
    res, q = ({key: np.concatenate([p[i][key] for p in parts]) for key in parts[0][i]} for i in (0, 1))

    ok = res["ok"]
    skipped = {}
    if not ok.all():
        skipped["link_lost_low_snr"] = int((~ok).sum())
    toa_err = 0.5 * (res["toa_err_a"] + res["toa_err_b"])  # TWR averages the two receptions
    # effects may read the link's simulated range error (the covariate a scale of the simulated
    # error, fitted by uwbml diagnose from the simulator, multiplies)
    rows = rows.with_(rx_power_dbm=res["rx_dbm"], fp_power_dbm=res["fp_dbm"],
                      extra={**(rows.extra or {}), "simulated_error_m": toa_err})
    off, truth_fx = _effects_offsets(effects, rows, dev, rng, n)

    keep = None if ok.all() else np.flatnonzero(ok)  # lost links are not emitted

    def pick(values: np.ndarray) -> np.ndarray:
        return values if keep is None else values[keep]

    n_out = n if keep is None else len(keep)
    cols = _base_columns(rows if keep is None else rows.take(keep), dev, dataset)
    if dev.power_formula is not None:
        cols["rx_power_dbm"] = pa.array(pick(q["rx_power_dbm"]).astype(np.float32))
        cols["fp_power_dbm"] = pa.array(pick(q["fp_power_dbm"]).astype(np.float32))
    cols["noise_std"] = pa.array(pick(q["noise_std"]).astype(np.float32))
    if cfg.store_cir:
        cols["cir_re"] = _cir_column(pick(cir_re))
        cols["cir_im"] = _cir_column(pick(cir_im)) if cir_im is not None else pa.nulls(n_out, type=pa.list_(pa.float32()))
        cols["cir_period_ns"] = pa.array(np.full(n_out, dev.cir_period_ns, dtype=np.float32))
    cols["fp_index"] = pa.array(pick(q["fp_index"]).astype(np.float32))
    cols["diag"] = _diag_column(dev, {k: pick(v) for k, v in q.items()}, n_out)
    truth = {
        "truth_first_path_index": res["f0"],
        "truth_toa_error_m": toa_err,
        "truth_toa_error_initiator_m": res["toa_err_a"],
        "truth_toa_error_responder_m": res["toa_err_b"],
        "truth_rx_power_dbm": res["rx_dbm"],
        "truth_fp_power_dbm": res["fp_dbm"],
        "truth_snr_db": res["snr_db"],
        "truth_direct_attenuation_db": res["direct_att_db"],
        "truth_direct_excess_delay_m": res["direct_excess_m"],
        "truth_crossing_lead_taps": np.full(n, crossing_lead_taps(dev)),
        **truth_fx,
    }
    measured = rows.true_distance_m + toa_err + off
    return _finish(cols, measured, truth, skipped, keep)


def _cir_block(links, dev, rng, cfg, materials, repeats, cir_re, cir_im):
    n_links = len(links)
    extra = links.extra or {}
    ch = propagate(
        links.true_distance_m,
        links.condition,
        dev.centre_freq_hz,
        rng,
        config=cfg.channel,
        horizontal_distance_m=links.horizontal_distance_m,
        height_a_m=links.anchor_height_m,
        height_b_m=links.tag_height_m,
        thickness_m=extra.get("obstacle_thickness_m"),
        ray_floor_gain=ray_floor_gain(dev),
        materials=materials,
    )
    src = np.repeat(np.arange(n_links), repeats)
    n = len(src)
    # the channel is drawn per link; with toa.first_path_per_frame the buffer position is
    # drawn per frame (each repeat), so the CIR is rendered per row from the link's rays
    rch = _repeat_channel(ch, src) if dev.toa.first_path_per_frame and repeats > 1 else ch
    f0_link = _first_path_draw(dev, rch.n, rng)
    if dev.toa.peak_alignment > 0:  # acquisition locks (partly) on the strongest ray
        f0_link = f0_link - dev.toa.peak_alignment * _strongest_excess_taps(rch, dev.cir_period_s)
    # only taps from `first` on can hold signal (render_cir_window); all tones share it
    if dev.cir_kind == "energy":
        windows = [
            render_cir_window(rch, dev, f0_link, n_taps=dev.cir_taps, freq_offset_hz=f)
            for f in (dev.fsk_tone_offsets_hz or (0.0,))
        ]
        first = windows[0][0]
        clean = [w for _, w in windows]
    else:
        first, clean = render_cir_window(rch, dev, f0_link, n_taps=dev.cir_taps)
    if rch is not ch:  # rendered per row already
        src_r, repeats = np.arange(n), 1
    else:
        src_r = src
    f0 = f0_link[src_r]
    sd = np.sqrt(noise_power_mw(dev) / 2.0)
    taps_n = dev.cir_taps
    # first direction: the full noisy buffer, in float32 planes (noisy_planes); coherent
    # chips write it straight into the output rows
    planes = None
    floor_sd = None
    acc = dev.accumulator  # validated: complex baseband with a power formula
    row_sd = None
    extra_sd = None  # the floor (and self-noise) added on top of the thermal noise
    if dev.cir_kind == "energy":
        signal_floor_std(dev, np.zeros(0))  # raises if a floor is configured for an energy CIR
        clean_r = [c[src_r] for c in clean] if repeats > 1 else clean
        energy = np.zeros((n, taps_n), dtype=np.float32)
        for c in clean_r:  # mean energy of the tones (energy_samples), accumulated in place
            for plane in noisy_planes(c, first, taps_n, sd, rng):
                energy += np.square(plane, out=plane)
        energy /= len(clean_r)
        stat, mag = energy, np.sqrt(energy)
    else:
        clean_r = clean[src_r] if repeats > 1 else clean
        out = [cir_re, cir_im] if cir_im is not None else [cir_re] if cir_re is not None else None
        peak_r = _row_max(np.abs(clean_r))
        self_sd = None
        if acc is None:
            planes = noisy_planes(clean_r, first, taps_n, sd, rng, out=out)
        else:  # the accumulator model: per-row symbols, noises, colours and DC
            rx_mw = (ch.power_gain() * tx_power_mw(dev))[src] if acc.agc_knee_dbm is not None else None
            acc_sym, acc_avail, acc_scale, row_sd, dc = _accumulate(dev, clean_r, sd, rng, rx_power_mw=rx_mw)
            self_sd = self_noise_std(acc, peak_r, acc_sym)
            noises = [(row_sd, acc.noise_filter("thermal"))]
            if self_sd is not None:
                noises.append((self_sd, acc.noise_filter("self")))
            planes = accumulator_planes(clean_r, first, taps_n, noises, dc, rng, out=out)
        floor_sd = extra_sd = signal_floor_std(dev, peak_r)
        if self_sd is not None:  # the second direction sees it as one more white noise
            extra_sd = self_sd if floor_sd is None else np.sqrt(floor_sd**2 + self_sd**2)
        if floor_sd is not None:  # signal-dependent floor (link.cir_dynamic_range_db)
            add_signal_floor(planes, floor_sd, rng)
        if acc is not None and acc.saturation_level is not None:
            acc_sym, acc_scale = _noisy_stop(acc.saturation_level, planes, acc_sym, acc_avail, acc_scale, rng)
        stat = mag = _magnitude(planes)
    det_a = detect_first_path(None, dev, statistic=stat)
    det_b = detect_in_window(
        clean_r, dev, det_a.peak_index, rng, first_tap=first, extra_noise_std=extra_sd, noise_std=row_sd
    )

    # acquisition: the true peak SNR of the link must reach the detection SNR (the
    # noiseless CIR is zero before `first`)
    if dev.cir_kind == "energy":
        clean_peak = _row_max(energy_samples(clean_r))
        snr_db = 10 * np.log10(np.maximum(clean_peak, 1e-300) / noise_power_mw(dev))
    else:
        clean_peak = _row_max(np.abs(clean_r))
        # squared after the log: a floor of 1e-300 would underflow to 0 when squared
        noise_mw = noise_power_mw(dev) if row_sd is None else 2.0 * np.square(row_sd.astype(float))
        snr_db = 20 * np.log10(np.maximum(clean_peak, 1e-150)) - 10 * np.log10(noise_mw)
    ok = det_a.detected & det_b.detected & (snr_db >= dev.link.detection_snr_db)

    T = dev.cir_period_s
    p_tot = ch.power_gain() * tx_power_mw(dev)
    p_dp = np.abs(ch.gain[: ch.n]) ** 2 * tx_power_mw(dev)  # direct rays come first
    with np.errstate(divide="ignore"):
        rx_dbm = (10 * np.log10(p_tot))[src]
        fp_dbm = (10 * np.log10(np.maximum(p_dp, 1e-300)))[src]

    if acc is None:
        scale, rxpacc = _native_scale(dev, n, rng)
    else:
        scale, rxpacc = acc_scale, acc_sym.astype(np.int64)
    q = _diag_quantities(dev, mag, det_a, scale, rxpacc, planes)
    if cir_re is not None:  # the reported CIR in native units
        if dev.cir_kind == "complex_baseband":
            s32 = scale.astype(np.float32)[:, None]
            cir_re *= s32  # in place: these planes are the output rows
            cir_im *= s32
            if acc is not None and acc.quantise:  # ACC_MEM holds integers (DW1000 UM 7.2.38)
                np.rint(cir_re, out=cir_re)
                np.rint(cir_im, out=cir_im)
        else:
            reported = _reported_cir(dev, stat if dev.cir_kind == "energy" else planes[0])
            np.multiply(reported, scale[:, None], out=cir_re, casting="same_kind")
    per_row = {
        "ok": ok,
        "f0": f0,
        "toa_err_a": (det_a.toa_index - f0) * T * SPEED_OF_LIGHT_M_S,
        "toa_err_b": (det_b.toa_index - f0) * T * SPEED_OF_LIGHT_M_S,
        "snr_db": snr_db,
        "rx_dbm": rx_dbm,
        "fp_dbm": fp_dbm,
        "direct_att_db": ch.direct_attenuation_db[src],
        "direct_excess_m": ch.direct_excess_delay_s[src] * SPEED_OF_LIGHT_M_S,
    }
    return per_row, q
