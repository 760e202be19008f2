"""Close the loop on the Kolakowski 2018 ranges (issue 3, section 3; range level only so far).

Imports the DecaRanging logs (DW1000, LOS / NLOS / NDP in a furnished flat) from the data root,
starts from the geometry-only model (predicted = true distance) and runs
``uwbml.diagnosis.diagnose``: rank what explains the residual out of sample (CV by
session, i.e. by held-out recording geometry), fit the best library effect, subtract,
repeat.  Writes ``OUT/report.json`` (diagnose shape), ``OUT/report.md`` and figures.

Usage::

    python experiments/closed_loop_kolakowski.py --out out/closed_loop_kolakowski [--quick] [--data-root DIR]

``--quick`` (used by the test suite): 10 permutations, 3 steps (the dataset has 3518 ranges).
Not done yet: writing the found effects back into simulator configs, the CIR-level
comparison of measured and simulated CIRs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from uwbml.diagnosis import diagnose, write_diagnosis_report
from uwbml.io.importers import read_kolakowski2018
from uwbml.paths import data_root


def run(out: Path, *, quick: bool = False, root: str | None = None) -> dict:
    t0 = time.time()
    src = data_root(root) / "kolakowski2018"
    imp = read_kolakowski2018(src)
    df = imp.frame.drop(columns=["cir_re", "cir_im"])  # range level: the CIRs are not needed here
    # quick mode keeps every row (3518) and trims the loop instead
    rep = diagnose(df, max_steps=3 if quick else 6, n_permutations=10 if quick else 20, rng=0)
    rep["import_counts"] = {k: v for k, v in imp.counts.items() if isinstance(v, (int, float, dict))}
    rep["quick"] = quick
    rep["runtime_s"] = round(time.time() - t0, 1)
    write_diagnosis_report(rep, out, df=df)
    return rep


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--data-root", default=None)
    args = ap.parse_args(argv)
    rep = run(args.out, quick=args.quick, root=args.data_root)
    print(json.dumps({"report": str(args.out / "report.json"), "baseline": rep["baseline"], "final": rep["final"],
                      "effects": [s["effect"] for s in rep["steps"]], "runtime_s": rep["runtime_s"]}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
