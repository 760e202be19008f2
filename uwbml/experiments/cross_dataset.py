"""Cross-dataset benchmark (issue 14): train on each measured dataset in the data root, test on every other.

Runs :func:`uwbml.evaluation.cross_dataset.run_cross_dataset` (see that module for the cells,
the methods and the baselines) with one session-split seed (``seed``), or, when ``seeds``
is given, :func:`~uwbml.evaluation.cross_dataset.run_cross_dataset_seeds` over several
split seeds (``seed`` is then not used).  ``--quick``: at most 4000 rows (whole sessions)
per dataset.

Writes, with one seed: ``OUT/report.json``, ``OUT/report.md`` and
``OUT/figures/cross_dataset_heatmap.png``.  With ``seeds``: one such report per split seed
in ``OUT/seed_<s>/``, and ``OUT/summary.json``, ``OUT/summary.md``,
``OUT/figures/cross_dataset_seeds.png`` over the splits; ``OUT/report.json`` /
``OUT/report.md`` then hold that summary too.

The old script's ``--config`` (a train YAML) is now ``--train-config``: ``--config FILE`` is
the YAML of the settings below, as for every registered experiment.

Usage::

    uwbml run cross_dataset --out DIR [--quick] [--config FILE]
    python experiments/cross_dataset.py --out DIR [--quick] [--data-root DIR] [--seed 0] [--train-config YAML]
    python experiments/cross_dataset.py --out DIR [--quick] --seeds 0 1 2 3 4
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from ..evaluation.report import Report

__all__ = ["Config", "run", "summary"]


class Config(BaseModel):
    """Settings of the cross-dataset benchmark."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    data_root: str | None = Field(None, description="data root (default: UWBML_DATA or ../shared/datasets)")
    seed: int = Field(0, description="session-split seed (with one split)")
    train_config: str | None = Field(
        None, description="train YAML (default configs/models/dw1000-diag-gbt.yaml; its representation is replaced "
                          "by the diagnostic features common to every dataset); the old script's --config")
    seeds: tuple[int, ...] | None = Field(
        None, min_length=1,
        description="several session-split seeds: one report per seed and a summary over them (overrides seed)")


def run(cfg: Config, out: Path, quick: bool = False) -> Report:
    """One split (``report.*``) or several (``seed_<s>/report.*`` and ``summary.*``)."""
    from ..evaluation.cross_dataset import run_cross_dataset, run_cross_dataset_seeds
    from . import written_report

    out = Path(out)
    if cfg.seeds:
        s = run_cross_dataset_seeds(out, list(cfg.seeds), root=cfg.data_root, quick=quick, config=cfg.train_config)
        return Report("cross_dataset", dict(s), (out / "summary.md").read_text())
    run_cross_dataset(out, root=cfg.data_root, quick=quick, seed=cfg.seed, config=cfg.train_config)
    return written_report("cross_dataset", out)


def summary(rep: dict[str, Any]) -> dict[str, Any]:
    """What the script prints: MAE (m) per cell and method (one split), or the mean ratio to the
    constant-offset baseline per cell and method (several split seeds)."""
    if "seeds" in rep:
        ratio = {k: {m: (v.get(m) or {}).get("ratio_mean") for m in ("model", "default", "adapted_k50")}
                 for k, v in rep["cells"].items()}
        return {"seeds": rep["seeds"], "ratio_to_constant_offset_mean": ratio}
    mae = {k: {m: (v.get(m) or {}).get("regression", {}).get("mae_m") for m in ("none", "constant", "default", "adapted_k50")}
           for k, v in rep["cells"].items()}
    return {"runtime_s": rep["runtime_s"], "mae_m": mae}
