"""The closed loop on one of the shared measured datasets, as a registered experiment.

Shared by :mod:`.closed_loop_hanyang` and :mod:`.closed_loop_kolakowski`: the settings and the
run around :func:`uwbml.diagnosis.closed_loop.run_closed_loop`, which writes the report; and
:func:`markdown_tables`, the written reports as the markdown tables of
``docs/closed_loop_results.md`` (``python experiments/closed_loop_tables.py DIR [DIR ...]``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["ClosedLoopConfig", "closed_loop_tables", "markdown_tables", "run_on", "summary"]


class ClosedLoopConfig(BaseModel):
    """Settings of a closed-loop run (quick: 3 steps, 10 permutations, fewer rows)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    data_root: str | None = Field(None, description="data root (default: UWBML_DATA or ../shared/datasets)")
    write_config: str | None = Field(None, description="also write the fitted model here (configs/fitted/<name>.yaml)")
    cir: bool | None = Field(None, description="run the CIR-level comparison (default: when the data has CIRs)")
    simulator: bool = Field(True, description="also run the loop that starts from the simulator")


def run_on(dataset_key: str, name: str, cfg: ClosedLoopConfig, out: Path, quick: bool):
    from ..diagnosis.closed_loop import DATASETS, run_closed_loop
    from . import written_report

    run_closed_loop(DATASETS[dataset_key], out, quick=quick, root=cfg.data_root,
                    write_config=None if cfg.write_config is None else Path(cfg.write_config),
                    cir=cfg.cir, simulator=cfg.simulator)
    return written_report(name, out)


def summary(rep: dict[str, Any]) -> dict[str, Any]:
    """What the scripts print: the closed loop's short form."""
    from ..diagnosis.closed_loop import summary as short

    return short(rep)


# ---- markdown tables of written reports (experiments/closed_loop_tables.py, docs/closed_loop_results.md) ----


def _row(k, name, explained, m, fitted=None) -> str:
    f = "" if fitted is None else f" {fitted:.4f} |"
    return f"| {k} | {name} | {explained} | {m['rmse_m']:.4f} | {m['mae_m']:.4f} | {m['p95_abs_m']:.4f} |{f}"


def _loop(title: str, base_name: str, rep: dict) -> list[str]:
    out = [f"**{title}**", "",
           "| step | hypothesis | explained | RMSE (m) | MAE (m) | P95 abs (m) | fitted-offset RMSE (m) |",
           "|---|---|---|---|---|---|---|", _row(0, base_name, "", rep["baseline"], None) + " |"]
    for k, s in enumerate(rep["steps"], 1):
        out.append(_row(k, f"`{s['effect']}`", s["explained"], s, s.get("fitted_rmse_m")))
    f = rep["final"]
    out += ["", f"Verdict **{rep.get('verdict')}**: final RMSE {f['rmse_m']:.4f} m, noise floor "
                f"{rep.get('noise_floor_m') or float('nan'):.4f} m (ratio {f.get('ratio_to_noise') or float('nan'):.2f})."]
    if rep.get("remaining", {}).get("text"):
        out += ["", rep["remaining"]["text"]]
    return out + [""]


def _overrides(ov: dict) -> str:
    """Scalars shown as values, fitted tables and curves by name only (they are in simulator_model.yaml)."""
    def show(v):
        if isinstance(v, float):
            return f"{v:.3g}"
        return "fitted (see simulator_model.yaml)" if isinstance(v, (dict, list)) else str(v)
    return ", ".join(f"`{k}` = {show(v)}" for k, v in ov.items())


def closed_loop_tables(rep: dict) -> str:
    """One closed-loop report (the ``report.json`` mapping) as markdown: the loop from geometry, the
    loop from the simulator and the CIR-level comparison, where present."""
    L = [f"### {rep.get('dataset')} ({rep['n_rows']} ranges, CV groups: {rep['cv_groups']}, held out by group)", ""]
    L += _loop("From geometry only", "geometry only", rep)
    L.append(f"Stopped: {rep['stop_reason']}.")
    if rep.get("revisions"):
        L.append(f"Revisions: {rep['revisions']}.")
    L += [""] + [f"- {n}" for n in rep.get("notes", [])] + [""]
    sl = rep.get("simulator_loop")
    if sl:
        L += _loop(f"From the simulator ({sl['setup']})", "simulator (median per geometry)", sl)
        L += [f"Stopped: {sl['stop_reason']}.", ""]
        r = rep.get("routes") or {}
        if r:
            L += [f"Routes: from geometry {r['geometry_final_rmse_m']:.4f} m, from the simulator "
                  f"{r['simulator_final_rmse_m']:.4f} m (ratio {r['ratio']:.2f}, goal <= {r['goal_ratio']}: "
                  f"{'met' if r['met'] else 'not met'}).", ""]
    c = rep.get("cir_level")
    if c and "before" in c:
        b, a = c["before"], c["after"]
        L += [f"**CIR level** ({c['n_measured']} held-out measured CIRs, sessions {len(c['heldout_sessions'])}; "
              f"overrides: {_overrides(c['overrides'])})", "",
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
        loop = c.get("loop") or {}
        if loop.get("steps"):
            g = loop.get("goal") or {}
            L += ["", f"CIR-level loop (held-out sessions; goal AUC <= {g.get('auc_max')} and every W/IQR <= "
                      f"{g.get('w_iqr_max')}: {'met' if g.get('met') else 'not met'}):", "",
                  "| step | added | traced from | held-out AUC | fit-half AUC | max W/IQR | worst feature |",
                  "|---|---|---|---|---|---|---|"]
            for st in loop["steps"]:
                w = st.get("w_iqr") or {}
                worst = max(w, key=lambda k: w[k] if w[k] is not None else -1) if w else ""
                L.append(f"| {st['step']} | {st['added']} | {st.get('traced_from') or ''} | {st['auc']:.3f} | "
                         f"{st['auc_fit']:.3f} | {st['max_w_iqr']:.2f} | {worst} |")
            L += ["", f"Stopped: {loop.get('stop_reason')}"]
        L += ["", "| parameter | lowers distance by | moves it by | best value |", "|---|---|---|---|"]
        for r in c["sensitivity"]:
            L.append(f"| {r['parameter']} | {r['improvement']:.3f} | {r['effect']:.3f} | {r['best_value']} |")
        L.append("")
    return "\n".join(L)


def markdown_tables(report_dirs) -> str:
    """The tables of every closed-loop report folder in ``report_dirs`` (each holding a
    ``report.json``), one after another, as ``experiments/closed_loop_tables.py`` prints them."""
    import json

    return "".join(closed_loop_tables(json.loads((Path(d) / "report.json").read_text())) + "\n" for d in report_dirs)
