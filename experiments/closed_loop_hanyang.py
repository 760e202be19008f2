"""Close the loop on the Hanyang 2025 static ranges (issue 3, section 3).

Imports the static LOS/NLOS files (2-60 m, antenna heights 0.5-2 m) from the data
root, starts from the geometry-only model (predicted = true distance) and runs
``uwbml.diagnosis.diagnose``: rank what explains the residual out of sample (CV by
session, i.e. by held-out distance/height file), fit the best library effect, add it
to the range model as a registered simulator effect, recompute the residual from that
model, repeat.  Writes ``OUT/report.json`` (diagnose shape), ``OUT/report.md``,
figures and ``OUT/model.yaml``; ``--write-config`` also writes the model into
``configs/`` (the committed result: ``configs/fitted/hanyang2025_static.yaml``).
This dataset has no CIRs, so there is no CIR-level section.

Usage::

    python experiments/closed_loop_hanyang.py --out out/closed_loop_hanyang \
        [--write-config configs/fitted/hanyang2025_static.yaml] [--quick] [--data-root DIR]

``--quick`` (used by the test suite and ``uwbml demo``): 8000 rows, 10 permutations, 3 steps.
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("closed_loop_hanyang", argv)


if __name__ == "__main__":
    sys.exit(main())
