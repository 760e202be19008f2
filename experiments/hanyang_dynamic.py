"""Position accuracy on the Hanyang 2025 dynamic runs: our localisation beside the authors' LS and ESKF.

The registered experiment ``hanyang_dynamic``: options, outputs and details in
``uwbml/experiments/hanyang_dynamic.py`` (``python experiments/hanyang_dynamic.py --help``).
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("hanyang_dynamic", argv)


if __name__ == "__main__":
    sys.exit(main())
