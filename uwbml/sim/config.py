"""Validated configuration of a simulation run (``uwbml simulate CONFIG.yaml``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from ..channel.link import ChannelConfig
from ..config_files import read_yaml_mapping, validate_model
from ..errors import InvalidValueError

__all__ = ["NlosFraction", "SimulationConfig", "load_simulation_config"]


class NlosFraction(BaseModel):
    """P4-style NLOS assignment: a share ``q`` of the anchors of each epoch is NLOS."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    q: float = Field(ge=0.0, le=1.0)
    materials: tuple[str, ...] = ("human", "concrete")


class SimulationConfig(BaseModel):
    """What to simulate.

    Attributes
    ----------
    name : str
        Dataset/session prefix.
    seed : int
        Everything random derives from it (per device and shard).
    mode : "cir" | "empirical" | "ideal"
        ``cir``: channel -> CIR -> leading-edge TOA (errors emerge);
        ``empirical``: range errors drawn from P2 Table VII (fast, no CIR);
        ``ideal``: a perfect channel and chip, measured = true distance + the
        effects (how a range model without a channel is re-simulated).
    devices : list of device ids
    scene : str or mapping
        A scene name in ``configs/scenes``, a path, or an inline scene.
    condition : str, optional
        Force every link's condition (P2-style single-obstacle campaigns).
    conditions : list of (condition, weight), optional
        Draw each link's condition from this mixture (P3-style obstacle mix);
        overrides the geometry.
    nlos_fraction : NlosFraction, optional
    repeats : int
        Measurements per link.  The channel of a static link is drawn once and
        only the receiver noise changes between repeats (consecutive CIRs of a
        static link are almost identical, P3 sec. 5.2) unless
        ``fresh_channel_per_repeat``.
    channel : ChannelConfig
    effects : list of effect specs (see :func:`uwbml.sim.effects.build_effects`)
    store_cir : bool
        Keep the CIRs in the output (large: 8 kB per DW1000 row).
    shard_rows : int
        Target rows per parquet shard.
    empirical_family : "burr" | "lognormal"
    """

    model_config = ConfigDict(frozen=True, extra="forbid")
    name: str = "sim"
    seed: int = Field(default=0, ge=0, description="random seed (numpy SeedSequence entropy: a non-negative integer)")
    mode: Literal["cir", "empirical", "ideal"] = "cir"
    devices: tuple[str, ...] = ("dw1000",)
    scene: str | dict[str, Any] = "ranging_1_10m"
    condition: str | None = None
    conditions: tuple[tuple[str, float], ...] | None = None
    nlos_fraction: NlosFraction | None = None
    repeats: int = Field(default=1, ge=1)
    fresh_channel_per_repeat: bool = False
    channel: ChannelConfig = ChannelConfig()
    effects: tuple[dict[str, Any], ...] = ()
    store_cir: bool = True
    shard_rows: int = Field(default=20_000, ge=1)
    empirical_family: Literal["burr", "lognormal"] = "burr"

    @field_validator("devices")
    @classmethod
    def _nonempty(cls, v):
        if not v:
            raise InvalidValueError("devices must list at least one device id")
        return v


def load_simulation_config(path: str | Path, **overrides) -> SimulationConfig:
    """Read and validate a simulation YAML file; ``overrides`` replace top-level keys."""
    path = Path(path)
    raw = read_yaml_mapping(path, "simulation config")
    raw.update({k: v for k, v in overrides.items() if v is not None})
    if isinstance(raw.get("scene"), str) and not raw["scene"].endswith((".yaml", ".yml")):
        pass
    elif isinstance(raw.get("scene"), str):
        p = Path(raw["scene"])
        raw["scene"] = str(p if p.is_absolute() or p.exists() else path.parent / p)
    return validate_model(SimulationConfig, raw, "simulation config", path)
