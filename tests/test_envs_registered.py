"""The contract every registered environment keeps, parametrised over ``uwbml.envs.ENV_IDS``
(issue 17): gymnasium's checker, seeded episodes that repeat exactly (and differ for another
seed), a pickled copy that continues identically (in-process hand-off, as AsyncVectorEnv does;
never a model file), actions from the action space always accepted, observations in the
observation space.  A new environment gets all of this by being registered."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from uwbml.envs import ENV_IDS

# small, fast settings per id (the defaults are sized for training)
SMALL = {
    "uwbml/AnchorSelection-v0": {"n_anchors": 8, "episode_steps": 12},
    "uwbml/TdoaScheduling-v0": {"episode_slots": 12},
}
STEPS = 10


def _make(env_id):
    return gym.make(env_id, **SMALL.get(env_id, {}))


def _rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out, rewards = [obs], []
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        out.append(obs)
        rewards.append(r)
        if term or trunc:
            break
    return np.array(out), np.array(rewards)


def _actions(env, seed):
    env.action_space.seed(seed)
    return [env.action_space.sample() for _ in range(STEPS)]


def test_every_registered_id_is_covered():
    assert set(SMALL) == set(ENV_IDS)


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_gymnasium_checker_passes(env_id):
    check_env(_make(env_id).unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_seeded_episodes_repeat_and_differ_across_seeds(env_id):
    env = _make(env_id)
    acts = _actions(env, 0)
    o1, r1 = _rollout(env, 123, acts)
    o2, r2 = _rollout(_make(env_id), 123, acts)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    o3, _ = _rollout(env, 124, acts)
    assert not np.array_equal(o1, o3)
    o4, r4 = _rollout(env, 123, acts)  # the same instance, reset with the seed again
    np.testing.assert_array_equal(o1, o4)
    np.testing.assert_array_equal(r1, r4)
    assert all(env.observation_space.contains(o.astype(env.observation_space.dtype)) for o in o1)
    assert np.all(np.isfinite(r1))


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_pickled_copy_continues_identically(env_id):
    env = _make(env_id).unwrapped
    env.reset(seed=3)
    acts = _actions(env, 1)
    env.step(acts[0])
    # in-process state hand-off, not a model file: gymnasium's AsyncVectorEnv pickles envs to
    # start them in worker processes; saved policies / models never use pickle
    clone = pickle.loads(pickle.dumps(env))
    for a in acts[1:5]:
        o1, r1, *_ = env.step(a)
        o2, r2, *_ = clone.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2
