"""Close the loop on the Hanyang 2025 static ranges (issue 3, section 3; first part).

Imports the static LOS/NLOS files (2-60 m, many antenna heights) from the data root,
starts from the geometry-only model (predicted = true distance) and runs
``uwbml.diagnosis.diagnose``: rank what explains the residual out of sample (CV by
session, i.e. by held-out distance/height file), fit the best library effect, subtract,
repeat.  Writes ``OUT/report.json`` (diagnose shape), ``OUT/report.md`` and figures.

Usage::

    python experiments/closed_loop_hanyang.py --out out/closed_loop_hanyang [--quick] [--data-root DIR]

``--quick`` (used by the test suite) subsamples 8000 rows, 10 permutations, 3 steps.
Not done yet: writing the found effects back into simulator configs, CIR level (this
dataset has no CIRs).
"""

from __future__ import annotations

import sys

from uwbml.diagnosis.closed_loop import closed_loop_main
from uwbml.io.importers import read_hanyang2025_static
from uwbml.paths import data_root


def load(root: str | None):
    return read_hanyang2025_static(data_root(root) / "hanyang2025", errors="skip")


if __name__ == "__main__":
    sys.exit(closed_loop_main(None, __doc__.splitlines()[0], load, quick_rows=8000))
