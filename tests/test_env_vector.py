"""The batched environments (uwbml.envs.vector) against the single ones, row by row and bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import uwbml.envs  # noqa: E402,F401  (registers the ids)
from uwbml.envs.anchor_selection import AnchorSelectionEnv  # noqa: E402
from uwbml.envs.tdoa_scheduling import TdoaSchedulingEnv  # noqa: E402
from uwbml.envs.vector import AnchorSelectionVecEnv, TdoaSchedulingVecEnv  # noqa: E402

SINGLE = {"uwbml/AnchorSelection-v0": AnchorSelectionEnv, "uwbml/TdoaScheduling-v0": TdoaSchedulingEnv}
CASES = [
    ("uwbml/AnchorSelection-v0", {"n_anchors": 8, "episode_steps": 25}),
    ("uwbml/AnchorSelection-v0", {"n_anchors": 10, "episode_steps": 30, "k": 5, "error_correlation_m": 3.68}),
    ("uwbml/AnchorSelection-v0", {"n_anchors": 8, "episode_steps": 40, "energy_budget_mj": 12.0, "lam": 0.2}),
    ("uwbml/TdoaScheduling-v0", {"episode_slots": 30}),
    ("uwbml/TdoaScheduling-v0", {"episode_slots": 25, "responders": "fixed", "window_slots": 2}),
    ("uwbml/TdoaScheduling-v0", {"episode_slots": 20, "action_mode": "schedule", "k": 5, "n_anchors": 8}),
]


def _compare_rollouts(env_id: str, kw: dict, num_envs: int, n_steps: int, seed: int = 3) -> None:
    """``num_envs`` single environments reset with seed + i, stepped with the batch's actions (next-step autoreset)."""
    vec = gym.make_vec(env_id, num_envs=num_envs, **kw)
    singles = [SINGLE[env_id](**kw) for _ in range(num_envs)]
    obs, infos = vec.reset(seed=seed)
    for i, env in enumerate(singles):
        o, inf = env.reset(seed=seed + i)
        np.testing.assert_array_equal(obs[i], o)
        np.testing.assert_array_equal(infos["true_position_m"][i], inf["true_position_m"])
    vec.action_space.seed(seed)
    done = np.zeros(num_envs, dtype=bool)
    for t in range(n_steps):
        actions = vec.action_space.sample()
        obs, rew, term, trunc, infos = vec.step(actions)
        for i, env in enumerate(singles):
            if done[i]:  # next-step autoreset: the sub-environment's reset, reward 0, not done
                o, _ = env.reset()
                r, te, tr, inf = 0.0, False, False, None
            else:
                o, r, te, tr, inf = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], o, err_msg=f"step {t}, sub-env {i}")
            assert (rew[i], term[i], trunc[i]) == (r, te, tr), f"step {t}, sub-env {i}"
            if inf is not None:
                for key in ("position_error_m", "energy_mj", "fix_status", "estimate_m", "true_position_m"):
                    np.testing.assert_array_equal(infos[key][i], inf[key], err_msg=f"step {t}, {key}")
        done = term | trunc
    vec.close()


@pytest.mark.parametrize(("env_id", "kw"), CASES, ids=[f"{e.split('/')[1]}-{i}" for i, (e, _) in enumerate(CASES)])
def test_batch_rows_equal_single_environments(env_id, kw):
    _compare_rollouts(env_id, kw, num_envs=5, n_steps=70)


@pytest.mark.parametrize("env_id", sorted(SINGLE))
def test_batch_of_one_equals_the_single_environment(env_id):
    kw = {"n_anchors": 8, "episode_steps": 30} if "Anchor" in env_id else {"episode_slots": 30}
    _compare_rollouts(env_id, kw, num_envs=1, n_steps=65)


def test_batch_in_cir_mode_equals_single_environments():
    _compare_rollouts("uwbml/AnchorSelection-v0", {"n_anchors": 6, "mode": "cir", "episode_steps": 4}, 2, 10)


def test_make_vec_uses_the_batched_entry_point():
    assert isinstance(gym.make_vec("uwbml/AnchorSelection-v0", num_envs=2, n_anchors=8), AnchorSelectionVecEnv)
    envs = gym.make_vec("uwbml/TdoaScheduling-v0", num_envs=3)
    assert isinstance(envs, TdoaSchedulingVecEnv) and envs.observation_space.shape == (3, 63)
    obs, _ = envs.reset(seed=0)
    assert envs.observation_space.contains(obs)
    obs, *_ = envs.step(envs.action_space.sample())
    assert envs.observation_space.contains(obs) and envs.slot_index.tolist() == [1, 1, 1]


def test_same_step_autoreset_returns_final_observations():
    kw = {"n_anchors": 8, "episode_steps": 6}
    vec = AnchorSelectionVecEnv(3, autoreset_mode="same_step", **kw)
    singles = [AnchorSelectionEnv(**kw) for _ in range(3)]
    obs, _ = vec.reset(seed=[10, 20, 30])
    for s, env in zip((10, 20, 30), singles, strict=True):
        env.reset(seed=s)
    actions = np.ones((3, 8), dtype=np.int8)
    for _ in range(14):
        obs, rew, term, trunc, infos = vec.step(actions)
        for i, env in enumerate(singles):
            o, r, te, tr, _ = env.step(actions[i])
            assert rew[i] == r and trunc[i] == tr
            if tr:  # reset in the same step: the final observation is in infos
                assert infos["_final_obs"][i]
                np.testing.assert_array_equal(infos["final_obs"][i], o)
                o, _ = env.reset()
            np.testing.assert_array_equal(obs[i], o)
    assert trunc.dtype == bool


def test_bad_batch_arguments_raise():
    with pytest.raises(ValueError, match="num_envs must be a positive int"):
        AnchorSelectionVecEnv(0)
    with pytest.raises(ValueError, match="autoreset_mode"):
        AnchorSelectionVecEnv(2, autoreset_mode="whenever")
    vec = AnchorSelectionVecEnv(2, n_anchors=8)
    with pytest.raises(ValueError, match="oracle"):
        vec.reset(options={"oracle": True})
    with pytest.raises(ValueError, match="seeds"):
        vec.reset(seed=[1, 2, 3])
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(num_envs, n_anchors\)"):
        vec.step(np.ones(8))
    with pytest.raises(ValueError, match="0 or 1"):
        vec.step(np.full((2, 8), 2))
    tdoa = TdoaSchedulingVecEnv(2)
    tdoa.reset(seed=0)
    with pytest.raises(ValueError, match="initiator indices"):
        tdoa.step(np.array([0, 10]))
    with pytest.raises(ValueError, match="initiator indices"):
        tdoa.step(np.array([0.5, 1.0]))
    sched = TdoaSchedulingVecEnv(2, action_mode="schedule")
    sched.reset(seed=0)
    with pytest.raises(ValueError, match="schedule actions"):
        sched.step(np.zeros((2, 3), dtype=int))
