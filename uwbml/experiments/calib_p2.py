"""P2's linear distance calibration (thesis, P2 appendix A, eqs. (16)-(17)) and its Table VIII.

As in P2: four device pairs (one tag, four anchors: pair-specific antenna delays), LOS in an
office, ranges at 2, 5 and 10 m (P2: ~3000 per distance, 30 min), one line
``measured = p0 * true + p1`` per pair fitted by least squares and inverted.  Table VIII
reports the mean and standard deviation of all errors before and after calibration on the
calibration sets themselves; we report that (in-sample) and the same on an independent
held-out campaign.  Decawave -> simulated ``dw1000``, 3db Access -> simulated ``3db``
(6.5 GHz channel only; P2's 3db rows pool three channels).

    uwbml run calib_p2 --out out/calib_p2 [--quick]      (or python experiments/calib_p2.py)

Writes DIR/report.json (key ``p2_table8``) and DIR/report.md.
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from pydantic import BaseModel, ConfigDict

from ..evaluation.report import Report
from ..mitigation.calibration.linear_frame import LinearFrameCalibration

__all__ = ["ANCHORS", "DISTANCES_M", "PAPER_TABLE8", "Config", "markdown", "run", "simulate_pairs", "stats_cm"]

# P2 Table VIII: mean / std of the distance error (cm)
PAPER_TABLE8 = {
    ("3db", "before"): (-0.79, 16.09),
    ("3db", "after"): (-0.05, 6.54),
    ("dw1000", "before"): (-7.56, 4.79),
    ("dw1000", "after"): (0.00, 3.14),
}
PAPER_NAME = {"dw1000": "Decawave", "3db": "3db Access"}
DISTANCES_M = (2.0, 5.0, 10.0)
ANCHORS = ("A1", "A2", "A3", "A4")


def simulate_pairs(device: str, repeats: int, seed: int, environment: str = "office_los") -> pd.DataFrame:
    from ..channel.link import ChannelConfig
    from ..sim.config import SimulationConfig
    from ..sim.links import LinkBatch
    from ..sim.simulator import simulate_links

    d = np.tile(DISTANCES_M, len(ANCHORS))
    anchors = np.repeat(ANCHORS, len(DISTANCES_M))
    a = np.tile([0.0, 0.0, 1.2], (len(d), 1))
    t = np.c_[d, np.zeros(len(d)), np.full(len(d), 1.2)]
    links = LinkBatch.from_positions(a, t, anchor_id=anchors, tag_id="T0",
                                     session=np.array([f"{x}/{y:g}m" for x, y in zip(anchors, d, strict=True)]))
    cfg = SimulationConfig(
        devices=(device,), channel=ChannelConfig(environment=environment), store_cir=False,
        fresh_channel_per_repeat=True,
        effects=({"name": "antenna_delay", "params": {"unit_seed": 11}},),
    )
    res = simulate_links(links, device, seed, config=cfg, repeats=repeats)
    cols = ["session", "device", "anchor_id", "tag_id", "measured_distance_m", "true_distance_m", "los"]
    return res.table.select(cols).to_pandas()


def stats_cm(df: pd.DataFrame) -> tuple[float, float]:
    e = 100.0 * (df["measured_distance_m"] - df["true_distance_m"]).to_numpy(dtype=float)
    return float(np.mean(e)), float(np.std(e, ddof=1))


class Config(BaseModel):
    """No settings: the seeds and the campaign are P2's setup (quick: 200 ranges per distance and pair)."""

    model_config = ConfigDict(extra="forbid", frozen=True)


def table8(quick: bool, log) -> tuple[list[dict], dict]:
    repeats = 200 if quick else 3000
    rows, cal_dicts = [], {}
    for k, device in enumerate(("dw1000", "3db")):
        ref = simulate_pairs(device, repeats, 100 + k)
        held = simulate_pairs(device, repeats, 200 + k)
        cal = LinearFrameCalibration.calibrate_from_frame(ref, per_anchor=True)
        cal_dicts[device] = cal.to_dict()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # extrapolated rows are counted below
            ref_c, held_c = cal.apply(ref), cal.apply(held)
        n_ext = int((ref_c["calibration_status"] == "extrapolated").sum() + (held_c["calibration_status"] == "extrapolated").sum())
        for case, frame in (("before", ref), ("after", ref_c)):
            m_in, s_in = stats_cm(frame)
            m_ho, s_ho = stats_cm(held if case == "before" else held_c)
            pm, ps = PAPER_TABLE8[(device, case)]
            rows.append({
                "device": device, "paper_device": PAPER_NAME[device], "case": f"{case} calibration",
                "ours_mean_cm": m_in, "ours_std_cm": s_in,
                "ours_heldout_mean_cm": m_ho, "ours_heldout_std_cm": s_ho,
                "paper_mean_cm": pm, "paper_std_cm": ps,
                "n_ranges": int(len(frame)), "n_extrapolated_after": n_ext if case == "after" else 0, "pairs": len(ANCHORS), "distances_m": list(DISTANCES_M),
            })
            log(f"{device} {case}: {m_in:.2f} / {s_in:.2f} cm (paper {pm} / {ps})")
    return rows, cal_dicts


def run(cfg: Config, out: Path, quick: bool = False) -> Report:  # noqa: ARG001 - no settings
    """P2 Table VIII beside ours, in sample and on a held-out campaign."""
    t0 = time.time()

    def log(msg):
        print(f"[{time.time() - t0:6.1f} s] {msg}", file=sys.stderr)

    rows, cals = table8(quick, log)
    runtime = time.time() - t0
    cmd = "python experiments/calib_p2.py --out " + str(out) + (" --quick" if quick else "")
    return Report("calib_p2", {"p2_table8": rows, "calibrations": cals, "quick": quick, "runtime_s": runtime,
                               "command": cmd}, markdown(rows, cmd, runtime))


def markdown(rows, cmd, runtime_s) -> str:
    lines = ["# P2 Table VIII: distance error before and after linear calibration", "",
             f"Command: `{cmd}` ({runtime_s:.1f} s).", "",
             "| device | case | ours mean [cm] | ours std [cm] | held-out mean [cm] | held-out std [cm] | paper mean [cm] | paper std [cm] |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['paper_device']} ({r['device']}) | {r['case']} | {r['ours_mean_cm']:.2f} | {r['ours_std_cm']:.2f} | "
                     f"{r['ours_heldout_mean_cm']:.2f} | {r['ours_heldout_std_cm']:.2f} | {r['paper_mean_cm']:.2f} | {r['paper_std_cm']:.2f} |")
    return "\n".join(lines) + "\n"
