"""Write a :func:`uwbml.diagnosis.loop.diagnose` report: report.json, report.md, figures."""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .attribution import _column

__all__ = ["write_diagnosis_report", "REPORT_KEYS"]

#: keys of report.json (issue 3 shape, then the extras)
REPORT_KEYS = ("n_rows", "target", "baseline", "steps", "final", "remaining_structure",
               "geometry_only", "excluded_rows", "model_effects", "stop_reason", "cv_groups")


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_jsonable(v) for v in x.tolist()]
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    return x


def _fmt(v: Any) -> str:
    return f"{v:.4f}" if isinstance(v, float) else str(v)


def _markdown(rep: dict[str, Any], figures: list[str]) -> str:
    lines = ["# Diagnosis report", "",
             f"Rows analysed: {rep['n_rows']} (target `{rep['target']}`, CV groups: {rep.get('cv_groups')}); "
             f"excluded: {rep.get('excluded_rows', {}).get('count', 0)} "
             f"{rep.get('excluded_rows', {}).get('reasons', {})}.", "",
             "All errors are out of sample (group cross-validation).", "",
             "| step | effect | covariates | explained | RMSE (m) | MAE (m) | P95 abs (m) |",
             "|---|---|---|---|---|---|---|"]
    b = rep["baseline"]
    start = "starting model" if rep.get("start_model", {}).get("source") else "geometry only"
    lines.append(f"| 0 | {start} | | | {_fmt(b['rmse_m'])} | {_fmt(b['mae_m'])} | {_fmt(b['p95_abs_m'])} |")
    for k, s in enumerate(rep["steps"], 1):
        lines.append(f"| {k} | {s['effect']} | {', '.join(s['covariates'])} | {s['explained']} | "
                     f"{_fmt(s['rmse_m'])} | {_fmt(s['mae_m'])} | {_fmt(s['p95_abs_m'])} |")
    f = rep["final"]
    lines += ["", f"Final: RMSE {_fmt(f['rmse_m'])} m, MAE {_fmt(f['mae_m'])} m, P95 {_fmt(f['p95_abs_m'])} m. "
              f"Stopped: {rep.get('stop_reason', '')}.", "", "## Remaining structure", "",
              "| covariate | R^2 out of sample | explains |", "|---|---|---|"]
    for r in rep["remaining_structure"]:
        lines.append(f"| {r['covariate']} | {_fmt(r['score'])} | {r.get('explains', '')} |")
    lines += ["", "## Updated model (`model.yaml`, simulator effect registry)", "",
              "predicted distance = true distance + the sum of these effects' offsets; "
              "`uwbml diagnose DATA --model model.yaml` starts from it and `uwbml simulate` runs it.", ""]
    for m in rep.get("model_effects", []):
        label = f" (label `{m['label']}`)" if m.get("label") else ""
        lines.append(f"- `{m['name']}`{label}: `{json.dumps(_jsonable(m.get('params', {})))[:300]}`")
    for n in rep.get("notes", []):
        lines.append(f"- note: {n}")
    if "cir_level" in rep:
        lines += ["", _cir_markdown(rep["cir_level"])]
    if figures:
        lines += ["", "## Figures", ""] + [f"![{Path(p).stem}]({p})" for p in figures]
    return "\n".join(lines) + "\n"


def _cir_markdown(c: dict[str, Any]) -> str:
    """A summary of a ``cir_level`` section (measured vs simulated CIR features, before/after the fit)."""
    if "error" in c:
        return f"## CIR level\n\nNot compared: {c['error']}\n"
    before, after = c.get("before", {}), c.get("after", {})
    out = ["## CIR level (measured vs simulated CIRs, held-out sessions)", "",
           f"{c.get('n_measured')} measured CIRs of device `{c.get('device')}` against CIRs simulated for the same "
           f"geometry and condition (condition map {c.get('condition_map')}).  Distance = mean over features of the "
           "Wasserstein distance divided by the measured feature's IQR; AUC = cross-validated classifier "
           "telling measured from simulated (0.5: indistinguishable).", "",
           "| | distance | per-condition distance | AUC |", "|---|---|---|---|",
           f"| before | {_fmt(before.get('distance'))} | {_fmt(before.get('condition_distance'))} | {_fmt(before.get('auc'))} |",
           f"| after | {_fmt(after.get('distance'))} | {_fmt(after.get('condition_distance'))} | {_fmt(after.get('auc'))} |",
           "", "| feature | Wasserstein before | after |", "|---|---|---|"]
    for f, v in (before.get("wasserstein") or {}).items():
        out.append(f"| {f} | {_fmt(v)} | {_fmt((after.get('wasserstein') or {}).get(f))} |")
    pc_b, pc_a = before.get("per_condition") or {}, after.get("per_condition") or {}
    if pc_b:
        out += ["", "| condition | distance before | after | AUC before | after |", "|---|---|---|---|---|"]
        for k, v in pc_b.items():
            a = pc_a.get(k, {})
            out.append(f"| {k} | {_fmt(v.get('distance'))} | {_fmt(a.get('distance'))} | {_fmt(v.get('auc'))} | "
                       f"{_fmt(a.get('auc'))} |")
    sens = c.get("sensitivity") or []
    if sens:
        out += ["", "Which parameter moves the distance (same seed, one parameter at a time):", "",
                "| parameter | improvement | largest change | best value |", "|---|---|---|---|"]
        for r in sens[:12]:
            out.append(f"| {r.get('parameter')} | {_fmt(r.get('improvement'))} | {_fmt(r.get('effect'))} | "
                       f"{r.get('best_value')} |")
    if c.get("overrides") is not None:
        out += ["", f"Fitted overrides: `{json.dumps(_jsonable(c['overrides']))[:400]}`"]
    return "\n".join(out) + "\n"


def _figures(rep: dict[str, Any], df: pd.DataFrame, out: Path) -> list[str]:
    trace = rep.get("_trace")
    if not trace or not rep["steps"]:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = df.loc[trace["index"]]
    res = trace["residuals"]
    (out / "figures").mkdir(parents=True, exist_ok=True)
    paths = []
    for k, step in enumerate(rep["steps"], 1):
        covs = step["covariates"] or [step.get("top_covariate", "")]
        for cov in [c for c in covs if c][:2]:
            x = _column(rows, cov)
            if x.isna().all():
                continue
            cat = not pd.api.types.is_numeric_dtype(x.dtype)
            xs = pd.factorize(x.astype(str))[0] if cat else x.to_numpy(float)
            fig, axes = plt.subplots(1, 2, figsize=(10, 3.5), sharey=True)
            for ax, r, title in ((axes[0], res[k - 1], "before"), (axes[1], res[k], "after")):
                ax.scatter(xs, r, s=3, alpha=0.4)
                ax.axhline(0, color="k", lw=0.5)
                ax.set_title(f"step {k} {title}: {step['effect']}")
                ax.set_xlabel(cov)
            axes[0].set_ylabel("residual (m)")
            if cat:
                labels = pd.factorize(x.astype(str))[1]
                for ax in axes:
                    ax.set_xticks(range(len(labels)), labels, rotation=45, fontsize=7)
            fig.tight_layout()
            name = f"figures/residual_vs_{re.sub(r'[^A-Za-z0-9_.-]', '_', cov)}_step{k}.png"
            fig.savefig(out / name, dpi=80)
            plt.close(fig)
            paths.append(name)
    return paths


def write_diagnosis_report(report: dict[str, Any], out_dir: str | os.PathLike, df: pd.DataFrame | None = None) -> Path:
    """Write ``report.json``, ``report.md`` and (with ``df``) before/after figures to ``out_dir``.

    Returns the path of ``report.json``.  Keys starting with ``_`` are not written;
    ``report["_model"]`` (the updated :class:`~uwbml.diagnosis.model.RangeModel`)
    becomes ``model.yaml``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model = report.get("_model")
    if model is not None:
        model.write(out / "model.yaml", header=(
            "# Range model updated by uwbml diagnose: predicted = true distance + sum of the effects' offsets.\n"
            "# Every entry is a registered simulator effect (uwbml.sim.effects); fitted out of sample, see report.json."))
    figures = _figures(report, df, out) if df is not None else []
    payload = _jsonable({k: v for k, v in report.items() if not k.startswith("_")})
    if figures:
        payload["figures"] = figures
    path = out / "report.json"
    path.write_text(json.dumps(payload, indent=2) + "\n")
    (out / "report.md").write_text(_markdown(payload, figures))
    return path
