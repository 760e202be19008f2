"""Z-score correction vs regression baselines (seed 002, Tables II-V), simulated and on Hanyang 2025.

The registered experiment ``calib_smaoui``: options, outputs and details in
``uwbml/experiments/calib_smaoui.py`` (``python experiments/calib_smaoui.py --help``).
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("calib_smaoui", argv)


if __name__ == "__main__":
    sys.exit(main())
