"""P4 self-learning NLOS detection and mitigation, reproduced beside the paper (issue 4).

The registered experiment ``p4_self_learning``: options, outputs and details in
``uwbml/experiments/p4_self_learning.py`` (``python experiments/p4_self_learning.py --help``).
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("p4_self_learning", argv)


if __name__ == "__main__":
    sys.exit(main())
