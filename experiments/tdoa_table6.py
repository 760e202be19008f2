"""P6 Table 6 (FlexTDOA) beside ours: fixed vs rotating TDOA initiators with obstructed anchors.

P6 (thesis ch. 5; seed 003 line 4297) measured the 3-D error of classic downlink TDOA
(fixed initiator, changing responders: FI-CR) and FlexTDOA (changing initiators:
CI-CR) with aluminium-foil panels obstructing anchor A1 (position P1) or A1 and the
anchors behind a second panel (P4), for N = 5, 7, 10 anchors and K = N - 1 responses.
Here the same comparison runs in :class:`uwbml.envs.tdoa_scheduling.TdoaSchedulingEnv`
(P6 Tables 1-2 timing and noise, CFO correction of P6 eqs. 9-12, an obstructed link
adding an extra path delta), with the FI-FR and CI-FR schemes as well.  P6's obstruction
size is not published, so the default delta (0.3 m + Exp(0.3 m)) is not fitted to the
table: compare directions and ratios, not centimetres.

Usage::

    python experiments/tdoa_table6.py --out DIR [--quick] [--seed S]

The experiment is registered: this is ``uwbml run tdoa_table6`` (uwbml/experiments/tdoa_table6.py).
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
