"""Run the diagnosis loop on every open-world family (effects nobody declared to it).

The registered experiment ``open_world``: options, outputs and details in
``uwbml/experiments/open_world.py`` (``python experiments/open_world.py --help``).  Exit
status 1 when the loop raised on some case, as before.
"""

from __future__ import annotations

import argparse
import sys

from uwbml.experiments import cli_main
from uwbml.experiments.open_world import exit_status


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    cli_main("open_world", argv)
    out = argparse.ArgumentParser(add_help=False)
    out.add_argument("--out")
    return exit_status(out.parse_known_args(argv)[0].out)


if __name__ == "__main__":
    sys.exit(main())
