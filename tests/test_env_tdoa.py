"""TdoaSchedulingEnv (FlexTDOA, P6) and its physics kernels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from uwbml.envs.tdoa_scheduling import (
    BASELINE_SCHEMES,
    C_M_S,
    FEATURES,
    GLOBAL_FEATURES,
    TdoaBaseline,
    TdoaNoiseModel,
    TdoaSchedulingEnv,
    baseline_schedule,
    default_anchor_layout,
    reply_delay_s,
    simulate_tdoa_slots,
    slot_duration_s,
    table2_noise_model,
    tdoa_gauss_newton,
)
from uwbml.evaluation.tdoa_table6 import tdoa_schedule_table

ZERO_NOISE = TdoaNoiseModel(0.0, 0.0, 0.0, 0.0)


def _slots(n_slots, k=9, tag=(2.5, 2.0, 1.0), initiator=1, seed=0, **kw):
    anchors = default_anchor_layout(10)
    init = np.full(n_slots, initiator)
    resp = np.tile(np.delete(np.arange(10), initiator)[:k], (n_slots, 1))
    args = dict(
        tag_clock_error=12e-6,
        anchor_clock_error=np.linspace(-18e-6, 18e-6, 10),
        obstructed=np.zeros(10, bool),
        noise=table2_noise_model(),
        delta_m=0.0,
        delta_spread_m=0.0,
        cfo_correction=True,
        rng=seed,
    )
    args.update(kw)
    return (
        anchors,
        init,
        resp,
        simulate_tdoa_slots(anchors, np.tile(tag, (n_slots, 1)), init, resp, **args),
    )


def test_slot_duration_matches_p6_table1():
    table1_ms = [3.35, 4.20, 5.05, 5.90, 6.75, 7.60, 8.45, 9.30, 10.15]  # P6 Table 1
    np.testing.assert_allclose(slot_duration_s(np.arange(1, 10)) * 1e3, table1_ms, rtol=1e-12)
    np.testing.assert_allclose(slot_duration_s(4) * 1e3, 2.5 + 0.85 * 4, rtol=1e-12)
    with pytest.raises(ValueError, match="k must be >= 0"):
        slot_duration_s(-1)


def test_env_slot_duration_and_energy_in_info():
    env = TdoaSchedulingEnv(k=4)
    env.reset(seed=0)
    _, _, _, _, info = env.step(0)
    assert info["slot_duration_ms"] == pytest.approx(2.5 + 0.85 * 4, rel=1e-12)
    assert info["energy_mj"] == pytest.approx(0.3927 * (2.5 + 0.85 * 4), rel=1e-12)
    assert info["initiator"] == 0 and len(info["responders"]) == 4


def test_noise_per_response_index_matches_table2():
    # 20000 slots: relative SE of a std is 1/sqrt(2n) = 0.5 %, so 3 % is a 6-SE band;
    # SE of a mean is 13.5 cm / sqrt(n) = 0.1 cm, so 0.4 cm is a 4-SE band.  The clock
    # residual after CFO correction is ~ e_T * 10 m = 0.1 mm, negligible.
    _, _, _, m = _slots(20_000, seed=7)
    err_cm = (m["tdoa_m"] - m["tdoa_true_m"]) * 100
    for idx, (mean_cm, sigma_cm) in {1: (0.7, 9.0), 9: (1.3, 13.5)}.items():  # P6 Table 2
        np.testing.assert_allclose(err_cm[:, idx - 1].std(), sigma_cm, rtol=0.03)
        np.testing.assert_allclose(err_cm[:, idx - 1].mean(), mean_cm, atol=0.4)
    sig = err_cm.std(axis=0)
    assert np.all(np.diff(sig) > -0.3)  # grows with the response index (within noise)
    _, model_sigma = table2_noise_model().tdoa_moments_m(np.arange(1, 10))
    np.testing.assert_allclose(sig, model_sigma * 100, rtol=0.03)


def test_obstructed_initiator_biases_every_tdoa_by_minus_delta():
    delta = 0.42
    obst = np.zeros(10, bool)
    obst[1] = True
    _, _, _, clear = _slots(50, seed=3)
    _, _, _, blocked = _slots(50, seed=3, obstructed=obst, delta_m=delta)
    # same draws, only the request's excess path differs; (1 - e_T) scales it
    np.testing.assert_allclose(
        blocked["tdoa_m"] - clear["tdoa_m"], -delta * (1 - 12e-6), rtol=0, atol=1e-9
    )
    # obstructed responder instead: only its own TDOA moves, by +delta
    _, _, _, resp_blocked = _slots(50, seed=3, initiator=0, obstructed=obst, delta_m=delta)
    _, _, _, resp_clear = _slots(50, seed=3, initiator=0)
    diff = resp_blocked["tdoa_m"] - resp_clear["tdoa_m"]
    np.testing.assert_allclose(diff[:, 0], delta * (1 - 12e-6), atol=1e-9)
    np.testing.assert_allclose(diff[:, 1:], 0.0, atol=1e-9)


def test_cfo_correction_removes_clock_offset_error_closed_form():
    e_t = 12e-6
    e_a = np.linspace(-18e-6, 18e-6, 10)
    anchors, init, resp, m = _slots(3, noise=ZERO_NOISE)
    d_ij = np.linalg.norm(anchors[init][:, None] - anchors[resp], axis=-1)
    # corrected: only the tag's own scale error on the flight times remains, P6 eqs. 9-12
    np.testing.assert_allclose(
        m["tdoa_m"] - m["tdoa_true_m"], -e_t * (m["tdoa_true_m"] + d_ij), rtol=1e-5, atol=1e-9
    )
    assert np.abs(m["tdoa_m"] - m["tdoa_true_m"]).max() < 1e-3
    # uncorrected: error c D_k ((1 - e_T) / (1 - e_j) - 1) ~ metres
    _, _, _, raw = _slots(3, noise=ZERO_NOISE, cfo_correction=False)
    d_k = reply_delay_s(np.arange(1, 10))
    expected = C_M_S * d_k * ((1 - e_t) / (1 - e_a[resp]) - 1) - e_t * (raw["tdoa_true_m"] + d_ij)
    np.testing.assert_allclose(raw["tdoa_m"] - raw["tdoa_true_m"], expected, rtol=1e-6, atol=1e-6)
    assert np.abs(raw["tdoa_m"] - raw["tdoa_true_m"]).max() > 1.0


def test_gauss_newton_recovers_exact_position_and_flags_underdetermined():
    anchors, init, resp, m = _slots(4, noise=ZERO_NOISE, tag_clock_error=0.0)
    x, ok, res = tdoa_gauss_newton(
        anchors, np.repeat(init[:, None], 9, 1), resp, m["tdoa_m"], m["valid"], anchors.mean(0)
    )
    assert ok.all()
    np.testing.assert_allclose(x, np.tile([2.5, 2.0, 1.0], (4, 1)), atol=1e-6)
    np.testing.assert_allclose(res, 0.0, atol=1e-6)
    valid = m["valid"].copy()
    valid[:, 2:] = False  # two equations, three anchors
    _, ok2, _ = tdoa_gauss_newton(
        anchors, np.repeat(init[:, None], 9, 1), resp, m["tdoa_m"], valid, anchors.mean(0)
    )
    assert not ok2.any()


@pytest.mark.parametrize("action_mode", ["initiator", "schedule"])
def test_check_env(action_mode):
    env = TdoaSchedulingEnv(action_mode=action_mode, episode_slots=30)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (10 * len(FEATURES) + len(GLOBAL_FEATURES),)


def test_registered_id():
    import gymnasium as gym

    if not (Path(__file__).parents[1] / "uwbml" / "envs" / "__init__.py").exists():
        pytest.skip("uwbml/envs/__init__.py (registers the ids) not present yet")
    import uwbml.envs  # noqa: F401

    env = gym.make("uwbml/TdoaScheduling-v0")
    env.reset(seed=0)
    _, _, _, _, info = env.step(0)
    assert info["fix_status"] == "ok"


def test_baseline_schedules_follow_p6_definitions():
    n, k = 10, 9
    for s in range(25):
        i, r = baseline_schedule("fi_fr", s, n, k, initiator=1)
        assert i == 1 and list(r) == [0, 2, 3, 4, 5, 6, 7, 8, 9]
        i, r = baseline_schedule("ci_fr", s, n, k)
        assert i == s % n and list(r) == [a for a in range(n) if a != i]
        i, r = baseline_schedule("ci_cr", s, n, k)
        assert i == s % n and sorted(r) == [a for a in range(n) if a != i]
    # CR rotates the order; with K < N - 1 it walks through all other anchors
    orders = {tuple(baseline_schedule("fi_cr", s, n, k, initiator=1)[1]) for s in range(9)}
    assert len(orders) == 9
    seen = np.concatenate([baseline_schedule("fi_cr", s, n, 3)[1] for s in range(3)])
    assert sorted(seen) == list(range(1, 10))
    env = TdoaSchedulingEnv(action_mode="schedule")
    obs, info = env.reset(seed=0)
    pol = TdoaBaseline("ci_cr")
    for s in range(12):
        a = pol.act(obs, info, env)
        obs, _, _, _, info = env.step(a)
        assert info["initiator"] == s % 10


def test_ci_cr_beats_fi_fr_in_p95_with_obstructed_fixed_initiator():
    # P6 Table 6 (P4, N = 10): classic 106.9 cm -> FlexTDOA 59.4 cm P95.  Seeded; the
    # measured gap is ~4x (P1-like, A1 obstructed), so a 1.5x margin is robust.
    table = tdoa_schedule_table(n_episodes=3, slots_per_episode=200, seed=0)
    assert set(table) == set(BASELINE_SCHEMES)
    assert table["ci_cr"]["p95_err_m"] * 1.5 < table["fi_fr"]["p95_err_m"]
    assert table["ci_fr"]["p95_err_m"] < table["fi_cr"]["p95_err_m"]
    # in LOS the schemes agree (P6 Table 5: similar errors)
    los = tdoa_schedule_table(
        obstructed=(), n_episodes=2, slots_per_episode=200, schemes=("fi_fr", "ci_cr")
    )
    np.testing.assert_allclose(los["ci_cr"]["p95_err_m"], los["fi_fr"]["p95_err_m"], rtol=0.25)


def test_schedule_action_drops_duplicates_and_initiator():
    env = TdoaSchedulingEnv(action_mode="schedule", k=4)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([2, 2, 3, 3, 5]))
    assert list(info["responders"]) == [3, 5]
    assert info["slot_duration_ms"] == pytest.approx(2.5 + 0.85 * 2)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"k": 10}, "k must be in"),
        ({"k": 0}, "k must be in"),
        ({"obstructed": (12,)}, "obstructed anchors"),
        ({"delta_m": -0.1}, "delta_m"),
        ({"lam": float("nan")}, "lam"),
        ({"action_mode": "pairs"}, "action_mode"),
        ({"responders": "random"}, "responders"),
        ({"n_anchors": 3}, "n_anchors"),
        ({"n_anchors": 6, "anchor_positions_m": np.zeros((5, 3))}, "anchor_positions_m"),
        ({"window_slots": 0}, "window_slots"),
        ({"episode_slots": 0}, "episode_slots"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_bad_options_raise_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TdoaSchedulingEnv(**kwargs)


def test_bad_actions_and_schemes_raise():
    env = TdoaSchedulingEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="initiator index"):
        env.step(10)
    for bad in ("1", True, None, float("nan"), 1.5, [1]):  # issue 16: "1" and True used to pass
        with pytest.raises(ValueError, match="initiator index, an integer"):
            env.step(bad)
    env.step(np.int64(1))  # numpy integers and integral floats are indices
    env.step(2.0)
    env2 = TdoaSchedulingEnv(action_mode="schedule")
    env2.reset(seed=0)
    with pytest.raises(ValueError, match="schedule action"):
        env2.step(np.array([0, 1]))
    with pytest.raises(ValueError, match="scheme must be one of"):
        baseline_schedule("round_robin", 0, 10)
    with pytest.raises(ValueError, match="scheme must be one of"):
        TdoaBaseline("fifr")
    with pytest.raises(ValueError, match="not consistent"):
        table2_noise_model({1: (0.0, 13.0), 9: (0.0, 9.0)})
