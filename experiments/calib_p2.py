"""P2's linear distance calibration (thesis, P2 appendix A, eqs. (16)-(17)) and its Table VIII.

The registered experiment ``calib_p2``: options, outputs and details in
``uwbml/experiments/calib_p2.py`` (``python experiments/calib_p2.py --help``).
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("calib_p2", argv)


if __name__ == "__main__":
    sys.exit(main())
