"""Cross-platform evaluation of range-error models (issue 5; P3 sec. 4 reproduced and extended).

Trains every configured pipeline on one simulated device and tests it on every device
measured at the same locations (train x test matrix), leaves one environment out, leaves
one device out, and applies DW1000-trained models to the real Kolakowski 2018 ranges
(:func:`uwbml.evaluation.cross_platform.run_evaluation`, which ``uwbml evaluate`` runs too).

The settings are the experiment YAML itself (schema
:class:`~uwbml.evaluation.cross_platform.CrossPlatformConfig`; default: the shipped
``configs/experiments/cross_platform.yaml``), so ``--config FILE`` takes that YAML as the
old script's ``--config`` did.  Such a file's sections may also sit under an ``experiment:``
key beside ``progress:`` (the form ``Config.model_dump()`` gives).  ``--quick`` applies the
YAML's own ``quick:`` overrides (small campaign, 2 splits, short training).

Writes ``OUT/report.json``, ``OUT/report.md``, ``OUT/figures/heatmap_<pipeline>.png``, the
campaign cache ``OUT/cache/`` (unless the YAML names another ``cache_dir``) and
``OUT/experiment.yaml``: the experiment configuration that ran (the report's ``config`` key
names this file).

Usage::

    uwbml run cross_platform --out DIR [--quick] [--config configs/experiments/cross_platform.yaml]
    python experiments/cross_platform.py --out DIR [--quick] [--config FILE] [--no-progress]
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from ..errors import ConfigError
from ..evaluation.cross_platform import CrossPlatformConfig
from ..evaluation.report import Report

__all__ = ["Config", "run", "shipped_experiment", "summary"]

#: the keys of :class:`Config` itself; any other top-level key is a section of the experiment YAML
_OWN = ("experiment", "progress", "scheduler")


def shipped_experiment() -> CrossPlatformConfig:
    """The shipped ``configs/experiments/cross_platform.yaml``, read and validated."""
    from ..evaluation.cross_platform import load_cross_platform_config
    from ..paths import config_dir

    return load_cross_platform_config(config_dir("experiments") / "cross_platform.yaml")


class Config(BaseModel):
    """The cross-platform experiment YAML (``experiment``), the progress bars and the scheduler."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    experiment: CrossPlatformConfig = Field(
        default_factory=shipped_experiment,
        description="the experiment (a mapping, or the path of an experiment YAML; "
                    "default configs/experiments/cross_platform.yaml)")
    progress: bool = Field(True, description="tqdm progress bars")
    scheduler: str | None = Field(None, description="run the fits on a dask cluster: 'local', 'local:N' or a "
                                                     "scheduler address (uwbml[dask]; same report; docs/scaling.md)")

    @model_validator(mode="before")
    @classmethod
    def _experiment_yaml(cls, data: Any) -> Any:
        """An experiment YAML as it is shipped (its sections at the top level) is the ``experiment``."""
        if not isinstance(data, Mapping):
            return data
        sections = {k: v for k, v in data.items() if k not in _OWN}
        own = {k: v for k, v in data.items() if k in _OWN}
        if sections:
            if "experiment" in own:
                raise ConfigError(f"cross_platform config: give the experiment's sections ({', '.join(sorted(sections))}) "
                                  "either at the top level (the experiment YAML) or under 'experiment:', not both")
            own["experiment"] = sections
        return own

    @field_validator("experiment", mode="before")
    @classmethod
    def _experiment_file(cls, v: Any) -> Any:
        if isinstance(v, (str, Path)):
            from ..evaluation.cross_platform import load_cross_platform_config

            return load_cross_platform_config(v)
        return v


def run(cfg: Config, out: Path, quick: bool = False) -> Report:
    """The evaluation of ``cfg.experiment``: writes the report, the heatmaps and ``experiment.yaml``."""
    import yaml

    from ..evaluation.cross_platform import run_evaluation
    from . import written_report

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "experiment.yaml"
    path.write_text(yaml.safe_dump(cfg.experiment.model_dump(mode="json"), sort_keys=False))
    run_evaluation(path, out, quick=quick, progress=cfg.progress, scheduler=cfg.scheduler)
    return written_report("cross_platform", out)


def summary(rep: dict[str, Any]) -> dict[str, Any]:
    """What the script prints: each pipeline's claims, the sim-to-real status, the run time (s)."""
    keys = ("diagonal_reduction_mean", "off_diagonal_reduction_mean", "off_diagonal_reduction_min")
    return {"claims": {name: {k: c.get(k) for k in keys} for name, c in rep["claims"].items()},
            "sim_to_real": (rep.get("sim_to_real") or {}).get("status"),
            "runtime_s": (rep.get("runtime_s") or {}).get("total")}
