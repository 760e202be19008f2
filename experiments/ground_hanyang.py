"""Ground roughness of the outdoor scene fitted to Hanyang 2025 LOS ranges, checked on held-out heights (issue 19).

The registered experiment ``ground_hanyang``: options, outputs and details in
``uwbml/experiments/ground_hanyang.py`` (``python experiments/ground_hanyang.py --help``).
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("ground_hanyang", argv)


if __name__ == "__main__":
    sys.exit(main())
