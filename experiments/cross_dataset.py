"""Cross-dataset benchmark (issue 14): train on each measured dataset in the data root, test on every other.

The registered experiment ``cross_dataset``: options, outputs and details in
``uwbml/experiments/cross_dataset.py`` (``python experiments/cross_dataset.py --help``).
The old ``--config`` (a train YAML) is now ``--train-config``.
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("cross_dataset", argv)


if __name__ == "__main__":
    sys.exit(main())
