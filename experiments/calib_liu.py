"""Seed 000 (Liu et al.) antenna-delay calibration: Tables II and III on simulated DW1000 devices.

The registered experiment ``calib_liu``: options, outputs and details in
``uwbml/experiments/calib_liu.py`` (``python experiments/calib_liu.py --help``).
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("calib_liu", argv)


if __name__ == "__main__":
    sys.exit(main())
