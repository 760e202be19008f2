"""Seed 001 (De Preter et al.): range-bias model, LM positioning and anchor autocalibration.

The registered experiment ``calib_depreter``: options, outputs and details in
``uwbml/experiments/calib_depreter.py`` (``python experiments/calib_depreter.py --help``).
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("calib_depreter", argv)


if __name__ == "__main__":
    sys.exit(main())
