"""Fit, once, the simulator parameters that the seeds do not measure directly (thesis Table 3.3).

The registered experiment ``calibrate_obstacles``: options, outputs and details in
``uwbml/experiments/calibrate_obstacles.py`` (``python experiments/calibrate_obstacles.py --help``).
It now needs ``--out DIR`` and writes ``configs/`` only with ``--no-dry-run`` (``--dry-run``
is the default).
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("calibrate_obstacles", argv)


if __name__ == "__main__":
    sys.exit(main())
