"""The cross-platform experiment's configuration (``configs/experiments/cross_platform.yaml``).

:class:`CrossPlatformConfig` (frozen, unknown keys refused) with its sections: the campaign
(:class:`uwbml.evaluation.cross_platform_data.CampaignSpec`), the location splits, the
pipelines (representation + estimator + calibration) and the sim-to-real,
leave-one-environment-out and leave-one-device-out sections; :func:`load_cross_platform_config`
reads and cross-checks the YAML.  :mod:`uwbml.evaluation.cross_platform` runs it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from ..config_files import read_yaml_mapping, validate_model
from ..errors import ConfigError, InvalidValueError
from .cross_platform_data import CampaignSpec

__all__ = ["VISIBLE_ATTENUATION_DB", "CrossPlatformConfig", "LodoSpec", "LoeoSpec", "PipelineSpec", "SimToRealSpec", "SplitSpec",
           "load_cross_platform_config"]


#: direct-path attenuation (dB) from which a material counts as leaving a trace in the CIR
#: (``configs/obstacles/materials.yaml``: human / metal 35-40 dB and ``ndp`` do; drywall,
#: concrete, wood and glass, 0.2-5 dB, hardly do) for the ``visible_condition`` bound
VISIBLE_ATTENUATION_DB = 20.0


class PipelineSpec(BaseModel):
    """One representation + estimator (+ calibration) to evaluate.

    Attributes
    ----------
    name : str
        Unique label in the report.
    model : {"rf", "gbt", "mlp", "cnn"}
    representation : str
        A name of :data:`uwbml.features.representation.REPRESENTATIONS`.
    calibration : {"none", "los_offset"}
        See the module docstring.
    params : dict
        Estimator parameters (:func:`~uwbml.models.estimators.make_estimator`).
    quick_params : dict
        Overrides of ``params`` in quick mode.
    representation_params : dict
    classify : bool
        Also train an NLOS classifier (same estimator family, task ``classify``).
    classifier_params : dict
    augment : {"none", "link_budget"}
        ``link_budget``: append :class:`LinkBudgetFeatures` (measured distance and the
        first-path / peak loss relative to the device's calibrated LOS link budget).
    drop_features : tuple of str
        Columns of the representation left out (e.g. absolute SNRs, which depend on a
        chip's link budget).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")
    name: str
    model: str
    representation: str
    calibration: Literal["none", "los_offset"] = "none"
    params: dict[str, Any] = Field(default_factory=dict)
    quick_params: dict[str, Any] = Field(default_factory=dict)
    representation_params: dict[str, Any] = Field(default_factory=dict)
    classify: bool = False
    classifier_params: dict[str, Any] = Field(default_factory=dict)
    augment: Literal["none", "link_budget"] = "none"
    drop_features: tuple[str, ...] = ()


class SplitSpec(BaseModel):
    """P3's location splits: ``n_test`` test and ``n_val`` validation locations per split."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    n_splits: int = Field(default=10, ge=1)
    n_test: int = Field(default=1, ge=1)
    n_val: int = Field(default=1, ge=1)


class SimToRealSpec(BaseModel):
    """Sim-to-real check on Kolakowski 2018 (real DW1000).

    ``calibration_sessions`` LOS recordings (chosen by seed) give the real device's
    antenna-delay offset and are left out of the evaluation; ``training_sets``:
    ``stock`` (the campaign's simulated DW1000 rows) and/or ``cir_calibrated`` (the same
    campaign simulated with ``configs/fitted/kolakowski2018_channel.yaml``).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")
    enabled: bool = True
    train_device: str = "dw1000"
    pipelines: tuple[str, ...] | None = None
    training_sets: tuple[Literal["stock", "cir_calibrated"], ...] = ("stock", "cir_calibrated")
    calibration_sessions: int = Field(default=2, ge=1)
    n_val: int = Field(default=3, ge=1)
    data_root: str | None = None


class LoeoSpec(BaseModel):
    """Leave-one-environment-out: every pipeline listed (default all), every device pair."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    enabled: bool = True
    pipelines: tuple[str, ...] | None = None
    n_val: int = Field(default=3, ge=1)


class LodoSpec(BaseModel):
    """Leave-one-device-out: train on the other devices' training locations, test on the held-out device."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    enabled: bool = True
    pipelines: tuple[str, ...] | None = None


class CrossPlatformConfig(BaseModel):
    """The whole experiment (``configs/experiments/cross_platform.yaml``).

    ``quick`` holds overrides applied by ``run_evaluation(..., quick=True)``: keys
    ``campaign``, ``splits``, ``sim_to_real``, ``leave_one_environment_out`` (merged
    into the sections of the same name) and ``pipelines`` (a list of names to keep).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")
    name: str = "cross_platform"
    seed: int = Field(default=0, ge=0, description="random seed (numpy SeedSequence entropy: a non-negative integer)")
    campaign: CampaignSpec = CampaignSpec()
    splits: SplitSpec = SplitSpec()
    pipelines: tuple[PipelineSpec, ...]
    sim_to_real: SimToRealSpec = SimToRealSpec()
    leave_one_environment_out: LoeoSpec = LoeoSpec()
    leave_one_device_out: LodoSpec = LodoSpec(enabled=False)
    cache_dir: str | None = None
    quick: dict[str, Any] = Field(default_factory=dict)

    def quick_version(self) -> CrossPlatformConfig:
        q = dict(self.quick)
        raw = self.model_dump(mode="python")
        for key in ("campaign", "splits", "sim_to_real", "leave_one_environment_out", "leave_one_device_out"):
            if key in q:
                raw[key] = {**raw[key], **q.pop(key)}
        keep = q.pop("pipelines", None)
        names = [p["name"] for p in raw["pipelines"]]
        if keep is not None:
            unknown = sorted(set(keep) - set(names))
            if unknown:  # a typo must not silently empty a section (issue 16)
                raise ConfigError(f"quick.pipelines: unknown pipeline(s) {unknown}; defined: {names}")
            raw["pipelines"] = [p for p in raw["pipelines"] if p["name"] in keep]
            names = [p["name"] for p in raw["pipelines"]]
        for key in ("sim_to_real", "leave_one_environment_out", "leave_one_device_out"):
            sec = (raw.get(key) or {}).get("pipelines") or ()
            missing = sorted(set(sec) - set(names))
            if missing:
                raise ConfigError(f"quick.{key}.pipelines: {missing} not among the quick run's pipelines {names}")
        if q:
            raise InvalidValueError(f"unknown quick override(s) {sorted(q)}")
        raw["pipelines"] = [{**p, "params": {**p["params"], **p["quick_params"]}} for p in raw["pipelines"]]
        raw["quick"] = {}
        return CrossPlatformConfig.model_validate(raw)


def load_cross_platform_config(path: str | Path) -> CrossPlatformConfig:
    """Read and validate the experiment YAML."""
    cfg = validate_model(CrossPlatformConfig, read_yaml_mapping(path, "cross-platform config"), "cross-platform config", path)
    names = [p.name for p in cfg.pipelines]
    if len(set(names)) != len(names):
        raise InvalidValueError(f"{path}: pipeline names must be unique, got {names}")
    for sec in (cfg.sim_to_real.pipelines, cfg.leave_one_environment_out.pipelines, cfg.leave_one_device_out.pipelines):
        unknown = sorted(set(sec or ()) - set(names))
        if unknown:
            raise InvalidValueError(f"{path}: unknown pipeline(s) {unknown}; defined: {names}")
    return cfg
