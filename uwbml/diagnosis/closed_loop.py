"""Shared driver of the closed-loop experiment scripts (``experiments/closed_loop_*.py``).

A script supplies how to load its dataset; this module runs :func:`diagnose` on it
(full or quick), writes the report and provides the common command line.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

from .loop import diagnose
from .report import write_diagnosis_report

__all__ = ["run_closed_loop", "closed_loop_main"]

#: loader(data_root_or_None) -> ImportResult
Loader = Callable[[str | None], object]


def run_closed_loop(load: Loader, out: Path, *, quick: bool = False, root: str | None = None, quick_rows: int | None = None) -> dict:
    """Import, diagnose and report; ``quick`` trims the loop (3 steps, 10 permutations) and,
    with ``quick_rows``, subsamples deterministically."""
    t0 = time.time()
    imp = load(root)
    df = imp.frame
    if quick and quick_rows is not None and len(df) > quick_rows:
        df = df.sample(n=quick_rows, random_state=0).sort_index()
    rep = diagnose(df, max_steps=3 if quick else 6, n_permutations=10 if quick else 20, rng=0)
    rep["import_counts"] = {k: v for k, v in imp.counts.items() if isinstance(v, (int, float, dict))}
    rep["quick"] = quick
    rep["runtime_s"] = round(time.time() - t0, 1)
    write_diagnosis_report(rep, out, df=df)
    return rep


def closed_loop_main(argv, description: str, load: Loader, *, quick_rows: int | None = None) -> int:
    """``--out DIR [--quick] [--data-root DIR]``; prints a JSON summary."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--data-root", default=None)
    args = ap.parse_args(argv)
    rep = run_closed_loop(load, args.out, quick=args.quick, root=args.data_root, quick_rows=quick_rows)
    summary = {"report": str(args.out / "report.json"), "baseline": rep["baseline"], "final": rep["final"],
               "effects": [s["effect"] for s in rep["steps"]], "runtime_s": rep["runtime_s"]}
    print(json.dumps(summary, indent=2))
    return 0
