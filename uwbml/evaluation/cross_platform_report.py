"""The cross-platform report: markdown (:func:`markdown`) and the train x test heatmaps (:func:`heatmaps`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .cross_platform_config import VISIBLE_ATTENUATION_DB

__all__ = ["heatmaps", "markdown", "pct"]


def pct(x) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:+.0f}%"


def heatmaps(matrix: list, devices: list, fig_dir: Path) -> list[str]:
    from ..extras import require
    from ..reporting import subplots

    require("matplotlib", "the cross-platform heatmaps")
    from matplotlib.colors import TwoSlopeNorm

    fig_dir.mkdir(parents=True, exist_ok=True)
    files = []
    names = list(dict.fromkeys(c["pipeline"] for c in matrix))
    for name in names:
        cells = {(c["train"], c["test"]): c for c in matrix if c["pipeline"] == name}
        grid = np.full((len(devices), len(devices)), np.nan)
        for i, a in enumerate(devices):
            for j, b in enumerate(devices):
                if (a, b) in cells:
                    grid[i, j] = cells[(a, b)]["reduction"]
        fig, ax = subplots(figsize=(5.2, 4.4))
        im = ax.imshow(np.clip(grid, -1.0, 0.6), cmap="RdYlGn", norm=TwoSlopeNorm(vmin=-1.0, vcenter=0.0, vmax=0.6))
        for i in range(len(devices)):
            for j in range(len(devices)):
                if np.isfinite(grid[i, j]):
                    c = cells[(devices[i], devices[j])]
                    ax.text(j, i, f"{100 * grid[i, j]:+.0f}%\n{c['mu_corr_m']:.2f}/{c['mu_init_m']:.2f}", ha="center",
                            va="center", fontsize=7)
        ax.set_xticks(range(len(devices)), devices)
        ax.set_yticks(range(len(devices)), devices)
        ax.set_xlabel("test device")
        ax.set_ylabel("train device")
        first = next(iter(cells.values()))
        ax.set_title(f"{name}\n{first['model']} on {first['representation']} ({first['calibration']})", fontsize=9)
        fig.colorbar(im, ax=ax, label="reduction of mean |error| (clipped to [-100%, 60%])")
        fig.tight_layout()
        fn = f"heatmap_{name}.png"
        fig.savefig(fig_dir / fn, dpi=110)
        files.append(f"figures/{fn}")
    return files


def markdown(rep: dict, devices: list) -> str:
    L = [f"# Cross-platform evaluation ({'quick' if rep['quick'] else 'full'})", ""]
    camp = rep["campaign"]
    L += [f"Simulated campaign: {camp['n_locations']} locations in {len(camp['environments'])} environments "
          f"({', '.join(camp['environments'])}), {camp['links_per_location']} links x {camp['repeats']} repeats per location, "
          f"devices {', '.join(devices)} (identical geometry and conditions); rows per device {camp['rows']}. "
          f"Splits by location: {rep['splits']['n_splits']} splits of {rep['splits']['n_test']} test / "
          f"{rep['splits']['n_val']} validation locations, the rest train, same split for every device (P3 sec. 4).",
          "", "LOS calibration offsets (median LOS error on each device's own calibration set, m): "
          + ", ".join(f"{d} {v:+.3f}" for d, v in camp["calibration_offsets_m"].items()), "",
          "mu_init = mean |e|, mu_corr = mean |e - e_hat| over all test rows of all splits; reduction = 1 - mu_corr/mu_init "
          "(P3: 22-27 % on the training device, corrected error 3-8x the initial one on other devices).", ""]
    L += ["## Claims", ""]
    for name, c in rep["claims"].items():
        L.append(f"- **{name}**: diagonal reduction mean {pct(c['diagonal_reduction_mean'])} "
                 f"(range {', '.join(pct(x) for x in c['diagonal_reduction_range'] or [])}); off-diagonal mean "
                 f"{pct(c['off_diagonal_reduction_mean'])}, min {pct(c['off_diagonal_reduction_min'])}; "
                 f"{c['off_diagonal_worse_than_uncorrected']}/{c['off_diagonal_pairs']} off-diagonal pairs worse than no correction; "
                 f"all off-diagonal >= 15 %: {c['off_diagonal_all_at_least_15pct']}")
    L.append("")
    names = list(dict.fromkeys(c["pipeline"] for c in rep["matrix"]))
    for name in names:
        cells = {(c["train"], c["test"]): c for c in rep["matrix"] if c["pipeline"] == name}
        first = next(iter(cells.values()))
        L += [f"## {name}: {first['model']} on {first['representation']}, calibration {first['calibration']}", "",
              "reduction (mu_corr / mu_init, m); rows = train device, columns = test device", "",
              "| train \\ test | " + " | ".join(devices) + " |", "|---|" + "---|" * len(devices)]
        for a in devices:
            row = [f"{pct(cells[(a, b)]['reduction'])} ({cells[(a, b)]['mu_corr_m']:.3f} / {cells[(a, b)]['mu_init_m']:.3f})"
                   if (a, b) in cells else "" for b in devices]
            L.append(f"| {a} | " + " | ".join(row) + " |")
        if first["calibration"] == "los_offset":
            L += ["", "calibration only (mu_cal, reduction) -> model beyond calibration (reduction_vs_calibrated):", ""]
            L += ["| test | mu_cal (m) | calibration-only reduction |", "|---|---|---|"]
            for b in devices:
                c = cells.get((devices[0], b))
                if c:
                    L.append(f"| {b} | {c['mu_cal_m']:.3f} | {pct(c['reduction_calibration_only'])} |")
            L += ["", "| train \\ test | " + " | ".join(devices) + " |", "|---|" + "---|" * len(devices)]
            for a in devices:
                L.append(f"| {a} | " + " | ".join(pct(cells[(a, b)].get("reduction_vs_calibrated")) if (a, b) in cells else ""
                                                   for b in devices) + " |")
        L += ["", f"![{name}](figures/heatmap_{name}.png)", ""]
    if rep["classifiers"]:
        L += ["## NLOS classifiers (balanced accuracy / AUC)", "", "| pipeline | train | " + " | ".join(devices) + " |",
              "|---|---|" + "---|" * len(devices)]
        cl = {(c["pipeline"], c["train"], c["test"]): c for c in rep["classifiers"]}
        for name in dict.fromkeys(c["pipeline"] for c in rep["classifiers"]):
            for a in devices:
                vals = []
                for b in devices:
                    c = cl.get((name, a, b))
                    vals.append("" if c is None or c["auc"] is None else f"{c['balanced_accuracy']:.2f} / {c['auc']:.2f}")
                L.append(f"| {name} | {a} | " + " | ".join(vals) + " |")
        L.append("")
    bounds = rep.get("information_bounds") or []
    if bounds:
        diag = {}
        for c in rep["matrix"]:
            if c["train"] == c["test"]:
                diag[c["test"]] = max(diag.get(c["test"], -np.inf), c["reduction"])
        b = {(x["bound"], x["device"]): x for x in bounds}
        L += ["## What the CIR can tell: upper bounds per test device", "",
              "Correction = the median training error of the row's *true* condition (`condition_oracle`), or of its "
              f"group when only obstructions that leave a trace in the CIR (direct path blocked or attenuated by >= "
              f"{VISIBLE_ATTENUATION_DB:.0f} dB) are told apart (`visible_condition`); no model sees the condition. "
              "A model trained on another device cannot be expected to beat the test device's own best diagonal.", "",
              "| test device | condition oracle | visible-condition oracle | best same-device model (diagonal) |", "|---|---|---|---|"]
        for d in devices:
            L.append(f"| {d} | {pct(b.get(('condition_oracle', d), {}).get('reduction'))} | "
                     f"{pct(b.get(('visible_condition', d), {}).get('reduction'))} | {pct(diag.get(d))} |")
        L.append("")
    lo = rep["leave_one_environment_out"]
    if lo:
        L += ["## Leave one environment out", "",
              "Train on the locations of the other environments, test on the held-out one. Same-device mean reduction per "
              "held-out environment (and the mean over off-diagonal pairs):", "",
              "| pipeline | held out | same device: " + " | ".join(devices) + " | off-diagonal mean |",
              "|---|---|" + "---|" * (len(devices) + 1)]
        key = {(c["pipeline"], c["held_out_environment"], c["train"], c["test"]): c for c in lo}
        for name in dict.fromkeys(c["pipeline"] for c in lo):
            for env in dict.fromkeys(c["held_out_environment"] for c in lo):
                same = [pct(key[(name, env, d, d)]["reduction"]) if (name, env, d, d) in key else "" for d in devices]
                off = [c["reduction"] for c in lo if c["pipeline"] == name and c["held_out_environment"] == env and c["train"] != c["test"]]
                L.append(f"| {name} | {env} | " + " | ".join(same) + f" | {pct(float(np.mean(off)) if off else None)} |")
        L.append("")
    ld = rep.get("leave_one_device_out") or []
    if ld:
        L += ["## Leave one device out", "",
              "Train on the training locations of the three other devices, test on the held-out device (same location "
              "splits as the matrix): the true device-agnostic use case.", "",
              "| pipeline | " + " | ".join(f"held out: {d}" for d in devices) + " | min |", "|---|" + "---|" * (len(devices) + 1)]
        for name in dict.fromkeys(c["pipeline"] for c in ld):
            cells = {c["held_out_device"]: c for c in ld if c["pipeline"] == name}
            vals = [f"{pct(cells[d]['reduction'])} ({cells[d]['mu_corr_m']:.3f} / {cells[d]['mu_init_m']:.3f})" if d in cells else ""
                    for d in devices]
            L.append(f"| {name} | " + " | ".join(vals) + f" | {pct(min(c['reduction'] for c in cells.values()))} |")
        L.append("")
    s = rep["sim_to_real"]
    L += ["## Sim-to-real (Kolakowski 2018, real DW1000)", ""]
    if s.get("status") != "ok":
        L += [f"Skipped: {s.get('reason')}", ""]
    else:
        L += [f"{s['n_eval_rows']} evaluated rows from {s['eval_sessions']} recordings ({s['conditions']}); LOS recordings "
              f"{s['calibration_sessions']} set aside for the antenna-delay offset ({s['real_calibration_offset_m']:+.3f} m), "
              "not evaluated. Training sets: stock simulator; cir_calibrated = simulated with "
              "configs/fitted/kolakowski2018_channel.yaml (fitted on Kolakowski CIRs, so not blind).", "",
              "| pipeline | training set | calibration | mu_init (m) | mu_cal (m) | mu_corr (m) | reduction | vs calibrated | "
              "LOS / NLOS / NDP reduction | AUC |", "|---|---|---|---|---|---|---|---|---|---|"]
        for r in s["results"]:
            pc = " / ".join(pct(r["per_condition"][c]["reduction"]) for c in ("los", "nlos", "ndp") if c in r["per_condition"])
            auc = r.get("classifier", {}).get("auc")
            L.append(f"| {r['pipeline']} | {r['training_set']} | {r['calibration']} | {r['mu_init_m']:.3f} | {r['mu_cal_m']:.3f} | "
                     f"{r['mu_corr_m']:.3f} | {pct(r['reduction'])} | {pct(r['reduction_vs_calibrated'])} | {pc} | "
                     f"{'' if auc is None else f'{auc:.2f}'} |")
        L.append("")
    L += [f"Runtime: {rep['runtime_s']['total']:.0f} s (simulation {rep['runtime_s']['simulate']:.0f} s, "
          f"matrix {rep['runtime_s']['matrix']:.0f} s, leave-one-environment-out {rep['runtime_s']['loeo']:.0f} s, "
          f"leave-one-device-out {rep['runtime_s'].get('lodo', 0):.0f} s, "
          f"sim-to-real {rep['runtime_s']['sim_to_real']:.0f} s).", ""]
    return "\n".join(L)
