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

import sys

from uwbml.diagnosis.closed_loop import closed_loop_main
from uwbml.io.importers import ImportResult, read_kolakowski2018
from uwbml.paths import data_root


def load(root: str | None):
    imp = read_kolakowski2018(data_root(root) / "kolakowski2018")
    # range level: the CIRs are not needed here
    return ImportResult(frame=imp.frame.drop(columns=["cir_re", "cir_im"]), counts=imp.counts)


if __name__ == "__main__":
    sys.exit(closed_loop_main(None, __doc__.splitlines()[0], load, quick_rows=None))
