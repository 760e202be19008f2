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

    uwbml run tdoa_table6 --out DIR [--quick] [--config FILE]   # FILE: seed, episodes, slots_per_episode
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..evaluation.report import Report
from ..evaluation.tdoa_table6 import tdoa_schedule_table

__all__ = ["DEFAULT_DELTA_M", "DELTA_GRID_M", "P6_TABLE_5_P1", "P6_TABLE_6", "SCHEMES", "SETUPS", "SPREAD_GRID_M", "Config",
           "log_misfit", "markdown", "obstruction_loop", "run"]

#: P6 Table 6: position -> method -> N -> (P50 cm, P95 cm); classic TDOA = FI-CR, FlexTDOA = CI-CR
P6_TABLE_6 = {
    "P1": {"fi_cr": {5: (16.5, 45.1), 7: (17.3, 48.1), 10: (14.5, 48.8)},
           "ci_cr": {5: (15.5, 44.6), 7: (11.8, 35.4), 10: (10.6, 32.4)}},
    "P4": {"fi_cr": {5: (55.5, 167.7), 7: (32.5, 89.6), 10: (32.6, 106.9)},
           "ci_cr": {5: (40.3, 176.5), 7: (22.5, 79.3), 10: (22.3, 59.4)}},
}
#: our stand-ins for P6's obstructions: P1 one panel in front of A1; P4 a second panel that
#: hides several anchors (here A0, A5, A9 when present) besides A1
SETUPS = {"P1": (1,), "P4": (0, 1, 5, 9)}
SCHEMES = ("fi_fr", "fi_cr", "ci_fr", "ci_cr")
#: P6 Table 5 (LOS), position P1 (the same rail position as Table 6's P1): scheme -> N -> (P50, P95) cm
P6_TABLE_5_P1 = {"fi_fr": {5: (13.6, 30.2), 7: (14.1, 28.5), 10: (7.9, 16.1)},
                 "ci_cr": {5: (12.3, 26.6), 7: (10.8, 23.0), 10: (10.1, 19.4)}}
#: the obstruction's extra path ``delta_m + Exp(delta_spread_m)`` tried by the fit on P1 (m)
DELTA_GRID_M = (0.0, 0.05, 0.1, 0.2, 0.3)
SPREAD_GRID_M = (0.02, 0.05, 0.1, 0.2, 0.3)
#: the env's default obstruction (not fitted): 0.3 m + Exp(0.3 m)
DEFAULT_DELTA_M = (0.3, 0.3)


def _cells(pos: str, n_ep: int, slots: int, seed: int, delta=DEFAULT_DELTA_M, schemes=("fi_cr", "ci_cr")) -> list[dict]:
    rows = []
    for n in (5, 7, 10):
        ob = tuple(a for a in SETUPS[pos] if a < n) if pos in SETUPS else ()
        res = tdoa_schedule_table(n_anchors=n, obstructed=ob, fixed_initiator=1, n_episodes=n_ep, slots_per_episode=slots,
                                  seed=seed, schemes=schemes, delta_m=delta[0], delta_spread_m=delta[1])
        table = P6_TABLE_5_P1 if pos == "LOS-P1" else P6_TABLE_6[pos]
        for sc in schemes:
            paper = table[sc][n]
            rows.append({"position": pos, "N": n, "scheme": sc, "p50_cm": 100 * res[sc]["p50_err_m"],
                         "p95_cm": 100 * res[sc]["p95_err_m"], "paper_p50_cm": paper[0], "paper_p95_cm": paper[1]})
    return rows


def log_misfit(rows: list[dict]) -> float:
    """Mean squared log ratio of our P50 and P95 to the paper's over the rows."""
    r = [np.log(x[f"{q}_cm"] / x[f"paper_{q}_cm"]) for x in rows for q in ("p50", "p95")]
    return float(np.mean(np.square(r)))


def obstruction_loop(n_ep: int, slots: int, seed: int, *, quick: bool = False) -> dict:
    """Issue 19 item 3: trace P6 Table 6's gap.  (1) LOS at P1 against P6 Table 5: is the gap there
    already?  (2) The obstruction's extra path fitted on Table 6's P1 rows (one panel, A1) by a
    grid search; (3) Table 6's P4 rows (held out: two panels, several anchors) before and after."""
    los = _cells("LOS-P1", n_ep, slots, seed, schemes=("fi_fr", "ci_cr"))
    grid = []
    step = 2 if quick else 1  # quick: every other grid value (9 of 25, the full run's optimum among them)
    for dm in DELTA_GRID_M[::step]:
        for ds in SPREAD_GRID_M[::step]:
            grid.append({"delta_m": dm, "delta_spread_m": ds,
                         "p1_misfit": log_misfit(_cells("P1", n_ep, slots, seed + 100, delta=(dm, ds)))})
    best = min(grid, key=lambda g: g["p1_misfit"])
    fitted = (best["delta_m"], best["delta_spread_m"])
    out = {"los_p1": los, "los_misfit": log_misfit(los), "grid": grid, "fitted_delta_m": list(fitted)}
    for name, delta in (("default", DEFAULT_DELTA_M), ("fitted", fitted)):
        p1, p4 = _cells("P1", n_ep, slots, seed, delta=delta), _cells("P4", n_ep, slots, seed, delta=delta)
        cell = {(r["N"], r["scheme"]): r for r in p4}
        out[name] = {"delta_m": list(delta), "p1": p1, "p4": p4, "p1_misfit": log_misfit(p1), "p4_misfit": log_misfit(p4),
                     # P6 at P4, N = 5: FlexTDOA's median 40.3 cm beats the classic's 55.5
                     "p4_n5_flex_beats_classic_p50": bool(cell[5, "ci_cr"]["p50_cm"] < cell[5, "fi_cr"]["p50_cm"])}
    return out




class Config(BaseModel):
    """Settings of the P6 Table 6 run (episodes and slots default to 4 x 200 quick, 20 x 500 full)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    seed: int = Field(0, ge=0)
    episodes: int | None = Field(None, ge=1)
    slots_per_episode: int | None = Field(None, ge=10)


def run(cfg: Config, out: Path, quick: bool = False) -> Report:  # noqa: ARG001 - out: the registry writes
    """Every (position, N, scheme) cell of P6 Table 6, ours beside P6's."""
    n_ep, slots = (4, 200) if quick else (20, 500)
    n_ep = cfg.episodes or n_ep
    slots = cfg.slots_per_episode or slots
    rows = []
    for pos, obstructed in SETUPS.items():
        for n in (5, 7, 10):
            ob = tuple(a for a in obstructed if a < n)
            res = tdoa_schedule_table(n_anchors=n, obstructed=ob, fixed_initiator=1, n_episodes=n_ep,
                                      slots_per_episode=slots, seed=cfg.seed, schemes=SCHEMES)
            for scheme in SCHEMES:
                r = res[scheme]
                paper = P6_TABLE_6[pos].get(scheme, {}).get(n)
                rows.append({"position": pos, "N": n, "obstructed": list(ob), "scheme": scheme,
                             "p50_cm": 100 * r["p50_err_m"], "p95_cm": 100 * r["p95_err_m"], "mean_cm": 100 * r["mean_err_m"],
                             "paper_p50_cm": paper[0] if paper else None, "paper_p95_cm": paper[1] if paper else None})
    data = {"p6_table6": rows, "episodes": n_ep, "slots_per_episode": slots, "seed": cfg.seed,
            "obstruction_loop": obstruction_loop(n_ep, slots, cfg.seed, quick=quick)}
    return Report("tdoa_table6", data, markdown(data))


def markdown(rep: dict) -> str:
    L = ["# P6 Table 6: fixed vs changing TDOA initiators (ours | P6)", "",
         "P50 / P95 3-D error, cm. P6: classic TDOA = FI-CR, FlexTDOA = CI-CR.", "",
         "| position | N | scheme | ours P50 | ours P95 | P6 P50 | P6 P95 |", "|---|---|---|---|---|---|---|"]
    for r in rep["p6_table6"]:
        p50 = "-" if r["paper_p50_cm"] is None else f"{r['paper_p50_cm']:.1f}"
        p95 = "-" if r["paper_p95_cm"] is None else f"{r['paper_p95_cm']:.1f}"
        L.append(f"| {r['position']} | {r['N']} | {r['scheme']} | {r['p50_cm']:.1f} | {r['p95_cm']:.1f} | {p50} | {p95} |")
    ol = rep.get("obstruction_loop")
    if ol:
        L += ["", "## Where the gap is (issue 19)", "",
              f"LOS at P1 against P6 Table 5 (mean squared log ratio {ol['los_misfit']:.3f}):", "",
              "| N | scheme | ours P50 | ours P95 | P6 T5 P50 | P6 T5 P95 |", "|---|---|---|---|---|---|"]
        L += [f"| {r['N']} | {r['scheme']} | {r['p50_cm']:.1f} | {r['p95_cm']:.1f} | {r['paper_p50_cm']:.1f} "
              f"| {r['paper_p95_cm']:.1f} |" for r in ol["los_p1"]]
        d, f = ol["default"], ol["fitted"]
        L += ["", f"Obstruction extra path fitted on P1 (grid of {len(ol['grid'])}): delta = "
              f"{f['delta_m'][0]:.2f} m + Exp({f['delta_m'][1]:.2f} m) (default {d['delta_m'][0]:.2f} + "
              f"Exp({d['delta_m'][1]:.2f})). P4 is held out.", "",
              "| obstruction | P1 misfit (fit) | P4 misfit (held out) | P4 N=5 FlexTDOA beats classic (P6: yes) |",
              "|---|---|---|---|"]
        L += [f"| {k} | {v['p1_misfit']:.3f} | {v['p4_misfit']:.3f} | {v['p4_n5_flex_beats_classic_p50']} |"
              for k, v in (("default", d), ("fitted", f))]
        L += ["", "| position | N | scheme | default P50 / P95 | fitted P50 / P95 | P6 P50 / P95 |", "|---|---|---|---|---|---|"]
        for a, b in zip(d["p1"] + d["p4"], f["p1"] + f["p4"], strict=True):
            L.append(f"| {a['position']} | {a['N']} | {a['scheme']} | {a['p50_cm']:.1f} / {a['p95_cm']:.1f} | "
                     f"{b['p50_cm']:.1f} / {b['p95_cm']:.1f} | {a['paper_p50_cm']:.1f} / {a['paper_p95_cm']:.1f} |")
    return "\n".join(L) + "\n"
