"""Gymnasium environments: adaptive anchor selection and TDOA initiator scheduling.

Importing this package registers, by entry-point string (neither module is
imported until an environment is made):

* ``uwbml/AnchorSelection-v0`` -- :class:`uwbml.envs.anchor_selection.AnchorSelectionEnv`
* ``uwbml/TdoaScheduling-v0`` -- :class:`uwbml.envs.tdoa_scheduling.TdoaSchedulingEnv`

each with a batched ``vector_entry_point`` (:mod:`uwbml.envs.vector`: ``B`` tags stepped at
once, ``gym.make_vec(env_id, num_envs=B)``).

>>> import gymnasium as gym
>>> import uwbml.envs
>>> env = gym.make("uwbml/AnchorSelection-v0", n_anchors=8, episode_steps=3)
>>> env.observation_space.shape
(82,)
"""

from __future__ import annotations

from ..extras import require

gym = require("gymnasium", "uwbml.envs (the gymnasium environments)")

__all__ = ["ENV_IDS", "VECTOR_ENTRY_POINTS", "make_policy", "register_envs"]

#: registered environment id -> entry point
ENV_IDS: dict[str, str] = {
    "uwbml/AnchorSelection-v0": "uwbml.envs.anchor_selection:AnchorSelectionEnv",
    "uwbml/TdoaScheduling-v0": "uwbml.envs.tdoa_scheduling:TdoaSchedulingEnv",
}
#: registered environment id -> batched entry point (``gym.make_vec(id, num_envs=B)``)
VECTOR_ENTRY_POINTS: dict[str, str] = {
    "uwbml/AnchorSelection-v0": "uwbml.envs.vector:AnchorSelectionVecEnv",
    "uwbml/TdoaScheduling-v0": "uwbml.envs.vector:TdoaSchedulingVecEnv",
}


def register_envs() -> None:
    """Register every id of :data:`ENV_IDS` with gymnasium (idempotent), with its batched entry point."""
    import dataclasses

    # the batched entry points need gymnasium >= 1.1 (EnvSpec.vector_entry_point, AutoresetMode)
    batched = "vector_entry_point" in {f.name for f in dataclasses.fields(gym.envs.registration.EnvSpec)} and hasattr(
        gym.vector, "AutoresetMode")
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gym.registry:
            kw = {"vector_entry_point": VECTOR_ENTRY_POINTS[env_id]} if batched else {}
            gym.register(id=env_id, entry_point=entry_point, **kw)


register_envs()


def __getattr__(name: str):
    # the policies pull in the localisation and model code: import them on first use only
    if name == "make_policy":
        from .registry import make_policy

        return make_policy
    raise AttributeError(f"module 'uwbml.envs' has no attribute {name!r}")
