"""Close the loop on the Kolakowski 2018 ranges and CIRs (issue 3, section 3).

Imports the DecaRanging logs (DW1000 channel 2, LOS / NLOS / NDP in a furnished flat)
from the data root.  Range level: from the geometry-only model, ``uwbml.diagnosis.diagnose``
ranks what explains the residual out of sample (CV by session = held-out anchor-tag
geometry), adds the best library effect to the range model, repeats.  CIR level
(``uwbml.diagnosis.cir_level``): the measured CIRs against CIRs simulated for the
same device, geometry and condition (feature distributions, Wasserstein distances,
classifier two-sample AUC), which channel/device parameter moves that distance most,
and the configuration fitted to shrink it, before and after on held-out rows.

Writes ``OUT/report.json`` (diagnose shape + ``cir_level``), ``OUT/report.md``,
figures and ``OUT/model.yaml``; ``--write-config configs/fitted/kolakowski2018.yaml``
also writes the range model there and the fitted channel configuration beside it
(``kolakowski2018_channel.yaml``).

Usage::

    python experiments/closed_loop_kolakowski.py --out out/closed_loop_kolakowski \
        [--write-config configs/fitted/kolakowski2018.yaml] [--quick] [--no-cir] [--data-root DIR]

``--quick`` (used by the test suite): 10 permutations, 3 steps, a quick CIR-level pass.
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("closed_loop_kolakowski", argv)


if __name__ == "__main__":
    sys.exit(main())
