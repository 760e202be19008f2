"""How separable are the generator's LOS and NLOS CIRs at all?  The supervised ceiling.

The registered experiment ``p4_cir_ceiling``: options, outputs and details in
``uwbml/experiments/p4_cir_ceiling.py`` (``python experiments/p4_cir_ceiling.py --help``).
``--out`` is now a report folder (required), no longer an optional JSON file.
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("p4_cir_ceiling", argv)


if __name__ == "__main__":
    sys.exit(main())
