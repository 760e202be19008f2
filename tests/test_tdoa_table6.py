"""experiments/tdoa_table6.py: P6 Table 6's direction (changing initiators beat a fixed one in NLOS)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_quick_table6_rotating_initiators_beat_fixed(tmp_path):
    subprocess.run([sys.executable, str(ROOT / "experiments" / "tdoa_table6.py"), "--out", str(tmp_path), "--quick"],
                   check=True, cwd=ROOT, capture_output=True, timeout=120)
    rows = json.loads((tmp_path / "report.json").read_text())["p6_table6"]
    cell = {(r["position"], r["N"], r["scheme"]): r for r in rows}
    assert {r["scheme"] for r in rows} == {"fi_fr", "fi_cr", "ci_fr", "ci_cr"}
    for pos in ("P1", "P4"):
        # P6 Table 6 at N = 10: FlexTDOA (CI-CR) P95 is 0.66x (P1) and 0.56x (P4) the classic (FI-CR).
        # Quick run (4 episodes x 200 slots, seed 0): 0.42x and 0.76x; 0.85 leaves room for the
        # P95's sampling spread over 800 slots without accepting "no difference"
        assert cell[(pos, 10, "ci_cr")]["p95_cm"] < 0.85 * cell[(pos, 10, "fi_cr")]["p95_cm"]
        assert cell[(pos, 10, "fi_cr")]["paper_p95_cm"] is not None
    # issue 19: where the gap to P6 is.  LOS at P1 matches P6 Table 5 (quick run: mean squared log
    # ratio 0.014, ratios 0.77-1.16; 0.05 allows ratios of 0.8-1.25 throughout), so the Table 6 gap
    # is the obstruction: fitted on P1 (one panel) its misfit falls 1.64 -> 0.04 (bound: a tenth).
    # P4 (held out: two panels) is not predicted: with the P1 obstruction every P4 median is below
    # P6's (full run 0.37-0.71x), i.e. an obstructed link costs more at P4 than at P1
    ol = json.loads((tmp_path / "report.json").read_text())["obstruction_loop"]
    assert ol["los_misfit"] < 0.05
    assert ol["fitted"]["p1_misfit"] < ol["default"]["p1_misfit"] / 10
    assert ol["fitted_delta_m"][0] + ol["fitted_delta_m"][1] < sum(ol["default"]["delta_m"])
    assert all(r["p50_cm"] < r["paper_p50_cm"] for r in ol["fitted"]["p4"])
    assert all(r["p50_cm"] > r["paper_p50_cm"] for r in ol["default"]["p4"])  # the unfitted one overshoots
