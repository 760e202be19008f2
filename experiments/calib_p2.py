"""P2's linear distance calibration (thesis, P2 appendix A, eqs. (16)-(17)) and its Table VIII.

As in P2: four device pairs (one tag, four anchors: pair-specific antenna delays), LOS in an
office, ranges at 2, 5 and 10 m (P2: ~3000 per distance, 30 min), one line
``measured = p0 * true + p1`` per pair fitted by least squares and inverted.  Table VIII
reports the mean and standard deviation of all errors before and after calibration on the
calibration sets themselves; we report that (in-sample) and the same on an independent
held-out campaign.  Decawave -> simulated ``dw1000``, 3db Access -> simulated ``3db``
(6.5 GHz channel only; P2's 3db rows pool three channels).

    python experiments/calib_p2.py --out out/calib_p2 [--quick]

Writes DIR/report.json (key ``p2_table8``) and DIR/report.md.
"""

from __future__ import annotations

import sys

from uwbml.experiments import cli_main


def main(argv=None) -> int:
    return cli_main("calib_p2", argv)


if __name__ == "__main__":
    sys.exit(main())
