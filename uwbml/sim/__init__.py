"""Scenes, range-domain effects and the measurement simulator."""

from .config import NlosFraction, SimulationConfig, load_simulation_config
from .effects import (
    EFFECTS,
    RangeEffect,
    apply_effects,
    build_effects,
    load_effects_config,
    register_effect,
)
from .empirical import draw_range_errors, load_error_table
from .links import LinkBatch
from .scene import (
    Scene,
    assign_nlos_fraction,
    list_scenes,
    load_scene,
    scene_from_dict,
    scene_links,
)
from .simulator import SimResult, run_simulation, simulate_links

__all__ = [
    "EFFECTS",
    "LinkBatch",
    "NlosFraction",
    "RangeEffect",
    "Scene",
    "SimResult",
    "SimulationConfig",
    "apply_effects",
    "assign_nlos_fraction",
    "build_effects",
    "draw_range_errors",
    "list_scenes",
    "load_effects_config",
    "load_error_table",
    "load_scene",
    "load_simulation_config",
    "register_effect",
    "run_simulation",
    "scene_from_dict",
    "scene_links",
    "simulate_links",
]
