"""Write a :func:`uwbml.diagnosis.loop.diagnose` report: report.json, report.md, figures."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from uwbml.io.derived import derived_columns

from ..reporting import Report, jsonable
from .structure import expand_diag

__all__ = ["write_diagnosis_report", "REPORT_KEYS"]

#: keys of report.json (issue 3 shape, then the extras)
REPORT_KEYS = ("n_rows", "target", "baseline", "steps", "final", "remaining_structure",
               "geometry_only", "excluded_rows", "model_effects", "stop_reason", "cv_groups",
               "noise_floor_m", "noise_floor", "verdict", "remaining")


def _column(df: pd.DataFrame, name: str) -> pd.Series:
    """A covariate of ``df`` by name (raw, derived or ``diag.<KEY>``; NaN when absent)."""
    if name in df.columns:
        return df[name]
    d = derived_columns(df)
    if name in d.columns:
        return d[name]
    if name.startswith("diag.") and "diag" in df.columns:
        ex = expand_diag(df["diag"])
        if name in ex.columns:
            return ex[name]
    return pd.Series(np.nan, index=df.index)


def _fmt(v: Any) -> str:
    return f"{v:.4f}" if isinstance(v, float) else str(v)


def _verdict_lines(rep: dict[str, Any]) -> list[str]:
    f, b = rep["final"], rep["baseline"]
    floor, nf = rep.get("noise_floor_m"), rep.get("noise_floor") or {}
    ratio = f.get("ratio_to_noise")
    verdict = str(rep.get("verdict", "open")).upper()
    if floor is None:
        head = f"**Verdict: {verdict}** (no noise floor could be estimated: {nf.get('method', 'no repeated ranges')})."
    else:
        head = (f"**Verdict: {verdict}**: final RMSE {_fmt(f['rmse_m'])} m is {ratio:.2f}x the noise floor "
                f"{_fmt(floor)} m ({nf.get('method')}, {nf.get('n_pairs')} pairs; robust {_fmt(nf.get('robust_m'))} m); "
                "the loop is closed within 1.3x.")
    start = "the starting model" if rep.get("start_model", {}).get("source") or rep.get("start_model", {}).get(
        "simulate") else "geometry only"
    return [head, "",
            f"Baseline ({start}) RMSE {_fmt(b['rmse_m'])} m -> final {_fmt(f['rmse_m'])} m (MAE {_fmt(b['mae_m'])} -> "
            f"{_fmt(f['mae_m'])} m, P95 {_fmt(b['p95_abs_m'])} -> {_fmt(f['p95_abs_m'])} m) in {len(rep['steps'])} "
            f"step(s).  Every after-step number is measured minus the updated model re-run through the simulator "
            f"at the held-out rows' geometries and conditions, the model fitted on the other CV groups "
            f"({rep.get('cv_groups')}).", ""]


def _markdown(rep: dict[str, Any], figures: list[str]) -> str:
    lines = ["# Diagnosis report", "", *_verdict_lines(rep)]
    if rep.get("figures_skipped"):
        lines += [f"No figures: {rep['figures_skipped']}.", ""]
    rem = rep.get("remaining") or {}
    if rem.get("text"):
        lines += [f"Where the unexplained error lives: {rem['text']}", ""]
    lines += [f"Rows analysed: {rep['n_rows']} (target `{rep['target']}`); excluded: "
              f"{rep.get('excluded_rows', {}).get('count', 0)} {rep.get('excluded_rows', {}).get('reasons', {})}.", "",
              "| step | hypothesis | mechanism | scope | explained | RMSE (m) | MAE (m) | P95 abs (m) | fitted-offset RMSE (m) |",
              "|---|---|---|---|---|---|---|---|---|"]
    b = rep["baseline"]
    lines.append(f"| 0 | start | | | | {_fmt(b['rmse_m'])} | {_fmt(b['mae_m'])} | {_fmt(b['p95_abs_m'])} | |")
    for k, s in enumerate(rep["steps"], 1):
        lines.append(f"| {k} | `{s['effect']}` | {s.get('mechanism', '')} | {s.get('scope', '')} | {s['explained']} | "
                     f"{_fmt(s['rmse_m'])} | {_fmt(s['mae_m'])} | {_fmt(s['p95_abs_m'])} | {_fmt(s.get('fitted_rmse_m'))} |")
    lines += ["", f"Stopped: {rep.get('stop_reason', '')}.", ""]
    for k, s in enumerate(rep["steps"], 1):
        alts = s.get("alternatives") or []
        if not alts:
            continue
        lines += [f"**Step {k}** (`{s['effect']}`, {s['explained']}; CV RMSE {_fmt(s.get('cv_rmse_m'))} m from "
                  f"{_fmt(s.get('cv_rmse_before_m'))} m, {s.get('n_params')} parameters). Next best:", "",
                  "| hypothesis | CV RMSE (m) | parameters | MSE above chosen (m^2) | fold SE (m^2) | folds won | relation |",
                  "|---|---|---|---|---|---|---|"]
        for a in alts:
            rel = "rival (as good, neither contains the other)" if a.get("rival") else (
                "nested" if a.get("nested") else "worse")
            lines.append(f"| `{a['key']}` | {_fmt(a['cv_rmse_m'])} | {a['n_params']} | {a['delta_mse_m2']:.3g} | "
                         f"{a['se_m2']:.3g} | {a['folds_won']} | {rel} |")
        for ev in s.get("evidence") or []:
            tests = "; ".join(f"{k2} = {v['F']:.3g} (p = {v['p_value']:.3g})" for k2, v in ev.items() if k2 != "rival")
            lines.append(f"\nEvidence against `{ev['rival']}` (encompassing F tests, in sample): {tests}.")
        lines.append("")
    lines += ["## Remaining structure", "", "| structure | covariate | by | R^2 out of sample | null P95 | explains |",
              "|---|---|---|---|---|---|"]
    for r in rep["remaining_structure"]:
        lines.append(f"| {r.get('structure', 'covariate')} | {r['covariate']} | {r.get('by', '')} | {_fmt(r['score'])} | "
                     f"{_fmt(r.get('null_p95'))} | {r.get('explains', '')} |")
    lines += ["", "## Updated model (`model.yaml`, simulator effect registry)", "",
              "predicted distance = true distance + the sum of these effects' offsets; "
              "`uwbml diagnose DATA --model model.yaml` starts from it and `uwbml simulate` runs it.", ""]
    for m in rep.get("model_effects", []):
        label = f" (label `{m['label']}`)" if m.get("label") else ""
        lines.append(f"- `{m['name']}`{label}: `{json.dumps(jsonable(m.get('params', {})))[:300]}`")
    for n in rep.get("notes", []):
        lines.append(f"- note: {n}")
    if "cir_level" in rep:
        lines += ["", _cir_markdown(rep["cir_level"])]
    if figures:
        lines += ["", "## Figures (held-out residual before / after each step)", ""] + [
            f"![{Path(p).stem}]({p})" for p in figures]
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
    loop = c.get("loop") or {}
    if loop.get("steps"):
        goal = loop.get("goal") or {}
        out += ["", "### CIR-level loop (each step traced from the most discriminative feature, added, re-simulated)", "",
                f"Goal on the held-out sessions: AUC <= {goal.get('auc_max')} and every feature's W/IQR <= "
                f"{goal.get('w_iqr_max')}: **{'met' if goal.get('met') else 'not met'}**.  AUC: a classifier telling "
                "measured from simulated CIRs, cross-validated with whole sessions held out.", "",
                "| step | added | traced from | held-out AUC | fit-half AUC | max W/IQR (feature) | top features |",
                "|---|---|---|---|---|---|---|"]
        for st in loop["steps"]:
            w = st.get("w_iqr") or {}
            worst = max(w, key=lambda k: w[k] if w[k] is not None else -1) if w else ""
            top = ", ".join(f"{t['feature']} ({t['importance']:.3f})" for t in (st.get("top_features") or [])[:3])
            out.append(f"| {st['step']} | {st.get('added')} | {st.get('traced_from') or ''} | {_fmt(st.get('auc'))} | "
                       f"{_fmt(st.get('auc_fit'))} | {_fmt(st.get('max_w_iqr'))} ({worst}) | {top} |")
        floor = loop.get("sampling_floor") or {}
        if floor:
            out += ["", f"Sampling floor (a perfect simulator on the same held-out sessions): "
                    f"`{json.dumps(jsonable({k: v for k, v in floor.items() if not isinstance(v, dict)}))[:300]}`"]
        if loop.get("stop_reason"):
            out += ["", f"Stopped: {loop['stop_reason']}"]
    sens = c.get("sensitivity") or []
    if sens:
        out += ["", "Which parameter moves the distance (same seed, one parameter at a time):", "",
                "| parameter | improvement | largest change | best value |", "|---|---|---|---|"]
        for r in sens[:12]:
            out.append(f"| {r.get('parameter')} | {_fmt(r.get('improvement'))} | {_fmt(r.get('effect'))} | "
                       f"{r.get('best_value')} |")
    if c.get("overrides") is not None:
        out += ["", f"Fitted overrides: `{json.dumps(jsonable(c['overrides']))[:400]}`"]
    return "\n".join(out) + "\n"


#: most levels drawn in their own colour in a scoped step's figure
FIGURE_LEVELS = 8


def _save(fig, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=80)


def _binned_map(ax, x, y, r, title, vmax):
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(r)
    if not ok.any():
        return None
    h, xe, ye = np.histogram2d(x[ok], y[ok], bins=20, weights=r[ok])
    c, _, _ = np.histogram2d(x[ok], y[ok], bins=[xe, ye])
    with np.errstate(invalid="ignore"):
        m = np.where(c > 0, h / c, np.nan)
    im = ax.pcolormesh(xe, ye, m.T, cmap="RdBu_r", vmin=-vmax, vmax=vmax)
    ax.set_title(title)
    ax.set_xlabel("tag x (m)")
    return im


def _figures(rep: dict[str, Any], df: pd.DataFrame, out: Path) -> list[str]:
    """Per step: the held-out residual against the step's covariate before and after it (coloured by
    the scope's level for a scoped step; a map over the tag position for a spatial one)."""
    trace = rep.get("_trace")
    if not trace or not rep["steps"]:
        return []
    from ..extras import require

    require("matplotlib", "the diagnosis figures")
    from matplotlib.figure import Figure

    rows = df.loc[trace["index"]]
    res = trace["residuals"]
    (out / "figures").mkdir(parents=True, exist_ok=True)
    paths = []
    for k, step in enumerate(rep["steps"], 1):
        before, after = np.asarray(res[k - 1], float), np.asarray(res[k], float)
        mech, scope = step.get("mechanism"), step.get("scope", "global")
        fig = Figure(figsize=(10, 3.6))
        axes = fig.subplots(1, 2, sharey=True)
        if mech == "spatial" or scope == "region":
            x, y = _column(rows, "tag_x_m").to_numpy(float), _column(rows, "tag_y_m").to_numpy(float)
            vmax = float(np.nanpercentile(np.abs(before), 95)) or 1e-3
            for ax, r, title in ((axes[0], before, "before"), (axes[1], after, "after")):
                im = _binned_map(ax, x, y, r, f"step {k} {title}: {step['effect']}", vmax)
            axes[0].set_ylabel("tag y (m)")
            if im is not None:
                fig.colorbar(im, ax=list(axes), label="mean residual (m)")
            name = f"figures/step{k}_spatial.png"
        else:
            covs = [c for c in step["covariates"] if c and c != scope] or [scope if scope != "global" else "true_distance_m"]
            cov = covs[0]
            x = _column(rows, cov)
            cat = not pd.api.types.is_numeric_dtype(x.dtype) or pd.api.types.is_bool_dtype(x.dtype)
            xs = pd.factorize(x.astype(str))[0] if cat else x.to_numpy(float)
            groups = None
            if scope not in ("global", "region") and scope != cov and scope in rows.columns:
                lv = rows[scope].astype(str).to_numpy()
                top = pd.Series(lv).value_counts().index[:FIGURE_LEVELS]
                groups = [(g, lv == g) for g in top]
            for ax, r, title in ((axes[0], before, "before"), (axes[1], after, "after")):
                if groups:
                    for g, m in groups:
                        ax.scatter(xs[m], r[m], s=3, alpha=0.4, label=str(g))
                else:
                    ax.scatter(xs, r, s=3, alpha=0.4)
                ax.axhline(0, color="k", lw=0.5)
                ax.set_title(f"step {k} {title}: {step['effect']}", fontsize=9)
                ax.set_xlabel(cov)
            if groups:
                axes[1].legend(title=scope, fontsize=7, markerscale=3)
            axes[0].set_ylabel("held-out residual (m)")
            if cat:
                labels = pd.factorize(x.astype(str))[1]
                for ax in axes:
                    ax.set_xticks(range(len(labels)), labels, rotation=45, fontsize=7)
            name = f"figures/residual_vs_{re.sub(r'[^A-Za-z0-9_.-]', '_', cov)}_step{k}.png"
        if not (mech == "spatial" or scope == "region"):  # the map's colour bar has its own layout
            fig.tight_layout()
        _save(fig, out / name)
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
    from ..extras import MissingExtraError

    try:
        figures = _figures(report, df, out) if df is not None else []
        skipped = None
    except MissingExtraError as exc:  # the report stands without its figures; it says why
        figures, skipped = [], str(exc)
    payload = jsonable({k: v for k, v in report.items() if not k.startswith("_")})
    if figures:
        payload["figures"] = figures
    if skipped:
        payload["figures_skipped"] = skipped
    return Report("diagnose", payload, _markdown(payload, figures)).write(out)
