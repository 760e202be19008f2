"""Gymnasium environments: adaptive anchor selection and TDOA initiator scheduling.

Importing this package registers, by entry-point string (neither module is
imported until an environment is made):

* ``uwbml/AnchorSelection-v0`` -- :class:`uwbml.envs.anchor_selection.AnchorSelectionEnv`
* ``uwbml/TdoaScheduling-v0`` -- :class:`uwbml.envs.tdoa_scheduling.TdoaSchedulingEnv`

>>> import gymnasium as gym
>>> import uwbml.envs
>>> env = gym.make("uwbml/AnchorSelection-v0", n_anchors=8, episode_steps=3)
>>> env.observation_space.shape
(82,)
"""

from __future__ import annotations

from ..extras import require

gym = require("gymnasium", "uwbml.envs (the gymnasium environments)")

__all__ = ["ENV_IDS", "make_policy", "register_envs"]

#: registered environment id -> entry point
ENV_IDS: dict[str, str] = {
    "uwbml/AnchorSelection-v0": "uwbml.envs.anchor_selection:AnchorSelectionEnv",
    "uwbml/TdoaScheduling-v0": "uwbml.envs.tdoa_scheduling:TdoaSchedulingEnv",
}


def register_envs() -> None:
    """Register every id of :data:`ENV_IDS` with gymnasium (idempotent)."""
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point)


register_envs()


def __getattr__(name: str):
    # the policies pull in the localisation and model code: import them on first use only
    if name == "make_policy":
        from .registry import make_policy

        return make_policy
    raise AttributeError(f"module 'uwbml.envs' has no attribute {name!r}")
