"""Obstacles on the direct path: material-specific excess delay, attenuation, diffraction.

An obstruction changes a link in up to four ways (P3 sec. 5.1, thesis sec. 3.3.2):

1. the direct path is slowed inside the material: excess delay
   ``t (sqrt(eps_r) - 1) / c`` for a slab of thickness ``t``;
2. the direct path is attenuated (possibly below the receiver's noise threshold,
   so that the leading-edge detector locks onto a later path);
3. for walls between rooms every path crosses the slab, so the diffuse
   multipath is delayed and attenuated too (``multipath_delayed``); a body or a
   piece of furniture near one node blocks only the paths leaving in a cone
   around the direct path, i.e. the early part of the impulse response
   (``early_block_ns``, ``early_attenuation_db``);
4. around an opaque body (person, metal) creeping / edge-diffracted waves arrive
   slightly later than the blocked direct path (``diffraction``).

Which of these happen, and their sizes, are per-material parameters in
``configs/obstacles/materials.yaml``.  Physical starting points are cited
there; the sizes that are not measured directly were calibrated once against
thesis Table 3.3 (``experiments/calibrate_obstacles.py``) and are frozen.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..config_files import read_yaml_mapping, validate_model
from ..errors import ConfigError
from ..paths import config_dir

__all__ = ["Normal", "Diffraction", "Material", "load_materials", "get_material", "list_materials"]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class Normal(_Frozen):
    """A normally distributed parameter (truncated at zero where it must be positive)."""

    mean: float
    std: float = Field(default=0.0, ge=0)

    def draw(self, rng: np.random.Generator, n: int, *, positive: bool = False) -> np.ndarray:
        x = self.mean + self.std * rng.standard_normal(n) if self.std > 0 else np.full(n, self.mean)
        return np.maximum(x, 0.0) if positive else x


class Diffraction(_Frozen):
    """Creeping / edge-diffracted paths around an opaque obstacle."""

    n_paths: int = Field(ge=1, le=4)
    excess_delay_m: Normal  # extra path length relative to the direct path
    relative_gain_db: Normal  # relative to the unobstructed direct path


class Material(_Frozen):
    """Effect of one obstruction of a given material on a link."""

    description: str = ""
    reference_thickness_m: float | None = Field(default=None, gt=0)
    excess_delay_m: Normal = Normal(mean=0.0)
    direct_attenuation_db: Normal = Normal(mean=0.0)
    blocks_direct: bool = False  # ndp: the direct path does not exist
    multipath_delayed: bool = False
    multipath_attenuation_db: Normal = Normal(mean=0.0)
    early_block_ns: float = Field(default=0.0, ge=0)
    early_attenuation_db: Normal = Normal(mean=0.0)
    diffraction: Diffraction | None = None
    sources: tuple[str, ...] = ()


@lru_cache(maxsize=4)
def _load(path: str) -> dict[str, Material]:
    mats = read_yaml_mapping(path, "materials file").get("materials")
    if not isinstance(mats, dict):
        raise ConfigError(f"{path} must contain a 'materials' mapping")
    out = {name: validate_model(Material, spec, f"material {name!r} in", path) for name, spec in mats.items()}
    out.setdefault("los", Material(description="no obstruction"))
    return out


def load_materials(path: str | None = None) -> dict[str, Material]:
    """All materials (``configs/obstacles/materials.yaml`` unless ``path``)."""
    return _load(str(path or config_dir("obstacles") / "materials.yaml"))


def list_materials() -> list[str]:
    return sorted(load_materials())


def get_material(name: str, materials: dict[str, Material] | None = None) -> Material:
    mats = materials or load_materials()
    if name not in mats:
        raise ConfigError(f"unknown material/condition {name!r}; known: {', '.join(sorted(mats))}")
    return mats[name]
