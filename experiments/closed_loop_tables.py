"""Print the closed-loop results as markdown tables (for notes and docs/closed_loop_results.md).

Usage::

    python experiments/closed_loop_tables.py out/closed_loop_hanyang out/closed_loop_kolakowski
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _row(k, name, explained, m) -> str:
    return f"| {k} | {name} | {explained} | {m['rmse_m']:.4f} | {m['mae_m']:.4f} | {m['p95_abs_m']:.4f} |"


def _loop(title: str, base_name: str, baseline: dict, steps: list) -> list[str]:
    out = [f"**{title}**", "", "| step | effect | explained | RMSE (m) | MAE (m) | P95 abs (m) |", "|---|---|---|---|---|---|",
           _row(0, base_name, "", baseline)]
    for k, s in enumerate(steps, 1):
        name = f"{s['effect']} ({', '.join(s['covariates'])})" if s["covariates"] else s["effect"]
        out.append(_row(k, name, s["explained"], s))
    return out + [""]


def tables(rep: dict) -> str:
    L = [f"### {rep.get('dataset')} ({rep['n_rows']} ranges, CV groups: {rep['cv_groups']}, held out by group)", ""]
    L += _loop("From geometry only", "geometry only", rep["baseline"], rep["steps"])
    L.append(f"Stopped: {rep['stop_reason']}.")
    L += [""] + [f"- {n}" for n in rep.get("notes", [])] + [""]
    sl = rep.get("simulator_loop")
    if sl:
        L += _loop(f"From the simulator ({sl['setup']})", "simulator (median per geometry)", sl["baseline"], sl["steps"])
        L += [f"Stopped: {sl['stop_reason']}.", ""]
    c = rep.get("cir_level")
    if c and "before" in c:
        b, a = c["before"], c["after"]
        L += [f"**CIR level** ({c['n_measured']} held-out measured CIRs, sessions {len(c['heldout_sessions'])}; "
              f"overrides {c['overrides']})", "",
              "| | distance | per-condition distance | AUC |", "|---|---|---|---|",
              f"| before | {b['distance']:.3f} | {b['condition_distance']:.3f} | {b['auc']:.3f} |",
              f"| after | {a['distance']:.3f} | {a['condition_distance']:.3f} | {a['auc']:.3f} |", "",
              "| feature | W before | W after | W/IQR before | W/IQR after |", "|---|---|---|---|---|"]
        for f in b["wasserstein"]:
            L.append(f"| {f} | {b['wasserstein'][f]:.3f} | {a['wasserstein'][f]:.3f} | "
                     f"{b['wasserstein_normalised'][f]:.3f} | {a['wasserstein_normalised'][f]:.3f} |")
        L += ["", "| condition | distance before | after | AUC before | after | range error median meas / sim before / sim after (m) | W range (m) before / after |",
              "|---|---|---|---|---|---|---|"]
        for cond, v in b["per_condition"].items():
            w = a["per_condition"][cond]
            rb, ra = b.get("range_error", {}).get(cond, {}), a.get("range_error", {}).get(cond, {})
            rng = (f"{rb.get('measured_median_m', float('nan')):.3f} / {rb.get('simulated_median_m', float('nan')):.3f} / "
                   f"{ra.get('simulated_median_m', float('nan')):.3f}")
            L.append(f"| {cond} | {v['distance']:.3f} | {w['distance']:.3f} | {v['auc']:.3f} | {w['auc']:.3f} | {rng} | "
                     f"{rb.get('wasserstein_m', float('nan')):.3f} / {ra.get('wasserstein_m', float('nan')):.3f} |")
        L += ["", "| parameter | lowers distance by | moves it by | best value |", "|---|---|---|---|"]
        for r in c["sensitivity"]:
            L.append(f"| {r['parameter']} | {r['improvement']:.3f} | {r['effect']:.3f} | {r['best_value']} |")
        L.append("")
    return "\n".join(L)


if __name__ == "__main__":
    for d in sys.argv[1:]:
        print(tables(json.loads((Path(d) / "report.json").read_text())))
