"""Run the diagnosis loop on every open-world family (effects nobody declared to it).

Every family of :data:`uwbml.diagnosis.open_world.FAMILIES` x seeds, and each real-data
injection of :data:`~uwbml.diagnosis.open_world.REAL_CASES` (when the shared data are under
the data root; the reference there is the loop's final RMSE on the clean frame), goes
through :func:`uwbml.diagnosis.diagnose` (``rng=0``) and
:func:`~uwbml.diagnosis.open_world.check_case` (final RMSE within 1.3x of the injected noise,
every injected effect named or honestly "ambiguous", no wrong library claim).

Writes ``OUT/report.json`` (``summary`` and ``cases``: one record per case; strict JSON, so
the NaN of a case without a value -- ``reference_m`` of a generated case, the numbers of a
case that raised -- is ``null``) and ``OUT/report.md`` (a table: family, seed, noise,
baseline, final, ratio, verdict, steps as mechanism/scope/explained, ok); the script prints
the summary as JSON.  The script's exit status is 0 when every case ran (whether or not it
passed), 1 when the loop raised on some case (:func:`exit_status`; ``uwbml run`` returns 0).

Usage::

    uwbml run open_world --out DIR [--quick] [--config FILE]
    python experiments/open_world.py --out out/open_world [--seeds N] [--quick]
        [--families a,b] [--no-real] [--data-root DIR]

``--quick`` (used by the test suite): one seed and no real data.
"""

from __future__ import annotations

import json
import math
import sys
import time
import traceback
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from ..diagnosis.open_world import (
    FAMILIES,
    REAL_CASES,
    OpenWorldCase,
    check_case,
    inject_real,
    make_case,
    real_frame,
)
from ..errors import ConfigError
from ..evaluation.report import Report

__all__ = ["Config", "exit_status", "run", "summary"]


class Config(BaseModel):
    """Settings of the open-world run (quick: one seed, no real data)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    seeds: int = Field(2, ge=1, description="seeds 0..N-1 per family (default 2; quick: 1)")
    families: tuple[str, ...] | None = Field(
        None, description="subset of the families (comma-separated, or several values; default: all)")
    real: bool = Field(True, description="run the real-data injections (when the data are under the data root)")
    data_root: str | None = Field(None, description="data root of the shared datasets")


def _record(
    case: OpenWorldCase, rep: dict | None, res: dict | None, error: str | None, wall_s: float
) -> dict:
    base = (rep or {}).get("baseline", {}).get("rmse_m", math.nan)
    return {
        "case": case.name,
        "family": case.family,
        "seed": case.seed,
        "n_rows": len(case.frame),
        "noise_m": case.noise_m,
        "reference_m": res["reference_m"] if res else math.nan,
        "baseline_m": base,
        "final_m": res["final_m"] if res else math.nan,
        "noise_floor_m": (rep or {}).get("noise_floor_m", math.nan),
        "ratio": res["ratio"] if res else math.nan,
        "verdict": (rep or {}).get("verdict", "?"),
        "steps": res["steps"] if res else [],
        "matched": res["matched"] if res else [],
        "wrong": res["wrong"] if res else [],
        "ok": bool(res and res["ok"]),
        "error": error,
        "components": [
            {
                "description": c.description,
                "accept": [list(p) for p in c.accept],
                "explained": c.explained,
                "amplitude_m": c.amplitude_m,
            }
            for c in case.components
        ],
        "description": case.description,
        "wall_s": wall_s,
    }


def _run(case: OpenWorldCase, diagnose, *, reference_m=None, background=()) -> dict:
    t0 = time.perf_counter()
    rep = res = err = None
    try:
        rep = diagnose(case.frame, rng=0)
        res = check_case(rep, case, reference_m=reference_m, background=background)
    except Exception as exc:  # a crash is a result here: record it, go on with the others
        err = f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}"
    rec = _record(case, rep, res, err, time.perf_counter() - t0)
    status = "ok" if rec["ok"] else ("ERROR" if err else "fail")
    print(
        f"{case.name}: {status} final/ref {rec['ratio']:.2f} steps {rec['steps']}", file=sys.stderr
    )
    return rec


def _fmt(x: float, digits: int = 4) -> str:
    return "nan" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _markdown(records: list[dict], summary: dict) -> str:
    lines = [
        "# Open-world diagnosis",
        "",
        f"{summary['n_ok']} of {summary['n_cases']} cases ok ({summary['n_errors']} errors). "
        "A case is ok when the final out-of-sample RMSE is within 1.3x of the injected noise "
        "(real data: of the loop's final RMSE on the clean frame), every injected effect is named "
        "(or the step says 'ambiguous' with it among the alternatives) and no step claims a wrong "
        "library explanation.",
        "",
        "| family | seed | noise (m) | baseline (m) | final (m) | ratio | verdict | steps | ok |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        noise = r["noise_m"] if math.isfinite(r["noise_m"]) else r["reference_m"]
        steps = "<br>".join(r["steps"]) or ("error" if r["error"] else "none")
        lines.append(
            f"| {r['family']} | {r['seed']} | {_fmt(noise)}{'' if math.isfinite(r['noise_m']) else ' (clean)'} "
            f"| {_fmt(r['baseline_m'])} | {_fmt(r['final_m'])} | {_fmt(r['ratio'], 2)} | {r['verdict']} "
            f"| {steps} | {'yes' if r['ok'] else 'ERROR' if r['error'] else 'no'} |"
        )
    lines += ["", "## Cases", ""]
    lines += [f"- **{r['case']}**: {r['description']}" for r in records]
    return "\n".join(lines) + "\n"


def run(cfg: Config, out: Path, quick: bool = False) -> Report:  # noqa: ARG001 - out: the registry writes
    """Every case through the loop and the checker; a case that raises is recorded and the run goes on."""
    names = (
        list(FAMILIES)
        if cfg.families is None
        else [n.strip() for item in cfg.families for n in item.split(",") if n.strip()]
    )
    unknown = [n for n in names if n not in FAMILIES]
    if unknown:
        raise ConfigError(f"unknown families {unknown}; choose from {', '.join(FAMILIES)}")
    seeds = [0] if quick else list(range(cfg.seeds))
    from ..diagnosis import diagnose  # heavy: after argument errors

    records = [_run(make_case(n, s), diagnose) for n in names for s in seeds]
    if cfg.real and not quick:
        clean: dict[str, dict] = {}
        for dataset, effect in REAL_CASES:
            case = inject_real(dataset, effect, 0, root=cfg.data_root)
            if case is None:
                print(f"{dataset}: not under the data root; skipped", file=sys.stderr)
                continue
            if dataset not in clean:
                clean[dataset] = diagnose(real_frame(dataset, cfg.data_root), rng=0)
            records.append(
                _run(
                    case,
                    diagnose,
                    reference_m=clean[dataset]["final"]["rmse_m"],
                    background=clean[dataset]["steps"],
                )
            )
    short = {
        "n_cases": len(records),
        "n_ok": sum(r["ok"] for r in records),
        "n_errors": sum(r["error"] is not None for r in records),
        "by_family": {
            f: f"{sum(r['ok'] for r in records if r['family'] == f)}/{sum(r['family'] == f for r in records)}"
            for f in dict.fromkeys(r["family"] for r in records)
        },
        "failed": [r["case"] for r in records if not r["ok"]],
    }
    return Report("open_world", {"summary": short, "cases": records}, _markdown(records, short))


def summary(rep: dict[str, Any]) -> dict[str, Any]:
    """What the script prints: the summary."""
    return rep["summary"]


def exit_status(out: str | Path) -> int:
    """The script's exit status from the written ``out/report.json``: 1 when the loop raised on a case."""
    rep = json.loads((Path(out) / "report.json").read_text())
    return 1 if rep["summary"]["n_errors"] else 0
