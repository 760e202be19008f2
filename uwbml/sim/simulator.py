"""The measurement simulator: scene + channel + device (+ effects) -> data-contract rows.

:func:`simulate_links` is the in-memory kernel (one device, one batch of links);
:func:`run_simulation` shards a whole configured run to parquet, deterministic
per shard (seeded by ``(seed, device, shard index)``) and resumable.
"""

from __future__ import annotations

import contextlib
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from ..channel.link import LinkChannel, check_distances, propagate
from ..channel.obstacles import load_materials
from ..channel.pathloss import SPEED_OF_LIGHT_M_S
from ..devices import DeviceProfile, get_device
from ..distributed import worker_threads
from ..errors import ConfigError, SimulationError
from ..rng import RNGLike, as_generator, child_seed, noise_backend
from .accumulator import (
    accumulator_planes,
    draw_quantiles,
    gain_compression,
    native_noise_std,
    per_symbol_scale,
    self_noise_std,
    symbols_accumulated,
    symbols_available,
)
from .cir import (
    add_signal_floor,
    crossing_lead_taps,
    detect_first_path,
    detect_in_window,
    energy_samples,
    noise_power_mw,
    noisy_planes,
    ray_floor_gain,
    render_cir_window,
    signal_floor_std,
    tx_power_mw,
)
from .config import SimulationConfig
from .effects import apply_effects, build_effects
from .empirical import draw_range_errors
from .heap import retain_freed_heap
from .links import LinkBatch

__all__ = ["SimResult", "simulate_links", "expand_repeats", "scene_batch", "run_simulation"]


@dataclass
class SimResult:
    """Rows of one simulated batch and what was not emitted."""

    table: pa.Table
    skipped: dict[str, int]


def expand_repeats(links: LinkBatch, repeats: int, interval_s: float = 0.2) -> tuple[LinkBatch, np.ndarray]:
    """Repeat every link ``repeats`` times (time advancing by ``interval_s``).

    Returns the expanded batch and, per row, the index of its source link.
    """
    src = np.repeat(np.arange(len(links)), repeats)
    rep = np.tile(np.arange(repeats), len(links))
    out = links.take(src)
    return out.with_(time_s=out.time_s + rep * interval_s), src


def _native_scale(device: DeviceProfile, n: int, rng: np.random.Generator):
    pf = device.power_formula
    if pf is None:
        return np.full(n, device.cir_native_scale), None
    rxpacc = pf.rxpacc + (rng.integers(-pf.rxpacc_jitter, pf.rxpacc_jitter + 1, size=n) if pf.rxpacc_jitter else 0)
    rxpacc = np.broadcast_to(np.asarray(rxpacc), (n,)).astype(np.int64)
    return rxpacc * 10.0 ** (pf.a_db / 20.0), rxpacc


def _diag_quantities(device, mag, det, scale, rxpacc, planes=None) -> dict[str, np.ndarray]:
    """Native diagnostics from the CIR magnitude ``mag`` (n, taps) and the detection.

    ``mag`` is ``|samples|``, or the envelope ``sqrt(energy)`` that energy
    detectors report (see :func:`_reported_cir`); ``planes`` ([re, im]) give
    the phase of a complex CIR.
    """
    n, taps_n = mag.shape
    r = np.arange(n)
    kind = device.cir_kind
    # FP_INDEX is the leading edge (threshold crossing); the constant lead to the
    # path itself is what the antenna-delay calibration absorbs
    fp = det.crossing_index
    fl = np.clip(np.floor(fp).astype(np.int64), 0, taps_n - 4)
    amps = [mag[r, fl + k] * scale for k in (1, 2, 3)]
    q: dict[str, np.ndarray] = {
        "fp_index": fp,
        "fp_ampl1": amps[0],
        "fp_ampl2": amps[1],
        "fp_ampl3": amps[2],
        "noise_std": (np.sqrt(det.noise_mean) if kind == "energy" else det.noise_level) * scale,
        "peak_amp": det.peak_value * scale,
        "peak_index": det.peak_index.astype(float),
        "le_amp": mag[r, np.clip(det.le_tap, 0, taps_n - 1)] * scale,
    }
    # power from the leading edge on: (mag * scale)^2 summed = scale^2 * sum of mag^2
    start = np.clip(fl - 3, 0, taps_n - 1)
    cpow_native = _tail_sums(np.square(mag), start) * scale**2
    pf = device.power_formula
    if pf is not None:
        N2 = rxpacc.astype(float) ** 2
        C = cpow_native / 2.0**pf.quant_bits
        q["cir_power"] = C
        q["rxpacc"] = rxpacc.astype(float)
        with np.errstate(divide="ignore"):
            q["rx_power_dbm"] = 10 * np.log10(C * 2.0**pf.quant_bits / N2) - pf.a_db
            q["fp_power_dbm"] = 10 * np.log10((amps[0] ** 2 + amps[1] ** 2 + amps[2] ** 2) / N2) - pf.a_db
    else:
        q["cir_power"] = cpow_native
    if planes is not None and len(planes) == 2:
        t = np.clip(np.round(fp).astype(np.int64) + 1, 0, taps_n - 1)
        q["poa_rad"] = np.arctan2(planes[1][r, t], planes[0][r, t])
    return q


def _tail_sums(values: np.ndarray, start: np.ndarray) -> np.ndarray:
    """``values[i, start[i]:].sum()`` for every row, accumulated in float64 (``start < n_cols``)."""
    n, m = values.shape
    bounds = np.empty(2 * n, dtype=np.int64)
    bounds[0::2] = np.arange(n) * m + start
    bounds[1::2] = np.arange(1, n + 1) * m
    # reduceat sums [bounds[j], bounds[j+1]): even j are the tails, odd j the next row's head
    return np.add.reduceat(values.reshape(-1), bounds[:-1], dtype=np.float64)[0::2]


def _diag_column(device: DeviceProfile, quantities: dict[str, np.ndarray], n: int) -> pa.Array:
    specs = [s for s in device.diagnostics if s.quantity in quantities]
    k = len(specs)
    # the k names repeated per row, gathered by index in Arrow (10x a tiled object array)
    keys = pa.array([s.name for s in specs], type=pa.string()).take(pa.array(np.tile(np.arange(k), n)))
    vals = np.stack([quantities[s.quantity] for s in specs], axis=1).astype(np.float64).ravel() if k else np.zeros(0)
    offsets = pa.array(np.arange(n + 1, dtype=np.int32) * k, type=pa.int32())
    return pa.MapArray.from_arrays(offsets, keys, pa.array(vals, type=pa.float64()))


def _cir_column(values: np.ndarray) -> pa.Array:
    n, taps_n = values.shape
    # zero-copy for the C-contiguous float32 buffers the CIR pipeline writes
    flat = pa.array(np.ascontiguousarray(values, dtype=np.float32).reshape(-1), type=pa.float32())
    offsets = pa.array(np.arange(n + 1, dtype=np.int32) * taps_n, type=pa.int32())
    return pa.ListArray.from_arrays(offsets, flat)


def _base_columns(links: LinkBatch, device: DeviceProfile, dataset: str) -> dict[str, pa.Array]:
    n = len(links)
    d = links.true_distance_m
    return {
        "dataset": pa.repeat(pa.scalar(dataset, pa.string()), n),
        "session": pa.array(links.session.astype(object), type=pa.string()),
        "epoch": pa.array(links.epoch.astype(np.int64)),
        "time_s": pa.array(links.time_s.astype(np.float64)),
        "device": pa.repeat(pa.scalar(device.id, pa.string()), n),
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


def _effects_offsets(effects, links, device, rng, n):
    if not effects:
        return np.zeros(n), {"truth_effects": np.full(n, "", dtype=object)}
    return apply_effects(effects, links, device, rng)


def _finish(cols: dict, measured: np.ndarray, truth: dict, skipped: dict, keep: np.ndarray | None = None) -> SimResult:
    """Table from ``cols`` plus the measured range and truth columns.

    With ``keep`` (indices of the emitted rows), ``measured`` and ``truth``
    cover every simulated row and are subset here; ``cols`` are already subset.
    """
    neg = measured < 0
    if neg.any():
        # a chip can report a negative range; the contract stores distances >= 0
        skipped["negative_range_clipped_to_0"] = int(neg.sum())
        measured = np.where(neg, 0.0, measured)
    cols["measured_distance_m"] = pa.array(measured if keep is None else measured[keep])
    for k, v in truth.items():
        arr = np.asarray(v) if keep is None else np.asarray(v)[keep]
        cols[k] = pa.array(arr.astype(object) if arr.dtype.kind in "US" else arr)
    return SimResult(table=pa.table(cols), skipped=skipped)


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
    """Simulate every link (``repeats`` times) through one device.

    Parameters
    ----------
    links : LinkBatch
    device : DeviceProfile or id
    rng : Generator, int or None
    config : SimulationConfig, optional
        Mode, channel, effects, CIR storage (defaults: CIR mode, office LOS).
    effects : list of RangeEffect, optional
        Overrides ``config.effects``.
    repeats : int
        Measurements per link; the channel is drawn once per link unless
        ``config.fresh_channel_per_repeat``.
    materials : dict of str -> Material, optional
        Obstacle materials (default: ``configs/obstacles/materials.yaml``).
    n_threads : int, optional
        Threads for the CIR pipeline (default: the CPUs this process may use,
        at most 8).  The output does not depend on it: the links are processed
        in fixed blocks of :data:`BLOCK_ROWS` rows, each with its own random
        stream spawned from ``rng``.

    Returns
    -------
    SimResult
        Data-contract table (lost links are not emitted; they are counted in
        ``skipped``).
    """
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


#: rows per block of the CIR pipeline: small enough for its arrays (3 MB of CIR for 384
#: DW1000 rows) to stay in cache, large enough that per-call overhead and GIL hand-offs
#: between threads stay small.  Blocks are independent (each has its own random stream),
#: so they can run on several threads.  Changing it changes which random numbers a row
#: gets, not their distribution.
BLOCK_ROWS = 384


def _default_threads() -> int:
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cpus = os.cpu_count() or 1
    return max(1, min(cpus, 8))


def _simulate_cir(links, dev, rng, cfg, effects, repeats, interval_s, dataset, materials=None, n_threads=None) -> SimResult:
    """CIR mode: blocks of links through :func:`_cir_block`, then effects and the table."""
    check_distances(links.true_distance_m)  # before the blocks, so the row named is the batch's
    retain_freed_heap()  # the blocks' temporaries reuse freed pages instead of faulting in new ones
    if not materials:  # resolved once for all blocks (what propagate would load for each)
        materials = load_materials(cfg.channel.materials_file)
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
            links.take(slice(a, b)), dev, streams[k], cfg, materials, repeats,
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
    """Channel, CIR, noise and detection of both TWR directions for one block of links.

    Writes the reported CIR (native units) into ``cir_re`` / ``cir_im`` (views
    of this block's output rows, or None) and returns two dicts of per-row
    arrays: truth and detection quantities, and the diagnostics
    (:func:`_diag_quantities`).
    """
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
        clean_peak = peak_r  # the noiseless CIR is not changed by the noise or the detection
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


def _first_path_draw(dev: DeviceProfile, n: int, rng: np.random.Generator) -> np.ndarray:
    """Buffer index of each link's true first path: uniform over ``toa.first_path_index``, or
    from the quantile table ``toa.first_path_index_quantiles`` when the profile has one."""
    if dev.toa.first_path_index_quantiles is not None:
        return draw_quantiles(dev.toa.first_path_index_quantiles, n, rng)
    return rng.uniform(*dev.toa.first_path_index, size=n)


def _repeat_channel(ch: LinkChannel, src: np.ndarray) -> LinkChannel:
    """The channel with link ``src[i]``'s rays copied to row ``i`` (a static channel seen in
    several frames)."""
    order = np.argsort(ch.row, kind="stable")
    count = np.bincount(ch.row, minlength=ch.n)
    start = np.r_[0, np.cumsum(count)[:-1]]
    per_row = count[src]
    row = np.repeat(np.arange(len(src)), per_row)
    within = np.arange(per_row.sum()) - np.repeat(np.r_[0, np.cumsum(per_row)[:-1]], per_row)
    idx = order[start[src][row] + within]
    return LinkChannel(
        n=len(src), row=row, delay_s=ch.delay_s[idx], gain=ch.gain[idx], kind=ch.kind[idx],
        distance_m=ch.distance_m[src], tof_s=ch.tof_s[src], direct_excess_delay_s=ch.direct_excess_delay_s[src],
        direct_attenuation_db=ch.direct_attenuation_db[src], direct_present=ch.direct_present[src],
    )


def _strongest_excess_taps(ch, period_s: float) -> np.ndarray:
    """Per link, the delay of its strongest ray after the geometric time of flight, in taps
    (0 for a link without rays)."""
    p = np.abs(ch.gain) ** 2
    order = np.lexsort((-p, ch.row))  # by link, strongest ray first
    rows, first = np.unique(ch.row[order], return_index=True)
    idx = order[first]
    out = np.zeros(ch.n)
    out[rows] = (ch.delay_s[idx] - ch.tof_s[rows]) / period_s
    return out


def _accumulate(dev: DeviceProfile, clean: np.ndarray, thermal_sd: float, rng: np.random.Generator, *,
                rx_power_mw: np.ndarray | None = None):
    """The :class:`~uwbml.devices.profile.AccumulatorModel` of each row.

    Returns the symbols accumulated (RXPACC, float), the symbols offered, the
    native scale ``N s`` (native units per sqrt(mW)), the noise std per
    quadrature and the DC offset (complex, or None), both in sqrt(mW).
    ``rx_power_mw`` (per row) is what the gain control (``agc_knee_dbm``) sees.
    """
    acc, pf = dev.accumulator, dev.power_formula
    s0 = per_symbol_scale(pf, acc)
    if acc.agc_knee_dbm is not None and rx_power_mw is not None:
        s0 = s0 * gain_compression(rx_power_mw, acc.agc_knee_dbm)
    n = clean.shape[0]
    # the largest component of one symbol's clean CIR decides when accumulation saturates
    comp = _row_max(np.maximum(np.abs(clean.real), np.abs(clean.imag))) * s0
    available = symbols_available(pf, acc, n, rng)
    nsym = symbols_accumulated(comp, available, acc.saturation_level)
    scale = nsym * s0
    row_sd = native_noise_std(acc, nsym, rng, thermal_native=thermal_sd * scale) / scale
    dc = None
    if any(acc.dc_per_symbol) or acc.dc_spread_per_symbol > 0:
        d = complex(*acc.dc_per_symbol) + acc.dc_spread_per_symbol * (
            rng.standard_normal(n) + 1j * rng.standard_normal(n)
        )
        dc = d / s0  # N d native units = N s0 (d / s0): the same in sqrt(mW) for every N
    return nsym, available, scale, row_sd, dc


def _noisy_stop(level: float, planes: list[np.ndarray], nsym: np.ndarray, available: np.ndarray, scale: np.ndarray,
                rng: np.random.Generator):
    """Stop the accumulation where the *noisy* accumulator crosses the saturation level.

    :func:`~uwbml.sim.accumulator.symbols_accumulated` stops where the clean CIR
    reaches ``level``; the chip sees its noisy accumulator, whose largest
    component therefore ends in ``[level, level + one symbol's increment)``.
    For every row that stopped early or whose noisy maximum ``m`` (native)
    already crossed the level, the native scale -- and RXPACC with it -- is
    multiplied by ``(level + u m / N) / m`` (``u`` uniform; at most up to the
    symbols offered).  The factor is the noise's share of the peak (about
    1 %), so the CIR's signal-to-noise ratio is kept (thermal noise would
    grow as the square root: a 0.5 % difference).  ``planes`` (sqrt(mW)) are
    read, not changed; returns the new symbols and native scale.
    """
    m = _row_max(np.maximum(np.abs(planes[0]), np.abs(planes[1]))) * scale
    stopped = (m >= level) | (nsym < available)
    with np.errstate(divide="ignore", invalid="ignore"):
        target = level + rng.random(len(m)) * m / nsym
        factor = np.where(stopped & (m > 0), target / m, 1.0)
    factor = np.minimum(factor, available / nsym)
    return np.maximum(np.round(nsym * factor), 1.0), scale * factor


def _magnitude(planes: list[np.ndarray]) -> np.ndarray:
    """``|re + j im|`` (or ``|x|``) of float32 planes (sqrt of the sum of squares: ~3x
    faster than ``np.hypot``; CIR values are far from float32 under/overflow)."""
    if len(planes) == 1:
        return np.abs(planes[0])
    re, im = planes
    mag = np.square(re)
    mag += np.square(im)
    return np.sqrt(mag, out=mag)


def _row_max(values: np.ndarray) -> np.ndarray:
    """Maximum of every row (0 for rows of an empty window)."""
    return values.max(axis=1) if values.shape[1] else np.zeros(values.shape[0])


def _reported_cir(dev: DeviceProfile, samples: np.ndarray) -> np.ndarray:
    """What the chip writes to its CIR buffer.

    RF-sampling chips: the real waveform.  Energy-detection chips: the envelope
    ``sqrt(mean tone energy)`` -- a real, non-negative amplitude, which is how
    P3 treats the 3db CIR (absolute value of a real CIR).  The detector itself
    runs on the energy samples.
    """
    return np.sqrt(samples) if dev.cir_kind == "energy" else samples


def scene_batch(cfg: SimulationConfig, rng: RNGLike = None) -> LinkBatch:
    """The links of the configured scene with the configured conditions."""
    from .scene import (
        assign_nlos_fraction,
        check_link_distances,
        load_scene,
        scene_from_dict,
        scene_links,
    )

    rng = as_generator(rng)
    scene = scene_from_dict(cfg.scene, source="<config scene>") if isinstance(cfg.scene, dict) else load_scene(cfg.scene)
    links = scene_links(scene, rng)
    check_link_distances(scene, links)
    if cfg.nlos_fraction is not None:
        links = assign_nlos_fraction(links, cfg.nlos_fraction.q, rng, materials=cfg.nlos_fraction.materials)
    if cfg.condition is not None:
        links = links.with_(condition=np.full(len(links), cfg.condition, dtype=object).astype(str))
    elif cfg.conditions:
        names = np.array([c for c, _ in cfg.conditions])
        w = np.array([float(x) for _, x in cfg.conditions])
        if np.any(w < 0) or w.sum() <= 0:
            raise SimulationError(f"conditions weights must be >= 0 and not all zero, got {w.tolist()}")
        links = links.with_(condition=rng.choice(names, size=len(links), p=w / w.sum()))
    return links


@dataclass(frozen=True)
class _ShardJob:
    """What every shard of one :func:`run_simulation` shares (sent once to each dask worker)."""

    cfg: SimulationConfig
    effects: list
    writer: object  # the client's ShardWriter: workers write through it, never re-open the folder
    noise_backend: str


class _QueuedWrites:
    """The writer side of a :class:`_ShardJob` in a serial run: shards go to a background
    writer (:class:`~uwbml.io.parquet.BackgroundShardWriter`), the same files and manifest."""

    def __init__(self, background):
        self.background = background

    def has_shard(self, index: int) -> bool:
        return self.background.writer.has_shard(index)

    def write_shard(self, index, table, *, seed=None, skipped=None) -> None:
        self.background.submit(index, table, seed=seed, skipped=skipped)  # its entry: in the manifest


def _simulate_shard(job: _ShardJob, unit: tuple[int, str, int, LinkBatch]) -> dict | None:
    """Shard ``unit = (index, device, chunk, links)`` of ``job``, written; its manifest entry.

    Seeded by ``(seed, device, chunk)`` only, so it is the same bytes in any process and in
    any order.  A shard already written (the retry of a unit whose worker died after the
    write) is left as it is.
    """
    i, dev_id, k, links = unit
    cfg = job.cfg
    if noise_backend() != job.noise_backend:
        raise ConfigError(f"this process resolves the noise backend to {noise_backend()!r}, the run to "
                          f"{job.noise_backend!r} (recorded in the manifest): the shards would differ. Give "
                          "every dask worker the same extras (torch) and UWBML_NOISE_BACKEND as the client")
    if job.writer.has_shard(i):
        return None
    seed = child_seed(cfg.seed, dev_id, k)
    res = simulate_links(
        links,
        dev_id,
        as_generator(seed),
        config=cfg,
        effects=job.effects,
        repeats=cfg.repeats,
        interval_s=0.2,
        dataset="sim",
        n_threads=worker_threads(),
    )
    return job.writer.write_shard(i, res.table, seed=[int(x) for x in seed.entropy] if isinstance(seed.entropy, list) else int(seed.entropy), skipped=res.skipped)


def run_simulation(cfg: SimulationConfig, out_dir: str | Path, *, progress: bool = True, scheduler=None) -> dict:
    """Simulate a configured run into sharded parquet under ``out_dir``.

    Work is split into shards of about ``cfg.shard_rows`` rows per device;
    shard ``i`` of device ``d`` is seeded by ``(cfg.seed, d, i)`` only, so a run
    can resume (existing valid shards are skipped) and shards can be
    generated in any order or process.

    Parameters
    ----------
    cfg : SimulationConfig
    out_dir : str or path-like
        Dataset folder (new, or a run of the same config to resume).  With a
        ``scheduler`` every worker writes its shards there: on several machines it must
        be a shared filesystem with ``flock`` (docs/scaling.md).
    progress : bool
        A tqdm bar (measurements) on stderr.
    scheduler : None, "local", "local:N", address or distributed.Client
        Where the shards run (:mod:`uwbml.distributed`): None in this process; otherwise
        on a dask cluster, one shard per unit.  The dataset is byte-identical either way.

    Returns
    -------
    dict
        The manifest.
    """
    from ..distributed import executor
    from ..io import ShardWriter
    from ..io.parquet import BackgroundShardWriter

    links = scene_batch(cfg, child_seed(cfg.seed, "scene"))
    links_per_shard = max(1, cfg.shard_rows // cfg.repeats)
    n_chunks = int(np.ceil(len(links) / links_per_shard))
    plan = [(dev, k) for dev in cfg.devices for k in range(n_chunks)]
    backend = noise_backend()
    writer = ShardWriter(
        out_dir,
        dataset_name=cfg.name,
        # the noise backend changes the noise draws (not the rest): recorded, and a resume on
        # another backend is refused by the writer (its meta differs)
        meta={"config": cfg.model_dump(mode="json"), "noise_backend": backend},
        n_shards=len(plan),
    )

    def chunk(k: int) -> slice:
        return slice(k * links_per_shard, min(len(links), (k + 1) * links_per_shard))

    try:
        todo = [(i, dev, k) for i, (dev, k) in enumerate(plan) if not writer.has_shard(i)]
        done_meas = sum((chunk(k).stop - chunk(k).start) * cfg.repeats for _, k in plan) - sum(
            (chunk(k).stop - chunk(k).start) * cfg.repeats for _, _, k in todo)
        effects = build_effects(list(cfg.effects))
        # the links of a shard travel with its unit (a generator: only the shards in flight exist)
        units = ((i, dev, k, links.take(np.arange(chunk(k).start, chunk(k).stop))) for i, dev, k in todo)
        with executor(scheduler) as ex, contextlib.ExitStack() as writes:
            if ex.distributed:  # each worker writes its own shards (through the pickled writer)
                job = _ShardJob(cfg, effects, writer, backend)
            else:  # shard k is compressed, written and hashed on a thread while shard k+1 is computed
                background = writes.enter_context(BackgroundShardWriter(writer, threads=1, max_pending=1))
                job = _ShardJob(cfg, effects, _QueuedWrites(background), backend)
            ex.map(_simulate_shard, units, shared=job, progress=progress, desc=f"simulate {cfg.name}", unit="meas",
                   weights=[(chunk(k).stop - chunk(k).start) * cfg.repeats for _, _, k in todo], initial=done_meas,
                   total=len(cfg.devices) * len(links) * cfg.repeats)
        manifest = writer.manifest
        missing = sorted(set(range(len(plan))) - {int(e["index"]) for e in manifest["shards"]})
        if missing:  # every unit returned: a shard that is not listed was taken out under us
            raise SimulationError(f"{out_dir}: shards {missing[:10]} are not in the manifest after the run wrote "
                                  "them (another process writing into the same folder?); rerun to redo them")
    except BaseException:
        # nothing written: leave no manifest that would block the corrected rerun on this folder
        # (written shards stay, and a rerun resumes after them)
        writer.discard_if_empty()
        raise
    return manifest
