"""Close the loop on the Hanyang 2025 static ranges (issue 3, section 3).

The registered experiment ``closed_loop_hanyang``: options, outputs and details in
``uwbml/experiments/closed_loop_hanyang.py`` (``python experiments/closed_loop_hanyang.py --help``).
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("closed_loop_hanyang", argv)


if __name__ == "__main__":
    sys.exit(main())
