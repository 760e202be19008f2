"""Seeded episodes of both environments equal the pre-issue-18 code bit for bit.

The reference is a verbatim copy of the old environments (``tests/_legacy_anchor_selection.py``,
``tests/_legacy_tdoa_scheduling.py``); each case
runs the same seeded episode with the same random actions through both and compares every
observation, reward, flag and info value exactly (``assert_array_equal``, NaN equal to NaN).
The speed-ups keep the old operations (the same numpy / BLAS / LAPACK calls, or scalar code
doing the same IEEE operations in the same order), so nothing is allowed to differ.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gymnasium")

import _legacy_anchor_selection as legacy_anchor  # noqa: E402
import _legacy_tdoa_scheduling as legacy_tdoa  # noqa: E402

from uwbml.envs.anchor_selection import AnchorSelectionEnv  # noqa: E402
from uwbml.envs.tdoa_scheduling import TdoaSchedulingEnv  # noqa: E402

N_STEPS = 200


def assert_same(a, b, where: str) -> None:
    """Exact equality of two step results (obs, reward, terminated, truncated, info) or reset results."""
    assert len(a) == len(b), where
    for i, (x, y) in enumerate(zip(a, b, strict=True)):
        if isinstance(x, dict):
            assert sorted(x) == sorted(y), f"{where}: info keys {sorted(x)} != {sorted(y)}"
            for k in x:
                assert type(x[k]) is type(y[k]), f"{where}: info[{k!r}] type {type(x[k])} != {type(y[k])}"
                if isinstance(x[k], np.ndarray):
                    assert x[k].dtype == y[k].dtype, f"{where}: info[{k!r}] dtype"
                np.testing.assert_array_equal(x[k], y[k], err_msg=f"{where}: info[{k!r}]", strict=True)
        else:
            assert type(x) is type(y), f"{where}: item {i} type {type(x)} != {type(y)}"
            np.testing.assert_array_equal(x, y, err_msg=f"{where}: item {i}", strict=True)


def _rollout_pair(new, old, n_steps: int, seed: int, options=None) -> None:
    assert_same(new.reset(seed=seed, options=options), old.reset(seed=seed, options=options), "reset")
    new.action_space.seed(seed + 1)
    for t in range(n_steps):
        action = new.action_space.sample()
        r_new = new.step(action.copy() if isinstance(action, np.ndarray) else action)
        r_old = old.step(action)
        assert_same(r_new, r_old, f"step {t}")
        if r_new[2] or r_new[3]:
            assert_same(new.reset(), old.reset(), f"reset after step {t}")


ANCHOR_CASES = {
    "default": {},
    "k6": {"k": 6},
    "n8_3db_eval": {"n_anchors": 8, "device": "3db", "floor_plan": "eval", "episode_steps": 60},
    "correlated": {"error_correlation_m": 3.68, "error_white_share": 0.27},
    "budget": {"energy_budget_mj": 40.0, "lam": 0.5},
    "fixed_plan_lognormal": {"floor_plan": 7, "empirical_family": "lognormal", "n_people": (0, 2),
                             "carrier_body": False, "episode_steps": 50},
    "n16_rooms": {"n_anchors": 16, "n_rooms": 3, "k": 9, "episode_steps": 80},
}


@pytest.mark.parametrize("case", sorted(ANCHOR_CASES))
def test_anchor_selection_matches_legacy(case):
    kw = ANCHOR_CASES[case]
    _rollout_pair(AnchorSelectionEnv(**kw), legacy_anchor.AnchorSelectionEnv(**kw), N_STEPS, seed=11)


def test_anchor_selection_options_match_legacy():
    kw = {"n_anchors": 8, "episode_steps": 30}
    _rollout_pair(AnchorSelectionEnv(**kw), legacy_anchor.AnchorSelectionEnv(**kw), 30, seed=3,
                  options={"floor_plan_seed": 1_000_123, "oracle": True})


def test_anchor_selection_cir_mode_matches_legacy():
    kw = {"n_anchors": 6, "mode": "cir", "episode_steps": 8}
    _rollout_pair(AnchorSelectionEnv(**kw), legacy_anchor.AnchorSelectionEnv(**kw), 8, seed=5)


def test_anchor_selection_hindsight_queries_match_legacy():
    new, old = AnchorSelectionEnv(n_anchors=8, episode_steps=20), legacy_anchor.AnchorSelectionEnv(n_anchors=8, episode_steps=20)
    new.reset(seed=2), old.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(20):
        subsets = rng.integers(0, 2, size=(16, 8)).astype(bool)
        for a, b in zip(new.evaluate_subsets(subsets), old.evaluate_subsets(subsets), strict=True):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(new.best_subset(), old.best_subset())
        np.testing.assert_array_equal(new.last_range_errors(), old.last_range_errors())
        np.testing.assert_array_equal(new.error_rho(), old.error_rho())
        action = rng.integers(0, 2, size=8).astype(np.int8)
        assert_same(new.step(action), old.step(action), "step")


TDOA_CASES = {
    "default": {},
    "schedule": {"action_mode": "schedule"},
    "fixed_responders_window3": {"responders": "fixed", "window_slots": 3, "lam": 0.2},
    "k5_no_cfo": {"k": 5, "cfo_correction": False, "obstructed": (0, 3), "clock_ppm": 5.0},
    "n6_short": {"n_anchors": 6, "episode_slots": 70, "delta_m": 0.0, "delta_spread_m": 0.0},
    "schedule_k4_window2": {"action_mode": "schedule", "k": 4, "window_slots": 2, "n_anchors": 12},
}


@pytest.mark.parametrize("case", sorted(TDOA_CASES))
def test_tdoa_scheduling_matches_legacy(case):
    kw = TDOA_CASES[case]
    _rollout_pair(TdoaSchedulingEnv(**kw), legacy_tdoa.TdoaSchedulingEnv(**kw), N_STEPS, seed=17)
