"""Train the learned anchor-selection and TDOA-initiator policies and compare them with the baselines (issue 7).

The registered experiment ``train_anchor_policy``: options, outputs and details in
``uwbml/experiments/train_anchor_policy.py`` (``python experiments/train_anchor_policy.py --help``).
``--env-option KEY=VALUE`` may be given once with several values or repeated (the repeats are
joined here, as before).
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main

FLAG = "--env-option"


def join_repeated(argv: list[str], flag: str = FLAG) -> list[str]:
    """``argv`` with every ``flag`` occurrence's values gathered behind its first one
    (``--env-option a=1 --quick --env-option b=2`` -> ``--env-option a=1 b=2 --quick``)."""
    rest, values, first = [], [], None
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok == flag or tok.startswith(flag + "="):
            if first is None:
                first = len(rest)
            if tok != flag:
                values.append(tok.split("=", 1)[1])
            i += 1
            while tok == flag and i < len(argv) and not argv[i].startswith("-"):
                values.append(argv[i])
                i += 1
            continue
        rest.append(tok)
        i += 1
    if first is None:
        return list(argv)
    return rest[:first] + [flag, *values] + rest[first:]


def main(argv=None) -> int:
    return cli_main("train_anchor_policy", join_repeated(sys.argv[1:] if argv is None else list(argv)))


if __name__ == "__main__":
    sys.exit(main())
