"""report.json, report.md and heatmaps of :func:`uwbml.evaluation.cross_dataset.run_cross_dataset`."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..reporting import Report, jsonable, write_json

__all__ = ["METHODS", "SUMMARY_METHODS", "summarise_seeds", "write_report", "write_summary"]

#: methods in table order
METHODS = ("none", "constant", "sklearn_rf", "model", "default", "adapted", "adapted_k10", "adapted_k50")


def _f(x: Any, fmt: str = ".3f") -> str:
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def _heatmaps(report: dict, out: Path) -> list[str]:
    from ..extras import require

    require("matplotlib", "the cross-dataset heatmap")
    from matplotlib.figure import Figure

    names = list(report["domains"])
    n = len(names)
    panels = (("default", "regression", "mae_m", "MAE default / constant offset", True),
              ("adapted", "classification", "balanced_accuracy", "balanced accuracy, adapted (unlabelled)", False))
    fig = Figure(figsize=(5.2 * len(panels), 4.2), constrained_layout=True)
    for j, (method, kind, key, title, ratio) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), j + 1)
        M = np.full((n, n), np.nan)
        for a, an in enumerate(names):
            for b, bn in enumerate(names):
                c = report["cells"].get(f"{an}->{bn}", {})
                m = c.get(method) or (c.get("default") if method == "adapted" else None) or {}
                v = (m.get(kind) or {}).get(key)
                if ratio and v is not None:
                    base = (c.get("constant") or {}).get("regression", {}).get("mae_m")
                    v = v / base if base else None
                M[a, b] = np.nan if v is None else v
        im = ax.imshow(M, cmap="RdYlGn_r" if ratio else "RdYlGn", vmin=(0.5 if ratio else 0.5),
                       vmax=(1.5 if ratio else 1.0))
        for a in range(n):
            for b in range(n):
                ax.text(b, a, f"{M[a, b]:.2f}" if np.isfinite(M[a, b]) else "n/a\n(no row scored)",
                        ha="center", va="center", fontsize=9)
        ax.set_xticks(range(n), names, rotation=30, ha="right")
        ax.set_yticks(range(n), names)
        ax.set_xlabel("test")
        ax.set_ylabel("train")
        ax.set_title(title, fontsize=10)
        fig.colorbar(im, ax=ax, shrink=0.8)
    (out / "figures").mkdir(exist_ok=True)
    path = out / "figures" / "cross_dataset_heatmap.png"
    fig.savefig(path, dpi=120)
    return [str(path.relative_to(out))]


def write_report(report: dict, out: Path) -> None:
    """Write the three outputs (JSON with NaN as null)."""
    report = jsonable(report)
    from ..extras import MissingExtraError

    try:
        report["figures"] = _heatmaps(report, out)
    except MissingExtraError as exc:  # the tables stand without the heatmap; the report says why
        report["figures"], report["figures_skipped"] = [], str(exc)
    doms = ", ".join(f"{k} ({v['rows']} rows, {v['sessions']} sessions)" for k, v in report["domains"].items())
    skipped = "; ".join(f"{k}: {v}" for k, v in report["skipped"].items())
    L = ["# Cross-dataset benchmark", "",
         f"Domains: {doms}." + (f" Skipped: {skipped}." if skipped else ""),
         "", f"Features (common to every domain): {', '.join(report['features'])}.", "",
         "Within a domain: its held-out sessions; across: the evaluation half of the test domain's sessions "
         "(the other half is the adaptation pool). MAE and RMSE in metres; LOS harm = LOS-rows MAE after / "
         "before - 1 (+5 % is the issue's limit); ratio = MAE / constant-offset MAE (<= 0.85 is the goal).", ""]
    if report.get("figures_skipped"):
        L += [f"No heatmap: {report['figures_skipped']}.", ""]
    for f in report.get("figures", []):
        L += [f"![heatmap]({f})", ""]
    L += ["## Range-error correction", "",
          "| train -> test | n | " + " | ".join(f"{m} MAE" for m in METHODS) + " | default ratio | default LOS harm | adapted_k50 ratio | OOD share |",
          "|---|---|" + "---|" * (len(METHODS) + 4)]
    def reg(c: dict, m: str) -> dict:
        return (c.get(m) or {}).get("regression") or {}

    for key, c in report["cells"].items():
        if not c.get("n_range_truth", c["n_eval"]):
            continue  # a range-only label set: classification only
        mae = {m: reg(c, m).get("mae_m") for m in METHODS}
        base = mae["constant"]
        ratio = {m: _f(mae[m] / base, ".2f") if mae[m] is not None and base else "" for m in METHODS}
        L.append(f"| {key} | {c.get('n_range_truth', c['n_eval'])} | " + " | ".join(_f(mae[m]) for m in METHODS)
                 + f" | {ratio['default']} | {_f(reg(c, 'default').get('los_harm'), '+.1%')} | "
                   f"{ratio['adapted_k50']} | {_f((c.get('default') or {}).get('ood_share'), '.1%')} |")
    L += ["", "## NLOS classification (balanced accuracy / AUC)", "",
          "On the rows each method scores (in brackets when not all: the default gives no NLOS probability "
          "for out-of-distribution rows).", "",
          "| train -> test | " + " | ".join(m for m in METHODS if m not in ("none", "constant")) + " |",
          "|---|" + "---|" * (len(METHODS) - 2)]
    for key, c in report["cells"].items():
        cells = []
        for m in METHODS:
            if m in ("none", "constant"):
                continue
            k = (c.get(m) or {}).get("classification") or {}
            sc = k.get("scored")
            cells.append(f"{_f(k.get('balanced_accuracy'))} / {_f(k.get('auc'))}"
                         + (f" ({_f(sc, '.0%')})" if sc is not None and sc < 0.995 else "") if k else "")
        L.append(f"| {key} | " + " | ".join(cells) + " |")
    L += ["", "## Models", "", "| trained on | rows | policy | alpha | tau | NLOS threshold |", "|---|---|---|---|---|---|"]
    for k, m in report["models"].items():
        L.append(f"| {k} | {m['n_train']} | {m['policy']} | {m['alpha']} | {m['tau']} | {_f(m['threshold'])} |")
    L += ["", f"Runtime {report['runtime_s']} s (quick: {report['quick']}, seed {report['seed']})."]
    Report("cross_dataset", report, "\n".join(L) + "\n").write(out)


#: methods of the across-seeds summary (the adapted ones only exist across datasets)
SUMMARY_METHODS = ("none", "constant", "sklearn_rf", "model", "default", "adapted", "adapted_k50")


def summarise_seeds(reports: list[dict]) -> dict[str, Any]:
    """Per cell and method, over the split seeds: MAE / constant-offset ratio (mean, min, max),
    LOS harm (median, and the share of splits at or under +5 %), balanced accuracy (mean)."""
    cells: dict[str, Any] = {}
    for key in reports[0]["cells"]:
        per = [r["cells"][key] for r in reports if key in r["cells"]]
        row: dict[str, Any] = {"splits": len(per)}
        for m in SUMMARY_METHODS:
            ratio, harm, ba = [], [], []
            for c in per:
                reg = (c.get(m) or {}).get("regression") or {}
                base = ((c.get("constant") or {}).get("regression") or {}).get("mae_m")
                if reg.get("mae_m") is not None and base:
                    ratio.append(reg["mae_m"] / base)
                if reg.get("los_harm") is not None and math.isfinite(reg["los_harm"]):
                    harm.append(reg["los_harm"])
                cls = (c.get(m) or {}).get("classification") or {}
                if cls.get("balanced_accuracy") is not None and math.isfinite(cls["balanced_accuracy"]):
                    ba.append(cls["balanced_accuracy"])
            if not (ratio or ba):
                continue
            row[m] = {"ratio_mean": float(np.mean(ratio)) if ratio else None,
                      "ratio_min": float(np.min(ratio)) if ratio else None,
                      "ratio_max": float(np.max(ratio)) if ratio else None,
                      "ratios": [float(x) for x in ratio],
                      "los_harm_median": float(np.median(harm)) if harm else None,
                      "los_harm_within_5pct": float(np.mean(np.asarray(harm) <= 0.05)) if harm else None,
                      "balanced_accuracy_mean": float(np.mean(ba)) if ba else None}
        cells[key] = row
    return {"seeds": [r["seed"] for r in reports], "cells": cells}


def _summary_figure(summary: dict, out: Path) -> list[str]:
    from ..extras import require

    require("matplotlib", "the cross-dataset figure")
    from matplotlib.figure import Figure

    keys = list(summary["cells"])
    methods = [m for m in SUMMARY_METHODS if m != "constant"]
    fig = Figure(figsize=(max(6.0, 1.9 * len(keys)), 4.2), constrained_layout=True)
    ax = fig.add_subplot(1, 1, 1)
    w = 0.8 / len(methods)
    for j, m in enumerate(methods):
        for i, k in enumerate(keys):
            r = (summary["cells"][k].get(m) or {}).get("ratios") or []
            x = i - 0.4 + (j + 0.5) * w
            ax.scatter(np.full(len(r), x), r, s=14, color=f"C{j}", label=m if i == 0 else None, alpha=0.8)
            if r:
                ax.hlines(np.mean(r), x - w / 2, x + w / 2, color=f"C{j}", lw=2)
    ax.set_yscale("log")  # a model extrapolating across datasets is off by 10-40x; 0.85 must stay readable
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axhline(0.85, color="k", lw=0.8, ls="--")
    ax.set_xticks(range(len(keys)), keys, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("MAE / constant-offset MAE (log)")
    ax.set_title(f"{len(summary['seeds'])} session splits (dots), mean (bar); dashed: 0.85 goal", fontsize=10)
    ax.legend(fontsize=8, ncol=3)
    (out / "figures").mkdir(exist_ok=True)
    path = out / "figures" / "cross_dataset_seeds.png"
    fig.savefig(path, dpi=120)
    return [str(path.relative_to(out))]


def write_summary(reports: list[dict], out: Path) -> dict[str, Any]:
    """``summary.json`` / ``summary.md`` (and the figure) of runs over several split seeds."""
    s = jsonable(summarise_seeds(reports))
    from ..extras import MissingExtraError

    try:
        s["figures"] = _summary_figure(s, out)
    except MissingExtraError as exc:
        s["figures"], s["figures_skipped"] = [], str(exc)
    write_json(out / "summary.json", s)
    L = ["# Cross-dataset benchmark over session splits", "",
         f"Seeds {s['seeds']} (each: its own held-out sessions and adaptation pools; per-seed reports in "
         "seed_*/). Ratio = MAE / constant-offset MAE, mean [min, max] over the splits; LOS harm: median, "
         "and the share of splits with harm <= +5 %; BA: balanced accuracy, mean.", ""]
    if s.get("figures_skipped"):
        L += [f"No figure: {s['figures_skipped']}.", ""]
    for f in s["figures"]:
        L += [f"![splits]({f})", ""]
    L += ["| train -> test | method | ratio | LOS harm (median) | harm <= 5 % | BA |", "|---|---|---|---|---|---|"]
    for key, row in s["cells"].items():
        for m in SUMMARY_METHODS:
            v = row.get(m)
            if not v:
                continue
            rng = f"{_f(v['ratio_mean'], '.2f')} [{_f(v['ratio_min'], '.2f')}, {_f(v['ratio_max'], '.2f')}]" \
                if v["ratio_mean"] is not None else ""
            L.append(f"| {key} | {m} | {rng} | {_f(v['los_harm_median'], '+.0%')} | "
                     f"{_f(v['los_harm_within_5pct'], '.0%')} | {_f(v['balanced_accuracy_mean'])} |")
    (out / "summary.md").write_text("\n".join(L) + "\n")
    return s
