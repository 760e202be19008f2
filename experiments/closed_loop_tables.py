"""Print the closed-loop results as markdown tables (for notes and docs/closed_loop_results.md).

A formatter, not an experiment: :func:`uwbml.experiments.closed_loop_common.markdown_tables`
on the report folders of ``closed_loop_hanyang`` / ``closed_loop_kolakowski`` runs.

Usage::

    python experiments/closed_loop_tables.py out/closed_loop_hanyang out/closed_loop_kolakowski
"""

from __future__ import annotations

import sys

from uwbml.experiments.closed_loop_common import markdown_tables


def main(argv=None) -> int:
    print(markdown_tables(sys.argv[1:] if argv is None else argv), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
