"""Speed-up of the dask scale-out (uwbml.distributed) on a LocalCluster, against the serial run.

Prints one JSON object on stdout (progress and dask's logs go to stderr)::

    python benchmarks/bench_distributed.py                       # 2 workers, 3 runs of each
    python benchmarks/bench_distributed.py --workers 4 --runs 5
    python benchmarks/bench_distributed.py --skip cross_platform

Two workloads, each run serially (``scheduler=None``, in this process) and on a
``LocalCluster`` of ``--workers`` single-threaded worker processes:

* ``simulate``: :func:`uwbml.sim.simulator.run_simulation` of the shipped
  ``office_4anchor`` scene (DW1000 and 3DB CIRs, 11988 links, 1 repeat, 1000-row shards:
  24 shard units);
* ``cross_platform``: the quick cross-platform evaluation
  (:func:`uwbml.evaluation.cross_platform.run_evaluation`, ``quick=True``): the grid
  seconds (matrix + leave-one-environment-out + leave-one-device-out + sim-to-real from the
  report's ``runtime_s``); the campaign comes from a cache filled before the timings.

``*_warm_s``: grid / run seconds on a cluster started (and warmed by one run) beforehand, so the figure is the
scale-out itself; ``*_cold_s``: ``scheduler="local:N"`` from a cold start, which is what a
user waits for once (cluster start, imports in every worker).  ``speedup_*`` = median serial
/ median cluster seconds.  ``capacity``: ``--workers`` serial simulate runs in as many
processes at once against one alone (``capacity_speedup`` = workers x t_alone / t_together):
what the machine can give to parallel processes at all under its current load -- no cluster
can do better.  CPU seconds do not depend on the other jobs: ``serial_cpu_s`` (the serial
process, all its threads), ``cluster_client_cpu_s`` and ``cluster_worker_cpu_s`` (per worker)
of the warm runs; ``cpu_overhead`` = cluster total / serial CPU (what the scale-out costs in
work: pickling, transfers, a feature cache per worker); ``projected_speedup_free_cores`` =
serial CPU / (client CPU + the busiest worker's CPU): the speed-up on free cores if nothing
overlaps, an estimate for single-threaded serial work only (the cross-platform fits; the
serial simulator runs threads, its CPU seconds exceed its wall time on free cores).  Every run's output is checked byte-identical (simulate: manifest and shard
digests) or value-identical (the cross-platform report but ``runtime_s``) to the serial run.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SIM_OVERRIDES = {"devices": ("dw1000", "3db"), "repeats": 1, "shard_rows": 1000}


def _sim_cfg():
    from uwbml.paths import resolve_config
    from uwbml.sim.config import load_simulation_config

    cfg = load_simulation_config(resolve_config("office_4anchor", "experiments"))
    return type(cfg).model_validate({**cfg.model_dump(), **SIM_OVERRIDES})


def _digests(d: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(d.iterdir()) if p.name == "manifest.json" or p.suffix == ".parquet"}


def _time_simulate(out: Path, scheduler=None) -> tuple[float, dict]:
    from uwbml.sim.simulator import run_simulation

    t0 = time.perf_counter()
    run_simulation(_sim_cfg(), out, progress=False, scheduler=scheduler)
    return time.perf_counter() - t0, _digests(out)


def _cp_config(tmp: Path) -> Path:
    import yaml

    from uwbml.paths import config_dir

    cfg = yaml.safe_load((config_dir("experiments") / "cross_platform.yaml").read_text())
    cfg["cache_dir"] = str(tmp / "cp_cache")
    path = tmp / "cross_platform.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _time_cp(path: Path, out: Path, scheduler=None) -> tuple[float, float, dict]:
    from uwbml.evaluation.cross_platform import run_evaluation

    t0 = time.perf_counter()
    rep = run_evaluation(path, out, quick=True, progress=False, scheduler=scheduler)
    wall = time.perf_counter() - t0
    rt = rep.pop("runtime_s")
    rep["campaign"].pop("cached")
    grid = rt["matrix"] + rt["loeo"] + rt["lodo"] + rt["sim_to_real"]
    return wall, grid, json.loads(json.dumps(rep, default=str))


def _rusage_s() -> float:
    """CPU seconds (user + system) of this process so far (run on every worker by client.run)."""
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


class _Cpu:
    """CPU seconds of one timed run: this process's, and each worker's (``client``)."""

    def __init__(self, client=None):
        self.client = client

    def __enter__(self):
        self.t0 = time.process_time()
        self.w0 = self.client.run(_rusage_s) if self.client is not None else {}
        return self

    def __exit__(self, *exc):
        self.own = time.process_time() - self.t0
        w1 = self.client.run(_rusage_s) if self.client is not None else {}
        self.workers = sorted(w1[k] - self.w0[k] for k in w1 if k in self.w0)


def _cpu_summary(serial: list, cluster: list) -> dict:
    """Load-independent view: CPU seconds are what the units cost, whatever the other jobs take."""
    own = [c.own for c in cluster]
    busiest = [max(c.workers) if c.workers else float("nan") for c in cluster]
    total = [c.own + sum(c.workers) for c in cluster]
    med = statistics.median
    return {"serial_cpu_s": [round(c.own, 2) for c in serial],
            "cluster_client_cpu_s": [round(x, 2) for x in own],
            "cluster_worker_cpu_s": [[round(x, 2) for x in c.workers] for c in cluster],
            "cpu_overhead": round(med(total) / med([c.own for c in serial]), 2),
            "projected_speedup_free_cores": round(med([c.own for c in serial]) / (med(own) + med(busiest)), 2)}


def _capacity(workers: int, tmp: Path) -> dict:
    """``workers`` serial simulate runs at once (separate processes) against one alone."""
    def launch(k: int) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, __file__, "--_one-simulate", str(tmp / f"cap{k}-{time.time_ns()}")],
                                stdout=subprocess.PIPE, text=True)

    alone = float(launch(0).communicate()[0])
    procs = [launch(k) for k in range(workers)]
    together = [float(p.communicate()[0]) for p in procs]
    return {"alone_s": round(alone, 2), "together_s": [round(t, 2) for t in together],
            "capacity_speedup": round(workers * alone / statistics.median(together), 2)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--skip", nargs="*", default=[], choices=["simulate", "cross_platform", "capacity"])
    ap.add_argument("--_one-simulate", dest="one", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:  # a child of _capacity: one serial run, its seconds on stdout
        print(_time_simulate(Path(args.one))[0])
        return 0

    import distributed

    from uwbml.distributed import environment

    report: dict = {"workers": args.workers, "runs": args.runs, "cpus": len(os.sched_getaffinity(0)),
                    "python": platform.python_version(), "dask": distributed.__version__,
                    "numpy": environment()["numpy"], "load_avg_start": os.getloadavg()}
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        local = f"local:{args.workers}"
        # serial, warm-cluster and cold-cluster runs interleaved, so that a change of the
        # machine's load during the benchmark hits all three alike
        with distributed.LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                                      dashboard_address=None) as cl, distributed.Client(cl) as client:
            if "simulate" not in args.skip:
                _, ref = _time_simulate(tmp / "s_ref")
                _time_simulate(tmp / "warmup", client)
                serial, warm, cold, same, cpu_s, cpu_w = [], [], [], True, [], []
                for r in range(args.runs):
                    for runs, out, sched, cpu in ((serial, f"s{r}", None, cpu_s), (warm, f"w{r}", client, cpu_w),
                                                  (cold, f"c{r}", local, None)):
                        with _Cpu(sched if sched is client else None) as c:
                            t, d = _time_simulate(tmp / out, sched)
                        if cpu is not None:
                            cpu.append(c)
                        runs.append(t)
                        same &= d == ref
                report["simulate"] = {
                    "config": {"scene": "office_4anchor", **SIM_OVERRIDES, "devices": list(SIM_OVERRIDES["devices"])},
                    "n_shards": len(ref) - 1,
                    "serial_s": [round(x, 2) for x in serial], "cluster_warm_s": [round(x, 2) for x in warm],
                    "cluster_cold_s": [round(x, 2) for x in cold],
                    "speedup_warm": round(statistics.median(serial) / statistics.median(warm), 2),
                    "speedup_cold": round(statistics.median(serial) / statistics.median(cold), 2),
                    **_cpu_summary(cpu_s, cpu_w), "identical_bytes": bool(same)}
            if "cross_platform" not in args.skip:
                path = _cp_config(tmp)
                _, _, ref = _time_cp(path, tmp / "cp_fill")  # fills the campaign cache
                _time_cp(path, tmp / "cp_warmup", client)
                serial, serial_wall, warm, cold, same, cpu_s, cpu_w = [], [], [], [], True, [], []
                for r in range(args.runs):
                    with _Cpu() as c:
                        w, g, rep = _time_cp(path, tmp / f"cps{r}")
                    cpu_s.append(c)
                    serial.append(g)
                    serial_wall.append(w)
                    same &= rep == ref
                    with _Cpu(client) as c:
                        _, g, rep = _time_cp(path, tmp / f"cpw{r}", client)
                    cpu_w.append(c)
                    warm.append(g)
                    same &= rep == ref
                    w, _, rep = _time_cp(path, tmp / f"cpc{r}", local)
                    cold.append(w)
                    same &= rep == ref
                report["cross_platform_quick"] = {
                    "grid_serial_s": [round(x, 2) for x in serial], "grid_cluster_warm_s": [round(x, 2) for x in warm],
                    "run_serial_s": [round(x, 2) for x in serial_wall], "run_cluster_cold_s": [round(x, 2) for x in cold],
                    "speedup_warm": round(statistics.median(serial) / statistics.median(warm), 2),
                    "speedup_cold": round(statistics.median(serial_wall) / statistics.median(cold), 2),
                    **_cpu_summary(cpu_s, cpu_w), "identical_values": bool(same)}
        if "capacity" not in args.skip:
            report["capacity"] = _capacity(args.workers, tmp)
    report["load_avg_end"] = os.getloadavg()
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
