"""Throughput of the CIR simulator, end to end, against a memory write of its output and a per-path Python loop.

Prints one JSON object on stdout (progress bars go to stderr)::

    python benchmarks/bench_simulate.py                   # DW1000, 40k measurements
    python benchmarks/bench_simulate.py --threads 1       # on one thread
    python benchmarks/bench_simulate.py --device dw3000 --n 20000
    python benchmarks/bench_simulate.py --profile         # + exclusive seconds per stage
    python benchmarks/bench_simulate.py --stream 200000   # + 2e5 CIRs to parquet shards, same run

What one *measurement* is in the main mode: a fresh 802.15.4a channel
realisation (``office_los`` environment, direct path, diffuse S-V rays, ground
ray), pulse shaping onto the device's CIR grid (1016 taps for the DW1000),
receiver noise, leading-edge TOA estimation of both directions of a TWR
exchange, and the data-contract row with its CIR stored
(:func:`uwbml.sim.simulator.simulate_links` with ``store_cir=True``).  Links are
LOS, 1 to 10 m, one measurement per link.  The simulator uses as many threads
as the process has CPUs (at most 8) unless ``--threads`` says otherwise (the
output does not depend on it); ``n_threads`` in the output says which.

``memcpy_cirs_per_s`` is the limit the generator is held against: the rate at
which this process, on one thread, allocates fresh numpy arrays of the sizes of
*every buffer of the table a batch returned* -- the float32 ``cir_re`` /
``cir_im`` values (8128 bytes per DW1000 row), the float64 / int64 / bool
columns, the string, list and map offsets and the validity bitmaps, 8.5 kB per
DW1000 row in all -- and fills them with ``numpy.copyto`` from that table's
buffers.  It is measured right after each timed batch, in the same run, so
the machine's load weighs on both (the best of :data:`MEMORY_WRITE_REPEATS`
writes per batch, each into freshly allocated arrays); ``cirs_per_s_vs_memcpy`` is
``cirs_per_s / memcpy_cirs_per_s``.  ``memfill_cirs_per_s`` is the same
allocation filled with a constant instead (a pure write, no read).
``peak_rss_mb`` includes these copies of one batch's output (~85 MB for 10k DW1000 rows).
``cpu_us_per_cir`` is the process's CPU time (user + system, all threads) per
measurement during the timed calls: on a machine shared with other jobs it
moves much less than the wall-clock rates.

``reference_loop_cirs_per_s`` times the straightforward implementation of the
same measurement (:func:`reference_measurements`): the channel rays come from
the same :func:`uwbml.channel.link.propagate`, then for every measurement a
Python loop over its rays adds each sampled pulse to the CIR, noise is added
and the threshold crossing is searched, once per TWR direction.  It builds no
table, so ``speedup`` is a lower bound.

``--stream N`` first writes N CIRs the way :func:`uwbml.sim.simulator.run_simulation`
does (shards of ``--shard-rows`` rows, each seeded by ``(seed, device, shard)``
and written through :class:`uwbml.io.ShardWriter`) into a temporary directory
that is deleted afterwards unless ``--keep``, then runs the in-memory
measurement above in the same process; ``stream_vs_memory`` is
``stream_cirs_per_s / cirs_per_s``.  With ``--writers K`` (K >= 1, default 1)
the shards are written by :class:`uwbml.io.parquet.BackgroundShardWriter` on K
threads while the next shard is simulated (same files, byte for byte);
``--writers 0`` writes each shard before simulating the next (``run_simulation``
writes on one background thread, at most one shard waiting: ``--writers 1``
with one shard less in memory).  ``stream_peak_rss_mb`` is read before the in-memory
part starts, so it is the streaming part's peak.
"""

from __future__ import annotations

import argparse
import functools
import inspect
import json
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
from collections import defaultdict
from importlib import import_module

import numpy as np
from tqdm.auto import tqdm

from uwbml.channel.link import propagate
from uwbml.channel.pathloss import SPEED_OF_LIGHT_M_S
from uwbml.devices import get_device
from uwbml.rng import as_generator, child_seed
from uwbml.sim import cir as cir_mod
from uwbml.sim import simulator
from uwbml.sim.config import SimulationConfig
from uwbml.sim.links import LinkBatch

#: distances of the benchmark links (m)
DISTANCE_RANGE_M = (1.0, 10.0)
#: the memory write of each batch's output is timed this many times; the best counts (the limit)
MEMORY_WRITE_REPEATS = 3

#: stages timed by ``--profile``: (stage, function name, modules that may hold a reference to
#: it); names a module lacks are skipped, so the same list profiles older code too
PROFILE_TARGETS = [
    ("generate_sv", "generate_sv", ("uwbml.channel.link",)),
    ("generate_sv", "sv_rays", ("uwbml.channel.link",)),
    ("propagate (excl. generate_sv)", "propagate", ("uwbml.sim.simulator",)),
    ("render_cir", "render_cir_window", ("uwbml.sim.cir", "uwbml.sim.simulator")),
    ("render_cir", "render_cir", ("uwbml.sim.cir", "uwbml.sim.simulator")),
    ("add_noise", "add_noise", ("uwbml.sim.cir", "uwbml.sim.simulator")),
    ("add_noise", "noisy_planes", ("uwbml.sim.cir", "uwbml.sim.simulator")),
    ("detect_first_path", "_magnitude", ("uwbml.sim.simulator",)),
    ("detect_first_path", "detect_first_path", ("uwbml.sim.cir", "uwbml.sim.simulator")),
    ("detect_in_window (excl. nested)", "detect_in_window", ("uwbml.sim.simulator",)),
    ("energy_samples", "energy_samples", ("uwbml.sim.cir", "uwbml.sim.simulator")),
    ("_diag_quantities", "_diag_quantities", ("uwbml.sim.simulator",)),
    ("_cir_column", "_cir_column", ("uwbml.sim.simulator",)),
    ("_diag_column", "_diag_column", ("uwbml.sim.simulator",)),
    ("_base_columns", "_base_columns", ("uwbml.sim.simulator",)),
    ("effects", "_effects_offsets", ("uwbml.sim.simulator",)),
    ("_finish (table)", "_finish", ("uwbml.sim.simulator",)),
    ("per-block rest (SNR, powers, CIR scaling)", "_cir_block", ("uwbml.sim.simulator",)),
    ("simulate_links rest", "simulate_links", ("uwbml.sim.simulator",)),
]


# ---- links ------------------------------------------------------------------------
def benchmark_links(n: int, rng: np.random.Generator, condition: str = "los") -> LinkBatch:
    """``n`` anchor-tag links at uniform distances in :data:`DISTANCE_RANGE_M`, both nodes 1 m high."""
    d = rng.uniform(*DISTANCE_RANGE_M, size=n)
    anchor = np.tile([0.0, 0.0, 1.0], (n, 1))
    tag = np.column_stack([d, np.zeros(n), np.ones(n)])
    return LinkBatch.from_positions(anchor, tag, condition=condition)


def _cpu_s() -> float:
    """User + system CPU seconds of this process so far (all threads)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _peak_rss_mb() -> float:
    # ru_maxrss is in KiB on Linux, in bytes on macOS
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024.0**2 if sys.platform == "darwin" else 1024.0)


# ---- the straightforward implementation ------------------------------------------------
def _reference_toa(cir: np.ndarray, device, lead_taps: float) -> float:
    """Threshold-crossing TOA (fractional taps) of one CIR, written plainly."""
    toa = device.toa
    mag = np.abs(cir)
    w = min(toa.noise_window, len(cir) // 2)
    noise_sd = np.sqrt(0.5 * np.mean(mag[:w] ** 2))
    peak = int(np.argmax(mag))
    thr = max(toa.noise_threshold_multiple * noise_sd, toa.min_peak_ratio * mag[peak])
    back = int(round(toa.back_search_ns / device.cir_period_ns))
    le = peak
    for k in range(max(peak - back, 1), peak + 1):
        if mag[k] >= thr:
            le = k
            break
    s0, s1 = mag[le - 1], mag[le]
    frac = 1.0
    if s1 > s0 and s0 < thr:
        # as the detector (uwbml.sim.cir): on the amplitude, or on its log
        if getattr(toa, "interpolation", "linear") == "log":
            l0, l1 = np.log(max(s0, 1e-30)), np.log(max(s1, 1e-30))
            frac = (np.log(thr) - l0) / (l1 - l0)
        else:
            frac = (thr - s0) / (s1 - s0)
    return le - 1 + min(max(frac, 0.0), 1.0) + lead_taps


def reference_measurements(links: LinkBatch, device, rng) -> np.ndarray:
    """TWR range errors (m) of ``links``, one Python loop iteration per measurement and ray.

    The channel is the simulator's (:func:`propagate`, same arguments); the
    pulse is evaluated directly (no table), every ray is added on its own,
    and each TWR direction gets its own full noisy CIR.
    """
    rng = as_generator(rng)
    dev = get_device(device)
    ch = propagate(
        links.true_distance_m,
        links.condition,
        dev.centre_freq_hz,
        rng,
        horizontal_distance_m=links.horizontal_distance_m,
        height_a_m=links.anchor_height_m,
        height_b_m=links.tag_height_m,
        ray_floor_gain=cir_mod.ray_floor_gain(dev),
    )
    T, sig, fc, taps_n = dev.cir_period_s, dev.pulse_sigma_s, dev.centre_freq_hz, dev.cir_taps
    W = cir_mod._half_width_taps(dev)
    amp_scale = np.sqrt(cir_mod.tx_power_mw(dev))
    ray_floor = cir_mod.noise_power_mw(dev) * 10.0 ** (-cir_mod.RAY_FLOOR_DB / 10.0)
    noise_sd = np.sqrt(cir_mod.noise_power_mw(dev) / 2.0)
    lead = cir_mod.crossing_lead_taps(dev)
    order = np.argsort(ch.row, kind="stable")
    bounds = np.searchsorted(ch.row[order], np.arange(ch.n + 1))
    errors = np.empty(ch.n)
    for i in range(ch.n):
        f0 = rng.uniform(*dev.toa.first_path_index)
        clean = np.zeros(taps_n, dtype=complex)
        for j in order[bounds[i] : bounds[i + 1]]:
            x = f0 + (ch.delay_s[j] - ch.tof_s[i]) / T
            a = ch.gain[j] * amp_scale * np.exp(-2j * np.pi * fc * ch.delay_s[j])
            if not (0.0 <= x < taps_n) or abs(a) ** 2 < ray_floor:
                continue
            lo, hi = max(0, int(x) - W + 1), min(taps_n, int(x) + W + 1)
            k = np.arange(lo, hi)
            clean[lo:hi] += a * np.exp(-0.5 * ((k - x) * T / sig) ** 2)
        toas = []
        for _direction in range(2):
            noise = noise_sd * (rng.standard_normal(taps_n) + 1j * rng.standard_normal(taps_n))
            toas.append(_reference_toa(clean + noise, dev, lead))
        errors[i] = (0.5 * (toas[0] + toas[1]) - f0) * T * SPEED_OF_LIGHT_M_S
    return errors


# ---- stage profile ------------------------------------------------------------------
class StageTimer:
    """Exclusive wall time per wrapped function (nested wrapped calls are subtracted)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self._stack: list[list[float]] = []
        self._undo: list[tuple[object, str, object]] = []

    def wrap(self, targets) -> None:
        for stage, attr, modules in targets:
            for mod_name in modules:
                mod = import_module(mod_name)
                fn = getattr(mod, attr, None)
                if fn is None or getattr(fn, "_stage_timed", False):
                    continue
                self._undo.append((mod, attr, fn))
                setattr(mod, attr, self._timed(fn, stage))

    def _timed(self, fn, stage):
        @functools.wraps(fn)
        def inner(*args, **kwargs):
            self._stack.append([0.0])
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = time.perf_counter() - t0
                child = self._stack.pop()[0]
                self.seconds[stage] += dt - child
                if self._stack:
                    self._stack[-1][0] += dt

        inner._stage_timed = True
        return inner

    def restore(self) -> None:
        for mod, attr, fn in reversed(self._undo):
            setattr(mod, attr, fn)
        self._undo.clear()


# ---- modes --------------------------------------------------------------------------
def _thread_kwargs(threads: int | None) -> dict:
    """``n_threads=`` for simulate_links when asked for and supported (older code lacks it)."""
    if threads is None or "n_threads" not in inspect.signature(simulator.simulate_links).parameters:
        return {}
    return {"n_threads": threads}


# ---- the memory-write limit -------------------------------------------------------
def _table_buffers(table) -> list[np.ndarray]:
    """Every buffer of every column chunk of ``table`` (values, offsets, validity), as uint8 views."""
    out = []
    for col in table.columns:
        for chunk in col.chunks:
            out.extend(np.frombuffer(b, dtype=np.uint8) for b in chunk.buffers() if b is not None and b.size)
    return out


def memory_write_s(table, repeats: int = MEMORY_WRITE_REPEATS) -> tuple[float, float]:
    """Seconds to allocate fresh arrays of the sizes of ``table``'s buffers and (1) copy the
    buffers into them, (2) fill them with a constant; one thread, the best of ``repeats``
    (each repeat allocates anew)."""
    bufs = _table_buffers(table)
    t_copy = t_fill = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        copies = []
        for b in bufs:
            dst = np.empty_like(b)
            np.copyto(dst, b)
            copies.append(dst)
        t_copy = min(t_copy, time.perf_counter() - t0)
        del copies
        t0 = time.perf_counter()
        fills = []
        for b in bufs:
            dst = np.empty_like(b)
            dst.fill(1)
            fills.append(dst)
        t_fill = min(t_fill, time.perf_counter() - t0)
        del fills
    return t_copy, t_fill


def run_throughput(args) -> dict:
    cfg = SimulationConfig(store_cir=True, devices=(args.device,))
    dev = get_device(args.device)
    rng = np.random.default_rng(args.seed)
    # the stage timer is not thread-safe: profile on one thread
    kw = _thread_kwargs(1 if args.profile else args.threads)
    # warm-up: config loading, crossing-lead calibration, lazy imports
    simulator.simulate_links(benchmark_links(args.warmup, rng), dev, rng, config=cfg, **kw)

    timer = StageTimer() if args.profile else None
    if timer:
        timer.wrap(PROFILE_TARGETS)
    n_batches = int(np.ceil(args.n / args.batch_size))
    batches = [benchmark_links(min(args.batch_size, args.n - k * args.batch_size), rng) for k in range(n_batches)]
    n_rows = 0
    elapsed = copy_s = fill_s = cpu_s = 0.0
    for links in tqdm(batches, desc=f"simulate {args.device}", unit="batch", file=sys.stderr, disable=args.quiet):
        c0, t0 = _cpu_s(), time.perf_counter()
        table = simulator.simulate_links(links, dev, rng, config=cfg, **kw).table
        elapsed += time.perf_counter() - t0
        cpu_s += _cpu_s() - c0
        n_rows += table.num_rows
        if not timer:  # the memory write of this batch's output, right after it (same load)
            dc, df = memory_write_s(table)
            copy_s, fill_s = copy_s + dc, fill_s + df
        del table
    if timer:
        timer.restore()
    out = {
        "device": args.device,
        "environment": cfg.channel.environment,
        "cir_taps": dev.cir_taps,
        "batch_size": args.batch_size,
        # threads the simulator used (code without a thread pool: 1)
        "n_threads": kw.get("n_threads", getattr(simulator, "_default_threads", lambda: 1)()),
        "n_measurements": args.n,
        "n_rows": n_rows,
        "elapsed_s": round(elapsed, 3),
        "cirs_per_s": round(args.n / elapsed, 1),
        # CPU time (user + system, all threads) per measurement: less sensitive to other jobs
        "cpu_us_per_cir": round(cpu_s / args.n * 1e6, 1),
    }
    if not timer:
        out.update(
            memcpy_cirs_per_s=round(n_rows / copy_s, 1),
            cirs_per_s_vs_memcpy=round((args.n / elapsed) / (n_rows / copy_s), 4),
            memfill_cirs_per_s=round(n_rows / fill_s, 1),
            output_bytes_per_row=round(sum(b.nbytes for b in _table_buffers(
                simulator.simulate_links(benchmark_links(1000, rng), dev, rng, config=cfg, **kw).table)) / 1000, 1),
        )
    if timer:
        stages = dict(sorted(timer.seconds.items(), key=lambda kv: -kv[1]))
        stages["unattributed"] = elapsed - sum(stages.values())
        out["stage_us_per_measurement"] = {k: round(v / args.n * 1e6, 2) for k, v in stages.items()}

    if args.reference_n > 0:
        ref_links = benchmark_links(args.reference_n, rng)
        t0 = time.perf_counter()
        ref_err = reference_measurements(ref_links, dev, rng)
        ref_elapsed = time.perf_counter() - t0
        # the vectorised simulator on the same number of links, for a like-for-like error check
        vec = simulator.simulate_links(benchmark_links(max(args.reference_n, 2000), rng), dev, rng, config=cfg, **kw).table
        vec_err = vec["truth_toa_error_m"].to_numpy()
        out.update(
            reference_n=args.reference_n,
            reference_loop_cirs_per_s=round(args.reference_n / ref_elapsed, 1),
            speedup=round((args.n / elapsed) / (args.reference_n / ref_elapsed), 1),
            reference_toa_error_mean_m=round(float(np.mean(ref_err)), 4),
            reference_toa_error_std_m=round(float(np.std(ref_err)), 4),
            simulator_toa_error_mean_m=round(float(np.mean(vec_err)), 4),
            simulator_toa_error_std_m=round(float(np.std(vec_err)), 4),
        )
    out["peak_rss_mb"] = round(_peak_rss_mb(), 1)
    return out


def run_stream(args) -> dict:
    """``args.stream`` CIRs to parquet shards, run_simulation style (bounded memory)."""
    from uwbml.io import ShardWriter

    cfg = SimulationConfig(store_cir=True, devices=(args.device,), shard_rows=args.shard_rows)
    dev = get_device(args.device)
    # warm-up, as in the in-memory mode: config loading, crossing-lead calibration, lazy imports
    warm = as_generator(args.seed)
    simulator.simulate_links(benchmark_links(args.warmup, warm), dev, warm, config=cfg, **_thread_kwargs(args.threads))
    n_shards = int(np.ceil(args.stream / args.shard_rows))
    out_dir = tempfile.mkdtemp(prefix="uwbml-bench-stream-", dir=args.tmp_dir)
    n_rows = 0
    try:
        writer = ShardWriter(
            out_dir,
            dataset_name="bench_stream",
            meta={"config": cfg.model_dump(mode="json"), "n": args.stream},
            n_shards=n_shards,
        )
        bar = tqdm(total=args.stream, unit="cir", desc=f"stream {args.device}", file=sys.stderr, disable=args.quiet)
        background = None
        if args.writers > 0:  # imported here: older code (a baseline run) has no background writer
            from uwbml.io.parquet import BackgroundShardWriter

            background = BackgroundShardWriter(writer, threads=args.writers)
        write = background.submit if background else writer.write_shard
        t0 = time.perf_counter()
        for k in range(n_shards):
            size = min(args.shard_rows, args.stream - k * args.shard_rows)
            seed = child_seed(args.seed, args.device, k)
            rng = as_generator(seed)
            res = simulator.simulate_links(benchmark_links(size, rng), dev, rng, config=cfg, **_thread_kwargs(args.threads))
            write(k, res.table, seed=[int(x) for x in seed.entropy], skipped=res.skipped)
            n_rows += res.table.num_rows
            bar.update(size)
            del res
        if background:
            background.close()
        elapsed = time.perf_counter() - t0
        bar.close()
        disk = sum(os.path.getsize(os.path.join(out_dir, f)) for f in os.listdir(out_dir))
    finally:
        if not args.keep:
            shutil.rmtree(out_dir, ignore_errors=True)
    return {
        "device": args.device,
        "stream_n": args.stream,
        "stream_rows": n_rows,
        "stream_shards": n_shards,
        "shard_rows": args.shard_rows,
        "stream_writers": args.writers,
        "stream_s": round(elapsed, 1),
        "stream_cirs_per_s": round(args.stream / elapsed, 1),
        "stream_disk_gb": round(disk / 1e9, 2),
        "stream_dir": out_dir if args.keep else None,
        "stream_peak_rss_mb": round(_peak_rss_mb(), 1),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="dw1000")
    p.add_argument("--n", type=int, default=40_000, help="measurements timed (default 40000)")
    p.add_argument("--batch-size", type=int, default=10_000, help="links per simulate_links call")
    p.add_argument("--warmup", type=int, default=2_000, help="links simulated before timing")
    p.add_argument("--reference-n", type=int, default=300, help="measurements of the Python-loop reference (0: skip)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="n_threads for simulate_links (default: its own)")
    p.add_argument("--profile", action="store_true", help="report exclusive time per pipeline stage (one thread)")
    p.add_argument("--stream", type=int, default=0, metavar="N",
                   help="also stream N CIRs to parquet shards (before the in-memory run)")
    p.add_argument("--writers", type=int, default=1,
                   help="--stream: background shard writer threads (0: write each shard before the next)")
    p.add_argument("--shard-rows", type=int, default=20_000, help="rows per shard in --stream mode")
    p.add_argument("--tmp-dir", default=None, help="where the --stream shards go (default: system temp)")
    p.add_argument("--keep", action="store_true", help="keep the --stream shards")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    args = p.parse_args(argv)
    for name in ("n", "batch_size", "warmup", "shard_rows"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.writers < 0:
        p.error(f"--writers must be >= 0, got {args.writers}")
    out = {}
    if args.stream > 0:
        out.update(run_stream(args))
    out.update(run_throughput(args))
    if args.stream > 0:
        out["stream_vs_memory"] = round(out["stream_cirs_per_s"] / out["cirs_per_s"], 3)
    out.update(
        python=platform.python_version(),
        numpy=np.__version__,
        cpu_count=os.cpu_count(),
    )
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
