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

from pydantic import BaseModel, ConfigDict, Field

from ..evaluation.report import Report
from ..evaluation.tdoa_table6 import tdoa_schedule_table

__all__ = ["P6_TABLE_6", "SCHEMES", "SETUPS", "Config", "markdown", "run"]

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
    data = {"p6_table6": rows, "episodes": n_ep, "slots_per_episode": slots, "seed": cfg.seed}
    return Report("tdoa_table6", data, markdown(data))


def markdown(rep: dict) -> str:
    L = ["# P6 Table 6: fixed vs changing TDOA initiators (ours | P6)", "",
         "P50 / P95 3-D error, cm. P6: classic TDOA = FI-CR, FlexTDOA = CI-CR.", "",
         "| position | N | scheme | ours P50 | ours P95 | P6 P50 | P6 P95 |", "|---|---|---|---|---|---|---|"]
    for r in rep["p6_table6"]:
        p50 = "-" if r["paper_p50_cm"] is None else f"{r['paper_p50_cm']:.1f}"
        p95 = "-" if r["paper_p95_cm"] is None else f"{r['paper_p95_cm']:.1f}"
        L.append(f"| {r['position']} | {r['N']} | {r['scheme']} | {r['p50_cm']:.1f} | {r['p95_cm']:.1f} | {p50} | {p95} |")
    return "\n".join(L) + "\n"
