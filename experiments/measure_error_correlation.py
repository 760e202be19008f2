"""Measure how fast range errors decorrelate along a moving tag's path (Hanyang 2025 dynamic).

The registered experiment ``measure_error_correlation``: options, outputs and details in
``uwbml/experiments/measure_error_correlation.py`` (``python experiments/measure_error_correlation.py --help``).
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("measure_error_correlation", argv)


if __name__ == "__main__":
    sys.exit(main())
