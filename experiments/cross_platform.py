"""Cross-platform evaluation of range-error models (issue 5; P3 sec. 4 reproduced and extended).

The registered experiment ``cross_platform``: options, outputs and details in
``uwbml/experiments/cross_platform.py`` (``python experiments/cross_platform.py --help``).
``--config FILE`` is the experiment YAML (default ``configs/experiments/cross_platform.yaml``),
as before.
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("cross_platform", argv)


if __name__ == "__main__":
    sys.exit(main())
