"""The main job on the embedded default: ``uwbml demo``.

Simulates each device (DW1000, DW3000, 3db, TDSR) on the P2 ranging line
(1-10 m, tripods 1 m high, a large office) in LOS and behind drywall, concrete
and a human body, plus a P3-style mixed-obstacle campaign, and writes

* ``DIR/data/<run>/``: the simulated measurements (data contract, sharded parquet);
* ``DIR/report.md`` and ``DIR/report.json``: generator statistics beside the
  seeds' measured ones (thesis Table 3.3, P3 Tables 2 and 3, energy per exchange);
* ``DIR/figures/*.png``: error distributions per device and condition, error vs
  distance, example CIRs per device.

The range errors of Table 3.3 were measured after P2's linear calibration
(P2 appendix A); the demo applies the same calibration, fitted per device on a
separate simulated LOS run at 2, 5 and 10 m, and reports raw errors too.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..devices import get_device
from ..io import read_dataset
from ..metrics import error_stats
from ..mitigation.calibration import LinearRangeCalibration
from ..sim.config import SimulationConfig
from ..sim.simulator import run_simulation
from .campaigns import p3_cir_statistics, p3_mixture
from .reference import (
    P3_OBSTACLE_MATERIAL,
    P3_TABLE_2,
    P3_TABLE_3,
    THESIS_ENERGY_UJ,
    THESIS_TABLE_3_3,
)

__all__ = ["DEMO_DEVICES", "DEMO_CONDITIONS", "run_demo", "p2_line_scene", "p3_cir_statistics"]

DEMO_DEVICES = ("dw1000", "dw3000", "3db", "tdsr")
DEMO_CONDITIONS = ("los", "drywall", "concrete", "human")


def p2_line_scene(distances_m, n_positions: int, name: str, height_m: float = 1.0) -> dict:
    """P2 ranging setup: responder at the origin, initiator at each distance.

    ``n_positions`` placements per distance (different directions in the room,
    hence independent multipath), both nodes ``height_m`` above the floor.
    """
    pos = []
    for d in distances_m:
        for k in range(n_positions):
            th = 2 * np.pi * k / max(n_positions, 1)
            pos.append([float(d * np.cos(th)), float(d * np.sin(th)), height_m])
    return {
        "name": name,
        "anchors": [{"id": "A0", "position_m": [0.0, 0.0, height_m]}],
        "tags": {"kind": "points", "positions_m": pos, "interval_s": 0.2},
    }


def _errors(df: pd.DataFrame) -> np.ndarray:
    return (df["measured_distance_m"] - df["true_distance_m"]).to_numpy()


def _stats(e: np.ndarray) -> dict:
    return error_stats(e, ("n", "mean_m", "std_m", "iqr_m"))


def _run(name, scene, devices, seed, repeats, out, progress, **kw) -> pd.DataFrame:
    cfg = SimulationConfig(name=name, seed=seed, devices=devices, scene=scene, repeats=repeats, **kw)
    run_simulation(cfg, out / "data" / name, progress=progress)
    return read_dataset(out / "data" / name)


def run_demo(out_dir: str | Path = "out/demo", *, quick: bool = False, seed: int = 0, progress: bool = True,
             workers: int | None = None) -> dict:
    """Run the demo and write the report; returns the report dictionary.

    ``workers`` (default: 2 where the machine has 2 or more CPUs, else 1): with 2, the Hanyang
    closed loop, the P4 and the cross-platform sections, which share nothing with the rest, run on
    two worker processes while this one simulates the P2 / P3 campaigns.  Every section has its own
    seeds, so the report is the same either way; ``section_runtime_s`` says what each took.
    """
    from ..extras import require

    require("matplotlib", "uwbml demo (its report is figures)")  # before minutes of simulation
    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    workers = (2 if (os.cpu_count() or 1) >= 2 else 1) if workers is None else int(workers)
    bars = progress and workers < 2  # several processes' bars would interleave
    side = _Sections({  # the longest first, so that two workers end close together
        "closed_loop": (closed_loop_section, (out / "closed_loop_hanyang",), {}),
        "p4": (p4_section, (), {"quick": quick, "seed": seed, "progress": bars}),
        "cross_platform": (cross_platform_section, (out / "cross_platform",), {"progress": bars}),
    }, workers=workers)
    sections: dict[str, float] = {}
    t_sec = time.time()
    n_pos, repeats = (3, 6) if quick else (40, 6)
    distances = np.arange(1.0, 11.0)
    frames = {}
    for i, cond in enumerate(DEMO_CONDITIONS):
        scene = p2_line_scene(distances, n_pos, f"p2_line_{cond}")
        frames[cond] = _run(f"p2_{cond}", scene, DEMO_DEVICES, seed + i, repeats, out, progress, condition=cond, store_cir=True)
    cal_scene = p2_line_scene([2.0, 5.0, 10.0], n_pos, "p2_calibration")
    cal_df = _run("p2_calibration_los", cal_scene, DEMO_DEVICES, seed + 10, repeats, out, progress, condition="los", store_cir=False)
    cals = {}
    for dev in DEMO_DEVICES:
        sub = cal_df[cal_df["device"] == dev]
        cals[dev] = LinearRangeCalibration().fit(sub["true_distance_m"], sub["measured_distance_m"])

    merged = dict(p3_mixture())
    mixed_scene = p2_line_scene(distances, n_pos * 2, "p3_mixed")
    mixed = _run("p3_mixed", mixed_scene, DEMO_DEVICES, seed + 20, max(2, repeats // 2), out, progress, conditions=tuple(merged.items()), store_cir=True)

    report = _build_report(frames, cals, mixed, quick=quick)
    from .plots import demo_figures

    report["figures"] = demo_figures(frames, cals, mixed, out / "figures")
    sections["p2_p3_campaigns"] = round(time.time() - t_sec, 1)
    done = side.results()
    sections.update({k: t for k, (_, t) in done.items()})
    report["p4"], closed, xp = done["p4"][0], done["closed_loop"][0], done["cross_platform"][0]
    from .p4 import p4_figures

    report["figures"] += [Path(f).name for f in p4_figures("p4_synthetic_3db", report["p4"], out)]
    report["closed_loop"] = closed
    report["cross_platform"] = xp
    report["section_runtime_s"] = {**sections, "workers": workers}
    report["runtime_s"] = round(time.time() - t0, 1)
    from .report import Report

    Report("demo", report, _markdown(report)).write(out)  # strict JSON: a NaN statistic is null
    return report


def _timed(fn, *args, **kw):
    t = time.time()
    res = fn(*args, **kw)
    return res, round(time.time() - t, 1)


class _Sections:
    """The demo's sections that share nothing with the P2 campaigns (the Hanyang closed loop, P4,
    cross-platform): started at once on ``workers`` processes (2: they overlap each other and the
    campaigns) or, with 1, run in this process when their results are asked for."""

    def __init__(self, calls: dict, *, workers: int):
        self._calls = calls
        self._pool = self._futures = None
        if workers >= 2:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            # spawn: a fresh interpreter (no forked threads or torch state of this process)
            self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))
            self._futures = {k: self._pool.submit(_timed, fn, *a, **kw) for k, (fn, a, kw) in calls.items()}

    def results(self) -> dict[str, tuple[dict, float]]:
        if self._pool is None:
            return {k: _timed(fn, *a, **kw) for k, (fn, a, kw) in self._calls.items()}
        try:
            return {k: f.result() for k, f in self._futures.items()}
        finally:
            self._pool.shutdown()


def p4_section(*, quick: bool, seed: int = 0, progress: bool = True) -> dict:
    """P4's self-learning pipeline on the simulated 3db database (issue 4): simulate the
    TABLE I campaign, self-label by residuals, train the forest on the self-labels,
    mitigate, evaluate on a held-out scene.  Quick: 1 m grid, 400 links per condition."""
    from .p4 import run_p4
    from .p4_data import synthetic_database

    db = synthetic_database("3db", quick=True, seed=seed)
    return run_p4(db, grid_spacing_m=1.0 if quick else 0.5, seed=seed, quick=True, progress=progress)


def closed_loop_section(out: Path) -> dict:
    """The Hanyang static closed loop in quick mode when the data root has it (issue 3).

    Returns the loop's summary (:func:`uwbml.diagnosis.closed_loop.summary`) with
    the report path, or ``{"skipped": reason}`` without the dataset.
    """
    from uwbml.paths import data_root

    root = data_root(required=False)
    if root is None or not (root / "hanyang2025").is_dir():
        return {"skipped": "hanyang2025 not under the data root (set UWBML_DATA or add ../shared/datasets)"}
    from uwbml.diagnosis.closed_loop import DATASETS, run_closed_loop, summary

    rep = run_closed_loop(DATASETS["hanyang2025_static"], out, quick=True, root=str(root))
    return {**summary(rep), "report": str(out / "report.md")}


def cross_platform_section(out: Path, *, progress: bool = True) -> dict:
    """Issue 5's cross-platform harness in quick mode: error models trained on one
    simulated chip, tested on every chip (same locations), naive P3 pipeline vs the
    device-agnostic ones.  Returns the per-pipeline claims and the report path."""
    from ..paths import config_dir
    from .cross_platform import run_evaluation

    rep = run_evaluation(config_dir("experiments") / "cross_platform.yaml", out, quick=True, progress=progress)
    return {"claims": rep["claims"], "report": str(out / "report.md"), "runtime_s": rep.get("runtime_s"),
            "sim_to_real_status": (rep.get("sim_to_real") or {}).get("status")}


def _cross_platform_markdown(c: dict) -> list[str]:
    if not c:
        return []
    L = ["## Cross-platform error models (quick)", "",
         "Range-error regressors trained on one simulated chip and applied to every chip at the same locations "
         "(P3 sec. 4: same-device correction helps, other devices get worse).  Reduction = 1 - mu_corr / mu_init "
         f"of the mean absolute range error.  Full report: `{c['report']}`; full run: `python experiments/cross_platform.py`.", "",
         "| pipeline | same device, mean | other devices, mean | other devices, worst | other pairs worse than uncorrected |",
         "|---|---|---|---|---|"]
    for name, s in c["claims"].items():
        L.append(f"| {name} | {s['diagonal_reduction_mean']:+.0%} | {s['off_diagonal_reduction_mean']:+.0%} | "
                 f"{s['off_diagonal_reduction_min']:+.0%} | {s['off_diagonal_worse_than_uncorrected']}/{s['off_diagonal_pairs']} |")
    return L + [""]


def _build_report(frames, cals, mixed, *, quick: bool) -> dict:
    rng_err: dict = {}
    rng_raw: dict = {}
    for dev in DEMO_DEVICES:
        rng_err[dev], rng_raw[dev] = {}, {}
        for cond, df in frames.items():
            sub = df[df["device"] == dev]
            e_raw = _errors(sub)
            e_cal = cals[dev].transform(sub["measured_distance_m"].to_numpy()) - sub["true_distance_m"].to_numpy()
            rng_err[dev][cond] = _stats(e_cal)
            rng_raw[dev][cond] = _stats(e_raw)
    cir = {dev: p3_cir_statistics(mixed, dev) for dev in DEMO_DEVICES}
    nlos_small = {}
    medians: dict = {}
    for dev in DEMO_DEVICES:
        sub = mixed[mixed["device"] == dev]
        e = cals[dev].transform(sub["measured_distance_m"].to_numpy()) - sub["true_distance_m"].to_numpy()
        nl = sub["condition"].to_numpy() != "los"
        nlos_small[dev] = float(np.mean(np.abs(e[nl]) < 0.15))
        medians[dev] = {c: float(np.median(e[sub["condition"].to_numpy() == c])) for c in sorted(set(sub["condition"]))}
    energy = {}
    for dev in DEMO_DEVICES:
        try:
            energy[dev] = get_device(dev).energy_per_exchange_j("ss_twr") * 1e6
        except ValueError:
            energy[dev] = None
    return {
        "quick": quick,
        "generator": {
            "range_error": rng_err,
            "range_error_raw": rng_raw,
            "p2_calibration": {d: {"p0": c.p0_, "p1_m": c.p1_} for d, c in cals.items()},
            "cir_stats": cir,
            "p3_mixed_nlos_share_abs_error_below_0_15_m": nlos_small,
            "p3_mixed_median_error_m": medians,
            "energy_per_ss_twr_uj": energy,
        },
        "reference": {
            "thesis_table_3_3": THESIS_TABLE_3_3,
            "p3_table_3": P3_TABLE_3,
            "p3_table_2": P3_TABLE_2,
            "p3_obstacle_material": P3_OBSTACLE_MATERIAL,
            "thesis_energy_uj": THESIS_ENERGY_UJ,
        },
    }


def _closed_loop_markdown(c: dict) -> list[str]:
    L = ["## Closed loop on measured data (Hanyang 2025 static, quick)", ""]
    if not c or "skipped" in c:
        return L + [f"Skipped: {c.get('skipped', 'not run')}.", ""]
    b = c["baseline"]
    L += [f"{c['n_rows']} measured ranges; errors out of sample ({c['cv_groups']}). "
          f"Full report: `{c['report']}`; updated range model: `model.yaml` beside it.", "",
          "| step | effect | explained | RMSE (m) | MAE (m) | P95 abs (m) |", "|---|---|---|---|---|---|",
          f"| 0 | geometry only | | {b['rmse_m']:.3f} | {b['mae_m']:.3f} | {b['p95_abs_m']:.3f} |"]
    for k, s in enumerate(c["steps"], 1):
        L.append(f"| {k} | {s['effect']} | {s['explained']} | {s['rmse_m']:.3f} | {s['mae_m']:.3f} | {s['p95_abs_m']:.3f} |")
    if c.get("noise_floor_m") is not None:
        L += ["", f"Verdict **{c.get('verdict')}**: final RMSE {c['final']['rmse_m']:.3f} m against the data's own "
                  f"noise floor {c['noise_floor_m']:.3f} m (closed within 1.3x)."]
    return L + [""]


def _markdown(rep: dict) -> str:
    g, ref = rep["generator"], rep["reference"]
    L = ["# uwbml demo: per-device synthetic ranging vs the seeds' measurements", ""]
    L += [
        f"Run time {rep.get('runtime_s', '?')} s{' (quick mode: few links, noisy statistics)' if rep['quick'] else ''}.",
        "Setup: P2 ranging line (1-10 m, both nodes 1 m above a concrete floor, 802.15.4a office LOS multipath);",
        "errors after P2's linear calibration (appendix A, eqs. 16-17) fitted per device on simulated LOS at 2, 5, 10 m.",
        "",
        "## Ranging error vs thesis Table 3.3 (m): simulated | thesis",
        "",
        "| device | condition | n | mean | mean (thesis) | std | std (thesis) | IQR | IQR (thesis) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for dev, conds in g["range_error"].items():
        for c, s in conds.items():
            t = ref["thesis_table_3_3"].get(dev, {}).get(c)
            tt = [f"{v:.2f}" for v in t] if t else ["-", "-", "-"]
            L.append(f"| {dev} | {c} | {s['n']} | {s['mean_m']:.3f} | {tt[0]} | {s['std_m']:.3f} | {tt[1]} | {s['iqr_m']:.3f} | {tt[2]} |")
    L += ["", "Raw (uncalibrated) mean error, m: " + ", ".join(
        f"{d} {c} {s['mean_m']:.3f}" for d, cs in g["range_error_raw"].items() for c, s in cs.items() if c == "los"), ""]
    L += ["## CIR statistics vs P3 Table 3 (P3-mixed campaign, P3 preprocessing)", "",
          "| device | n | N_p | N_p (P3) | first-last ns | (P3) | energy | (P3) | MED ns | (P3) | RMS ns | (P3) | effective length ns |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for dev, s in g["cir_stats"].items():
        p = ref["p3_table_3"].get(dev)
        pv = [p[k] if p else "-" for k in ("n_peaks", "first_last_ns", "energy", "med_ns", "rms_ns")]
        L.append(f"| {dev} | {s['n']} | {s['n_peaks']:.2f} | {pv[0]} | {s['first_last_ns']:.1f} | {pv[1]} | {s['energy']:.2f} | {pv[2]} | {s['med_ns']:.1f} | {pv[3]} | {s['rms_ns']:.1f} | {pv[4]} | {s['effective_length_ns']:.0f} |")
    L += ["", "P3 reports effective lengths of 278 ns (DW3000), 17 ns (TDSR), 125 ns (3db).", ""]
    L += ["## P3-style mixed obstacles", "",
          "Share of NLOS errors with |e| < 0.15 m (P3 sec. 5.1: at least 50 %): " + ", ".join(
              f"{d} {v:.2f}" for d, v in g["p3_mixed_nlos_share_abs_error_below_0_15_m"].items()), "",
          "Median error per condition (m), simulated; P3 Table 2 obstacles map to materials as " + ", ".join(
              f"{k}->{v}" for k, v in ref["p3_obstacle_material"].items()), "",
          "| device | " + " | ".join(sorted(next(iter(g["p3_mixed_median_error_m"].values())))) + " |",
          "|---|" + "---|" * len(next(iter(g["p3_mixed_median_error_m"].values())))]
    for dev, m in g["p3_mixed_median_error_m"].items():
        L.append(f"| {dev} | " + " | ".join(f"{m[c]:.2f}" for c in sorted(m)) + " |")
    L += ["", "P3 Table 2 medians (m): " + "; ".join(
        f"{d}: " + ", ".join(f"{k} {v:.2f}" for k, v in t.items()) for d, t in ref["p3_table_2"].items()), ""]
    L += ["## Energy per SS-TWR exchange (tag, TX + RX), uJ", "",
          ", ".join(f"{d}: {v:.1f}" if v is not None else f"{d}: unknown (no published power)" for d, v in g["energy_per_ss_twr_uj"].items())
          + f" (thesis: DW1000 {ref['thesis_energy_uj']['dw1000']:.0f}, 3db {ref['thesis_energy_uj']['3db']:.0f})", ""]
    if rep.get("p4"):
        from .p4 import p4_markdown

        L += ["## Self-learning NLOS detection and mitigation (P4), simulated 3db database", "",
              "Residual self-labels -> random forest on CIR features -> P4 Algorithm 1 on a held-out scene; "
              "P4's published numbers beside ours.  Full experiment: `python experiments/p4_self_learning.py`.", "",
              p4_markdown("synthetic_3db", rep["p4"]).replace("## synthetic_3db", "").strip(), ""]
    L += _closed_loop_markdown(rep.get("closed_loop") or {})
    L += _cross_platform_markdown(rep.get("cross_platform") or {})
    L += ["## Figures", ""] + [f"![{Path(f).stem}](figures/{Path(f).name})" for f in rep.get("figures", [])]
    return "\n".join(L) + "\n"
