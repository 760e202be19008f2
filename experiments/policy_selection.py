"""How the correction policy's selection carries over to held-out sessions (issue 14).

The registered experiment ``policy_selection``: options, outputs and details in
``uwbml/experiments/policy_selection.py`` (``python experiments/policy_selection.py --help``).
It now needs ``--out DIR`` (it writes report.json / report.md there) and still prints the
numbers as JSON.
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("policy_selection", argv)


if __name__ == "__main__":
    sys.exit(main())
