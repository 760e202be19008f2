"""P6 Table 6 (FlexTDOA) beside ours: fixed vs rotating TDOA initiators with obstructed anchors.

The registered experiment ``tdoa_table6`` (``uwbml run tdoa_table6``): details in
``uwbml/experiments/tdoa_table6.py``.  Usage: ``python experiments/tdoa_table6.py --out DIR [--quick] [--seed S]``.
"""

from __future__ import annotations

import argparse
import json
import sys

from uwbml.experiments import run_experiment
from uwbml.experiments.tdoa_table6 import markdown


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--quick", action="store_true", help="4 episodes x 200 slots per cell (seconds)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    path = run_experiment("tdoa_table6", a.out, config={"seed": a.seed}, quick=a.quick)
    print(markdown(json.loads(path.read_text())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
