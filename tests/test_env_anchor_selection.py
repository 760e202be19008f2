"""uwbml/AnchorSelection-v0: gymnasium contract, seeding, masking, hindsight scoring, floor plans."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import uwbml.envs  # noqa: F401  (registers the ids)
from uwbml.envs.anchor_selection import FEATURES, AnchorSelectionEnv, nlos_proxy
from uwbml.envs.floorplan import (
    FLOOR_PLAN_SEEDS,
    carrier_positions,
    floor_plan_from_seed,
    link_obstructions,
    walk,
)
from uwbml.localization import localize
from uwbml.sim.scene import scene_links

N = 12
STEPS = 30


def _env(**kw) -> AnchorSelectionEnv:
    kw.setdefault("episode_steps", STEPS)
    return AnchorSelectionEnv(**kw)


def _actions(seed: int, n: int = N, steps: int = STEPS, p: float = 0.6) -> np.ndarray:
    return (np.random.default_rng(seed).random((steps, n)) < p).astype(np.int8)


def _rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out_obs, out_rew = [obs], []
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        out_obs.append(obs)
        out_rew.append(r)
        if term or trunc:
            break
    return np.array(out_obs), np.array(out_rew)


# ----------------------------------------------------------------------------- gymnasium contract
def test_check_env_exactly_k_and_budget():
    check_env(_env(n_anchors=8, k=4, energy_budget_mj=5.0, episode_steps=10), skip_render_check=True)


def test_gym_make_after_import_and_both_ids_registered():
    assert "uwbml/AnchorSelection-v0" in gym.registry
    assert "uwbml/TdoaScheduling-v0" in gym.registry
    assert gym.registry["uwbml/AnchorSelection-v0"].entry_point == "uwbml.envs.anchor_selection:AnchorSelectionEnv"
    env = gym.make("uwbml/AnchorSelection-v0", n_anchors=10, episode_steps=5)
    obs, info = env.reset(seed=1)
    assert obs.shape == (10 * len(FEATURES) + 2,)
    assert env.observation_space.contains(obs)
    assert env.unwrapped.FEATURES == FEATURES
    env.close()


def test_sync_vector_env_with_three_envs():
    venv = gym.vector.SyncVectorEnv(
        [lambda: gym.make("uwbml/AnchorSelection-v0", episode_steps=4) for _ in range(3)]
    )
    obs, _ = venv.reset(seed=[0, 1, 2])
    assert obs.shape == (3, N * len(FEATURES) + 2)
    assert not np.allclose(obs[0], obs[1])
    for _ in range(6):  # crosses an episode end: autoreset
        obs, rew, term, trunc, info = venv.step(venv.action_space.sample())
        assert obs.shape[0] == 3 and rew.shape == (3,) and np.all(np.isfinite(rew))
    venv.close()


# ----------------------------------------------------------------------------- rewards, masking, fixes
def test_reward_is_minus_error_minus_lam_energy():
    env = _env(lam=0.2)
    env.reset(seed=0)
    for a in _actions(1, steps=10):
        _, r, _, _, info = env.step(a)
        assert info["energy_mj"] == pytest.approx(a.sum() * env.energy_per_anchor_mj)
        assert r == pytest.approx(-info["position_error_m"] - 0.2 * info["energy_mj"], rel=1e-12)
        err = np.linalg.norm(info["estimate_m"] - info["true_position_m"])
        assert info["position_error_m"] == pytest.approx(err, rel=1e-12)
    # DW1000 SS-TWR energy per exchange (thesis sec. 3.2.3: ~180 uJ)
    assert env.energy_per_anchor_mj == pytest.approx(0.18, rel=0.05)


def test_info_keys_and_shapes():
    env = _env()
    _, info0 = env.reset(seed=0)
    _, _, _, _, info = env.step(np.ones(N, dtype=np.int8))
    for inf in (info0, info):
        assert inf["true_position_m"].shape == (3,) and inf["estimate_m"].shape == (3,)
        assert inf["anchor_positions_m"].shape == (N, 3)
        assert inf["los"].shape == (N,) and inf["los"].dtype == bool
        assert inf["rx_power_dbm"].shape == (N,)
        assert isinstance(inf["fix_status"], str)
        assert "oracle_subset" not in inf
    assert info["n_ranged"] == N and info["fix_status"] == "ok"


def test_exactly_k_masking():
    k = 5
    env = _env(k=k)
    env.reset(seed=2)
    for a in _actions(3, steps=15):
        _, _, _, _, info = env.step(a)
        assert info["n_ranged"] == k and info["ranged"].sum() == k
        assert info["action_repaired"] == (a.sum() != k)
        if a.sum() >= k:  # surplus dropped: only selected anchors are used
            assert np.all(a[info["ranged"]] == 1)
        else:  # missing filled: every selected anchor is used
            assert np.all(info["ranged"][a == 1])
    exact = np.zeros(N, dtype=np.int8)
    exact[[0, 3, 4, 7, 11]] = 1
    np.testing.assert_array_equal(env.unwrapped.project_action(exact), exact.astype(bool))
    assert info["action_mask"].shape == (N,) and info["action_mask"].all()


def test_too_few_anchors_keeps_last_fix():
    env = _env()
    env.reset(seed=4)
    _, _, _, _, info1 = env.step(np.ones(N, dtype=np.int8))
    assert info1["fix_status"] == "ok"
    two = np.zeros(N, dtype=np.int8)
    two[:2] = 1
    obs, r, _, _, info2 = env.step(two)
    assert info2["fix_status"] == "too_few_anchors"
    np.testing.assert_array_equal(info2["estimate_m"], info1["estimate_m"])
    assert info2["position_error_m"] == pytest.approx(np.linalg.norm(info1["estimate_m"] - info2["true_position_m"]))
    assert info2["energy_mj"] == pytest.approx(2 * env.energy_per_anchor_mj)
    assert np.all(np.isfinite(obs))
    _, _, _, _, info3 = env.step(np.zeros(N, dtype=np.int8))  # nothing at all: same, no energy
    assert info3["fix_status"] == "too_few_anchors" and info3["energy_mj"] == 0.0


def test_degenerate_geometry_keeps_last_fix():
    env = _env()
    env.reset(seed=0)
    _, _, _, _, info1 = env.step(np.ones(N, dtype=np.int8))
    anchors = env.unwrapped.anchor_positions_m.copy()
    # four anchors on one vertical plane: coplanar, mirror-ambiguous in 3-D
    plane = np.zeros(N, dtype=np.int8)
    plane[:4] = 1
    anchors[:4, 0] = 1.0
    env.unwrapped._plan = type(env.unwrapped._plan)(**{**env.unwrapped._plan.__dict__, "anchor_positions_m": anchors})
    _, _, _, _, info2 = env.step(plane)
    assert info2["fix_status"] == "degenerate"
    np.testing.assert_array_equal(info2["estimate_m"], info1["estimate_m"])


def test_evaluate_subsets_agrees_with_step():
    env = _env(n_anchors=10)
    rng = np.random.default_rng(0)
    subsets = rng.random((12, 10)) < 0.55
    subsets[0] = False
    subsets[0, :3] = True  # too few
    subsets[1] = True
    env.reset(seed=11)
    env.step(np.ones(10, dtype=np.int8))
    err, energy = env.evaluate_subsets(subsets)
    assert err.shape == (12,) and energy.shape == (12,)
    for i, s in enumerate(subsets):
        env.reset(seed=11)
        env.step(np.ones(10, dtype=np.int8))
        _, r, _, _, info = env.step(s.astype(np.int8))
        assert info["position_error_m"] == pytest.approx(err[i], abs=1e-6)
        assert info["energy_mj"] == pytest.approx(energy[i])
    # evaluating consumes no randomness: the episode goes on identically
    a = _env(n_anchors=10)
    b = _env(n_anchors=10)
    acts = _actions(2, n=10, steps=8)
    a.reset(seed=5)
    b.reset(seed=5)
    for act in acts:
        b.evaluate_subsets(subsets)
        np.testing.assert_array_equal(a.step(act)[0], b.step(act)[0])


def test_single_row_solver_matches_batched_localize():
    env = _env()
    env.reset(seed=8)
    rng = np.random.default_rng(1)
    u = env.unwrapped
    for _ in range(20):
        mask = rng.random(N) < 0.7
        ranges = u._measurement(u._t)[0]
        sol = localize(u.anchor_positions_m, ranges[None], mask[None], reg_point=u._x_r)
        _, _, _, _, info = env.step(mask.astype(np.int8))
        assert info["fix_status"] == sol.status[0]
        if sol.status[0] in ("ok", "not_converged"):
            np.testing.assert_allclose(info["estimate_m"], sol.position[0], atol=1e-9)


def test_oracle_option_and_best_subset():
    env = _env(n_anchors=8, lam=0.05)
    env.reset(seed=1, options={"oracle": True})
    best = env.best_subset()
    err, energy = env.evaluate_subsets(np.vstack([best, np.ones(8, bool)]))
    assert err[0] + 0.05 * energy[0] <= err[1] + 0.05 * energy[1] + 1e-12
    _, _, _, _, info = env.step(np.ones(8, dtype=np.int8))
    np.testing.assert_array_equal(info["oracle_subset"], best)


def test_energy_budget_terminates():
    env = _env(energy_budget_mj=1.0)
    obs, _ = env.reset(seed=0)
    assert obs[-1] == pytest.approx(1.0)
    steps = 0
    while True:
        obs, _, term, trunc, info = env.step(np.ones(N, dtype=np.int8))
        steps += 1
        if term or trunc:
            break
    assert term and not trunc
    assert steps == int(np.floor(1.0 / (N * env.energy_per_anchor_mj))) + 1
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.ones(N, dtype=np.int8))


def test_truncates_after_episode_steps_and_steps_left():
    env = _env(episode_steps=3)
    obs, _ = env.reset(seed=0)
    assert obs[-1] == 3
    flags = [env.step(np.ones(N, dtype=np.int8))[3] for _ in range(3)]
    assert flags == [False, False, True]


def test_observation_features_follow_measurements():
    env = _env()
    obs, _ = env.reset(seed=6)
    f = obs[: N * len(FEATURES)].reshape(N, len(FEATURES))
    assert np.all(f[:, FEATURES.index("age_steps")] == 0)  # acquisition epoch ranged all
    one = np.zeros(N, dtype=np.int8)
    one[:5] = 1
    for _ in range(3):
        obs, *_ = env.step(one)
    f = obs[: N * len(FEATURES)].reshape(N, len(FEATURES))
    np.testing.assert_array_equal(f[:5, FEATURES.index("age_steps")], 0)
    np.testing.assert_array_equal(f[5:, FEATURES.index("age_steps")], 3)
    p = f[:, FEATURES.index("nlos_prob")]
    assert np.all((p >= 0) & (p <= 1))


def test_nlos_proxy_uses_power_gap_and_residual():
    p = nlos_proxy([-80.0, -80.0, -80.0], [-80.5, -95.0, -80.5], [0.01, 0.0, 1.0])
    assert p[0] < 0.1 and p[1] > 0.95 and p[2] > 0.95
    assert nlos_proxy([np.nan], [np.nan])[0] == 0.5


def test_nlos_proxy_is_informative_in_empirical_mode():
    # statistical: over 200 epochs the proxy separates truth LOS/NLOS on average
    env = _env(episode_steps=200)
    env.reset(seed=0)
    probs, los = [], []
    for _ in range(200):
        obs, _, _, _, info = env.step(np.ones(N, dtype=np.int8))
        probs.append(obs[: N * len(FEATURES)].reshape(N, -1)[:, FEATURES.index("nlos_prob")])
        los.append(info["los"])
    probs, los = np.concatenate(probs), np.concatenate(los)
    assert probs[~los].mean() > probs[los].mean() + 0.1


# ----------------------------------------------------------------------------- measurement modes
def test_cir_mode_runs_and_uses_predictor():
    class FakePredictor:
        calls = 0

        def correct(self, df):
            FakePredictor.calls += 1
            out = df.copy()
            out["pred_nlos_prob"] = 0.25
            return out

    env = _env(n_anchors=8, mode="cir", episode_steps=2, predictor=FakePredictor())
    obs, info = env.reset(seed=0)
    assert info["fix_status"] in ("ok", "not_converged", "too_few_anchors", "nan_range")
    obs, r, _, _, info = env.step(np.ones(8, dtype=np.int8))
    assert np.isfinite(r) and FakePredictor.calls == 2
    p = obs[: 8 * len(FEATURES)].reshape(8, -1)[:, FEATURES.index("nlos_prob")]
    assert np.allclose(p[np.isfinite(p)], 0.25)
    err, _ = env.evaluate_subsets(np.ones((1, 8), bool))
    assert FakePredictor.calls == 3 and np.isfinite(err[0])


def test_3db_device_energy():
    env = _env(device="3db")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.ones(N, dtype=np.int8))
    assert env.energy_per_anchor_mj == pytest.approx(0.028, rel=0.2)
    assert info["energy_mj"] == pytest.approx(N * env.energy_per_anchor_mj)


# ----------------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        ({"n_anchors": 3}, ValueError, "n_anchors"),
        ({"n_anchors": 12.5}, ValueError, "n_anchors"),
        ({"mode": "fast"}, ValueError, "mode must be"),
        ({"k": 0}, ValueError, "k must be"),
        ({"k": 13}, ValueError, "k must be"),
        ({"lam": -1.0}, ValueError, "lam must be"),
        ({"episode_steps": 0}, ValueError, "episode_steps"),
        ({"floor_plan": "office"}, ValueError, "floor_plan must be"),
        ({"predictor": object()}, ValueError, "mode='cir'"),
        ({"energy_budget_mj": 0.0}, ValueError, "energy_budget_mj"),
        ({"render_mode": "human"}, ValueError, "render_mode"),
        ({"device": "dw3000"}, ValueError, "TX/RX power"),
        ({"n_people": (3, 1)}, ValueError, "n_people"),
    ],
)
def test_bad_arguments_raise(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        AnchorSelectionEnv(**kwargs)


def test_bad_calls_raise():
    env = _env()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.ones(N, dtype=np.int8))
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=0, options={"floorplan_seed": 3})
    with pytest.raises(ValueError, match="floor_plan_seed"):
        env.reset(seed=0, options={"floor_plan_seed": -1})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.ones(N + 1, dtype=np.int8))
    with pytest.raises(ValueError, match="0 or 1"):
        env.step(np.full(N, 2))
    with pytest.raises(ValueError, match="subsets must have shape"):
        env.evaluate_subsets(np.ones((2, N - 1), bool))
    with pytest.raises(ValueError, match="n_anchors"):
        AnchorSelectionEnv(n_anchors=12, floor_plan=floor_plan_from_seed(0, 8))


# ----------------------------------------------------------------------------- floor plans
def test_floor_plan_seed_option_and_disjoint_ranges():
    (tr_lo, tr_hi), (ev_lo, ev_hi) = FLOOR_PLAN_SEEDS["train"], FLOOR_PLAN_SEEDS["eval"]
    assert tr_hi <= ev_lo or ev_hi <= tr_lo
    train = _env(floor_plan="train")
    evals = _env(floor_plan="eval")
    for s in range(5):
        train.reset(seed=s)
        evals.reset(seed=s)
        assert tr_lo <= train.plan.seed < tr_hi
        assert ev_lo <= evals.plan.seed < ev_hi
    env = _env()
    env.reset(seed=0, options={"floor_plan_seed": 42})
    np.testing.assert_array_equal(env.anchor_positions_m, floor_plan_from_seed(42, N).anchor_positions_m)
    fixed = _env(floor_plan=7)
    fixed.reset(seed=0)
    a0 = fixed.anchor_positions_m.copy()
    fixed.reset(seed=1)
    np.testing.assert_array_equal(fixed.anchor_positions_m, a0)


@pytest.mark.parametrize("n_anchors", [8, 12, 16])
def test_random_floor_plans_are_well_formed(n_anchors):
    for seed in range(10):
        plan = floor_plan_from_seed(seed, n_anchors)
        assert plan.n_anchors == n_anchors and 2 <= plan.n_rooms <= 6
        np.testing.assert_array_equal(plan.room_of(plan.anchor_positions_m[:, :2]), plan.anchor_room)
        assert set(plan.wall_material) <= {"concrete", "drywall"}
        assert len(plan.doors) >= plan.n_rooms - 1  # every room reachable through a doorway
        z = plan.anchor_positions_m[:, 2]
        assert z.min() >= 0.4 and z.max() <= 2.7


def test_walks_stay_inside_and_pass_doorways():
    plan = floor_plan_from_seed(3, 12, n_rooms=4)
    xy = walk(plan, 0, 2000)
    assert np.all(plan.room_of(xy) >= 0)
    # 10 Hz samples at <= 1.4 m/s
    assert np.linalg.norm(np.diff(xy, axis=0), axis=1).max() <= 0.14 + 1e-9
    assert len(np.unique(plan.room_of(xy))) > 1


def test_dynamic_conditions_match_scene_links():
    plan = floor_plan_from_seed(5, 12)
    rng = np.random.default_rng(0)
    tag_xy = walk(plan, rng, 40)
    people = np.stack([walk(plan, rng, 40), walk(plan, rng, 40), carrier_positions(tag_xy)], axis=1)
    tag = np.column_stack([tag_xy, np.full(40, 1.1)])
    geom = link_obstructions(plan, tag, people)
    assert set(np.unique(geom.condition)) <= {"los", "drywall", "concrete", "human"}
    for e in (0, 13, 39):
        links = scene_links(plan.scene(tag[e : e + 1], people[e]))
        np.testing.assert_array_equal(links.condition, geom.condition[e])
        np.testing.assert_allclose(links.extra["obstacle_thickness_m"], geom.thickness_m[e], atol=1e-12)
    # people move: the human-shadowed set changes over the walk
    human = geom.condition == "human"
    assert human.any() and not np.all(human == human[0])


# ----------------------------------------------------------------------------- correlated errors (opt-in)
_CONDS = np.array(["los", "drywall", "concrete", "human"])


def _scores(condition, err):
    """Normal scores ``Phi^-1(F_c(err))`` of range errors (inverse of ``range_errors_from_scores``)."""
    from scipy import stats

    from uwbml.sim.empirical import error_distribution

    cond = np.asarray(condition).astype(str)
    z = np.full(err.shape, np.nan)
    for c in np.unique(cond):
        m = cond == c
        d = error_distribution(c)
        lo = d.cdf(err[m])
        z[m] = np.where(lo < 0.5, stats.norm.ppf(lo), stats.norm.isf(d.sf(err[m])))
    return z


def _env_errors(env):
    err = env._ranges - env._geom.true_distance_m
    return np.where(env._ranges > 0, err, np.nan)  # a range clipped at 0 has lost its error


def test_correlated_errors_keep_each_conditions_marginal():
    """At any epoch, links are independent of each other, so the errors of M links at a fixed epoch
    are an iid sample of the condition's marginal, even though each link's condition changed along
    the way (random Markov switching) and its latent carried over.  KS against the exact fitted CDF
    and against the independent draws (``draw_range_errors``) of the same conditions, alpha = 1e-3:
    with ~1000 values per condition this rejects a CDF difference above ~0.06 (one-sample) / ~0.09
    (two-sample), and a correct implementation fails for only 0.1 % of seeds (the seed is fixed)."""
    from scipy import stats

    from uwbml.sim.empirical import (
        draw_correlated_range_errors,
        draw_range_errors,
        error_distribution,
    )

    rng = np.random.default_rng(11)
    n_t, m = 40, 4000
    cond = np.empty((n_t, m), dtype=object)
    cond[0] = rng.choice(_CONDS, size=m)
    for t in range(1, n_t):
        switch = rng.random(m) < 0.2
        cond[t] = np.where(switch, rng.choice(_CONDS, size=m), cond[t - 1])
    cond = cond.astype(str)
    err = draw_correlated_range_errors(cond, 0.95, rng=3)
    assert err.shape == (n_t, m) and np.all(np.isfinite(err))
    for t in (n_t // 2, n_t - 1):
        indep = draw_range_errors(cond[t], rng=100 + t)
        for c in _CONDS:
            sel = cond[t] == c
            assert sel.sum() > 700
            assert stats.kstest(err[t, sel], error_distribution(c).cdf).pvalue > 1e-3, (t, c)
            assert stats.ks_2samp(err[t, sel], indep[sel]).pvalue > 1e-3, (t, c)


@pytest.mark.parametrize("rho", [0.5, 0.9])
def test_correlated_errors_lag1_correlation_is_rho(rho):
    """LOS errors are Gaussian, so their Pearson lag-1 correlation is exactly the latent rho; for
    the non-Gaussian NLOS conditions the normal scores have it exactly (the raw errors less: a
    monotone transform).  Pooled over N x (T - 1) pairs of N independent AR(1) series the estimate's
    standard deviation is sqrt((1 - rho^2) / (N (T - 1))) (Bartlett) = 0.0043 / 0.0022 here;
    tolerance 5 of them."""
    from uwbml.sim.empirical import draw_correlated_range_errors

    n_t, n = 400, 100
    tol = 5 * np.sqrt((1 - rho**2) / (n * (n_t - 1)))
    for c in ("los", "concrete", "human"):
        cond = np.full((n_t, n), c)
        err = draw_correlated_range_errors(cond, rho, rng=7)
        x = err if c == "los" else _scores(cond, err)
        x = x - x.mean(axis=0)
        r = np.sum(x[1:] * x[:-1]) / np.sqrt(np.sum(x[1:] ** 2) * np.sum(x[:-1] ** 2))
        assert abs(r - rho) < tol, (c, r)
        if c != "los":
            raw = np.corrcoef(err[1:].ravel(), err[:-1].ravel())[0, 1]
            assert 0.3 * rho < raw <= rho + tol  # positively correlated, not more than the latent
    # rho = 0: independent; rho = 1: every link keeps its error
    z0 = draw_correlated_range_errors(np.full((n_t, n), "los"), 0.0, rng=1)
    assert abs(np.corrcoef(z0[1:].ravel(), z0[:-1].ravel())[0, 1]) < 5 / np.sqrt(n * n_t)
    z1 = draw_correlated_range_errors(np.full((5, 3), "concrete"), 1.0, rng=1)
    np.testing.assert_array_equal(z1, np.broadcast_to(z1[0], z1.shape))


def test_env_error_correlation_follows_the_tags_path():
    """In the env: rho_t = exp(-step_t / d); per link the lag-1 correlation of the error scores is
    rho (the walk has a constant speed, so rho is nearly constant); tolerance 5 Bartlett standard
    deviations of a series of T = 1500 plus its O(1/T) bias (1 + 3 rho) / T.  The innovations
    e_t = (z_t - rho_t z_(t-1)) / sqrt(1 - rho_t^2) are iid N(0, 1) (KS, alpha = 1e-3, as above),
    which checks the marginal of the env's draws too."""
    from scipy import stats

    d = 1.0
    env = AnchorSelectionEnv(n_anchors=8, episode_steps=1500, floor_plan=3, error_correlation_m=d)
    env.reset(seed=5)
    rho = env.error_rho()
    step = np.linalg.norm(np.diff(env._true, axis=0), axis=1)
    np.testing.assert_allclose(rho[1:], np.exp(-step / d))
    assert rho[0] == 0.0 and 0.8 < np.median(rho[1:]) < 0.97
    z = _scores(env._geom.condition, _env_errors(env))
    n_t = len(z)
    r_bar = float(np.mean(rho[1:]))
    tol = 5 * np.sqrt((1 - r_bar**2) / n_t) + (1 + 3 * r_bar) / n_t
    for i in range(env.n_anchors):
        ok = np.isfinite(z[1:, i]) & np.isfinite(z[:-1, i])
        r = np.corrcoef(z[1:, i][ok], z[:-1, i][ok])[0, 1]
        assert abs(r - r_bar) < tol, (i, r, r_bar)
    e = (z[1:] - rho[1:, None] * z[:-1]) / np.sqrt(1 - rho[1:, None] ** 2)
    e = e[np.isfinite(e)]
    assert e.size > 0.99 * (n_t - 1) * env.n_anchors
    assert stats.kstest(e, "norm").pvalue > 1e-3
    # default: independent errors, lag-1 scores uncorrelated
    env0 = AnchorSelectionEnv(n_anchors=8, episode_steps=1500, floor_plan=3)
    env0.reset(seed=5)
    z0 = _scores(env0._geom.condition, _env_errors(env0))
    ok = np.isfinite(z0[1:]) & np.isfinite(z0[:-1])
    assert abs(np.corrcoef(z0[1:][ok], z0[:-1][ok])[0, 1]) < 5 / np.sqrt(ok.sum())
    np.testing.assert_array_equal(env0.error_rho(), 0.0)


def test_env_error_correlation_seeding_and_scene_unchanged():
    acts = _actions(9)
    o1, r1 = _rollout(_env(error_correlation_m=1.0), 123, acts)
    o2, r2 = _rollout(_env(error_correlation_m=1.0), 123, acts)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    o3, _ = _rollout(_env(error_correlation_m=1.0), 124, acts)
    assert not np.array_equal(o1, o3)
    # same scene (floor plan, walks, conditions) as without the option, different errors
    a, b = _env(error_correlation_m=1.0), _env()
    a.reset(seed=3)
    b.reset(seed=3)
    np.testing.assert_array_equal(a._true, b._true)
    np.testing.assert_array_equal(a._geom.condition, b._geom.condition)
    assert not np.array_equal(a._ranges, b._ranges)
    # infinite decorrelation distance: every link keeps its latent score for the whole episode
    c = _env(error_correlation_m=float("inf"))
    c.reset(seed=3)
    z = _scores(c._geom.condition, _env_errors(c))
    np.testing.assert_allclose(z, np.broadcast_to(z[0], z.shape), atol=1e-6)


def test_check_env_passes_with_error_correlation():
    check_env(_env(error_correlation_m=1.0), skip_render_check=True)
    env = gym.make("uwbml/AnchorSelection-v0", n_anchors=8, episode_steps=10, error_correlation_m=0.5)
    env.reset(seed=0)
    env.step(env.action_space.sample())


@pytest.mark.parametrize("value", [0.0, -1.0, True, "1m"])
def test_error_correlation_bad_values_raise(value):
    with pytest.raises(ValueError, match="error_correlation_m"):
        AnchorSelectionEnv(error_correlation_m=value)
    with pytest.raises(ValueError, match="empirical"):
        AnchorSelectionEnv(mode="cir", error_correlation_m=1.0)


@pytest.mark.parametrize("w", [0.25, 0.6])
def test_white_share_scales_every_lag_and_keeps_the_marginal(w):
    """Scores ``sqrt(1-w) z_t + sqrt(w) u_t``: lag-k correlation ``(1 - w) rho^k`` (lag 1 and 5),
    marginal still N(0, 1) (KS, alpha 1e-3).  Pooled over N (T - k) pairs the estimate's sd is
    <= sqrt(1 / (N (T - k))) (~0.005 here); tolerance 5 of them plus the mean-removal bias."""
    from scipy import stats

    from uwbml.sim.empirical import draw_correlated_range_errors

    n_t, n, rho = 400, 100, 0.9
    cond = np.full((n_t, n), "los")  # Gaussian marginal: Pearson on raw errors is the score correlation
    err = draw_correlated_range_errors(cond, rho, rng=21, white_share=w)
    x = err - err.mean(axis=0)
    for lag in (1, 5):
        tol = 5 * np.sqrt(1 / (n * (n_t - lag))) + 2 / n_t
        r = np.sum(x[lag:] * x[:-lag]) / np.sqrt(np.sum(x[lag:] ** 2) * np.sum(x[:-lag] ** 2))
        assert abs(r - (1 - w) * rho**lag) < tol, (lag, r)
    z = _scores(cond, err)
    assert stats.kstest(z[::7, ::7].ravel(), "norm").pvalue > 1e-3
    with pytest.raises(ValueError, match="white_share"):
        draw_correlated_range_errors(cond[:3, :3], rho, white_share=1.0)


def test_env_white_share_option():
    env = _env(error_correlation_m=3.7, error_white_share=0.27)
    check_env(env, skip_render_check=True)
    o1, r1 = _rollout(_env(error_correlation_m=3.7, error_white_share=0.27), 5, _actions(9))
    o2, r2 = _rollout(_env(error_correlation_m=3.7, error_white_share=0.27), 5, _actions(9))
    np.testing.assert_array_equal(r1, r2)
    o3, _ = _rollout(_env(error_correlation_m=3.7), 5, _actions(9))
    assert not np.array_equal(o1, o3)
    for bad in (-0.1, 1.0, True):
        with pytest.raises(ValueError, match="error_white_share"):
            AnchorSelectionEnv(error_correlation_m=1.0, error_white_share=bad)
    with pytest.raises(ValueError, match="needs error_correlation_m"):
        AnchorSelectionEnv(error_white_share=0.2)
