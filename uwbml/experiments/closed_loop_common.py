"""The closed loop on one of the shared measured datasets, as a registered experiment.

Shared by :mod:`.closed_loop_hanyang` and :mod:`.closed_loop_kolakowski`: the settings and the
run around :func:`uwbml.diagnosis.closed_loop.run_closed_loop`, which writes the report.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["ClosedLoopConfig", "run_on", "summary"]


class ClosedLoopConfig(BaseModel):
    """Settings of a closed-loop run (quick: 3 steps, 10 permutations, fewer rows)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    data_root: str | None = Field(None, description="data root (default: UWBML_DATA or ../shared/datasets)")
    write_config: str | None = Field(None, description="also write the fitted model here (configs/fitted/<name>.yaml)")
    cir: bool | None = Field(None, description="run the CIR-level comparison (default: when the data has CIRs)")
    simulator: bool = Field(True, description="also run the loop that starts from the simulator")


def run_on(dataset_key: str, name: str, cfg: ClosedLoopConfig, out: Path, quick: bool):
    from ..diagnosis.closed_loop import DATASETS, run_closed_loop
    from . import written_report

    run_closed_loop(DATASETS[dataset_key], out, quick=quick, root=cfg.data_root,
                    write_config=None if cfg.write_config is None else Path(cfg.write_config),
                    cir=cfg.cir, simulator=cfg.simulator)
    return written_report(name, out)


def summary(rep: dict[str, Any]) -> dict[str, Any]:
    """What the scripts print: the closed loop's short form."""
    from ..diagnosis.closed_loop import summary as short

    return short(rep)
