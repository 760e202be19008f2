"""Close the loop on the Kolakowski 2018 ranges and CIRs (issue 3, section 3).

The registered experiment ``closed_loop_kolakowski``: options, outputs and details in
``uwbml/experiments/closed_loop_kolakowski.py`` (``python experiments/closed_loop_kolakowski.py --help``).
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("closed_loop_kolakowski", argv)


if __name__ == "__main__":
    sys.exit(main())
