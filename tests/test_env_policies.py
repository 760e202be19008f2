"""Baseline / learned policies of the issue-7 environments and the quick experiment."""

from __future__ import annotations

import json
import runpy
import sys

import gymnasium as gym
import numpy as np
import pytest

import uwbml.envs  # noqa: F401  (registers the environments)
from uwbml.envs.anchor_selection import AnchorSelectionEnv
from uwbml.envs.imitation import (
    ImitationPolicy,
    LearnedInitiatorPolicy,
    collect,
    tdoa_design_matrix,
)
from uwbml.envs.policies import (
    MAX_ORACLE_SUBSETS,
    AllAnchors,
    GdopK,
    HindsightOracle,
    NlosFilter,
    RandomK,
    StrongestK,
    TdoaScheme,
    candidate_subsets,
    greedy_gdop_masks,
    top_k_mask,
)
from uwbml.envs.registry import make_policy
from uwbml.models.persistence import ModelFileError
from uwbml.paths import repo_root

N = 8
STEPS = 12


def _env(**kw):
    return gym.make("uwbml/AnchorSelection-v0", n_anchors=N, episode_steps=STEPS, **kw)


def _baselines(k=None):
    return [AllAnchors(), RandomK(k=k, rng=1), StrongestK(k=k), GdopK(k=k), NlosFilter(k=k)]


def test_top_k_mask_exact_and_ties():
    m = top_k_mask(np.array([[1.0, 3.0, 3.0, np.nan], [0.0, 0.0, 0.0, 0.0]]), 2)
    assert m.sum(axis=1).tolist() == [2, 2]
    assert m[0].tolist() == [False, True, True, False]  # NaN never wins
    assert m[1].tolist() == [True, True, False, False]  # ties: lower index
    with pytest.raises(ValueError, match="k must be in"):
        top_k_mask(np.zeros(3), 4)


def test_greedy_gdop_reaches_the_isotropic_bound():
    # 2-D, 8 anchors at 15 m on a circle (unequal angles) around the tag: for k unit
    # vectors in D = 2 dimensions trace((H^T H)^-1) >= D^2 / k (equality: isotropic set,
    # H^T H = k/D I); greedy picks perpendicular pairs and reaches it for k = 4.
    ang = np.deg2rad([0, 20, 90, 110, 180, 200, 270, 290])
    a = 15.0 * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    m = greedy_gdop_masks(a, np.zeros(2), 4, regulariser=1e-9)
    u = a[m] / 15.0
    np.testing.assert_allclose(np.trace(np.linalg.inv(u.T @ u)), 2**2 / 4, rtol=1e-6)
    batched = greedy_gdop_masks(np.stack([a, a]), np.zeros((2, 2)), 3)
    assert batched.shape == (2, 8) and np.all(batched.sum(axis=1) == 3)


def test_oracle_subset_limit():
    assert candidate_subsets(12, None, 4).shape[0] <= MAX_ORACLE_SUBSETS
    assert candidate_subsets(8, 3).shape == (56, 8)
    with pytest.raises(ValueError, match="hindsight oracle would enumerate"):
        candidate_subsets(14, None, 4)


@pytest.mark.parametrize("k", [None, 5])
def test_every_baseline_returns_valid_actions(k):
    env = _env(k=k)
    policies = [*_baselines(), HindsightOracle()]
    obs, info = env.reset(seed=3, options={"floor_plan_seed": 3})
    for _ in range(4):
        for p in policies:
            a = np.asarray(p.act(obs, info, env))
            assert a.shape == (N,) and env.action_space.contains(a.astype(np.int8)), p.name
            if k is not None:
                assert int(a.sum()) == k, p.name  # exactly-K without relying on the env's repair
            elif p.name in ("random_k", "strongest_k", "gdop_k"):
                assert int(a.sum()) == 6, p.name  # DEFAULT_K
            else:
                assert int(a.sum()) >= env.unwrapped.min_anchors, p.name
        obs, _, _, _, info = env.step(AllAnchors().act(obs, info, env))


def test_oracle_at_least_every_baseline_on_the_same_epochs():
    env = _env()
    oracle = HindsightOracle()
    obs, info = env.reset(seed=5, options={"floor_plan_seed": 5})
    lam = env.unwrapped.lam
    for _ in range(STEPS):
        subsets, rewards, _, _ = oracle.subset_rewards(env)
        best = float(np.max(rewards))
        for p in _baselines():
            a = np.asarray(p.act(obs, info, env)).astype(bool)
            err, energy = env.unwrapped.evaluate_subsets(a[None])
            assert -err[0] - lam * energy[0] <= best + 1e-12, p.name
        action = oracle.act(obs, info, env)
        obs, reward, term, trunc, info = env.step(action)
        # the step scores the oracle's subset exactly as evaluate_subsets did
        np.testing.assert_allclose(reward, best, rtol=0, atol=1e-9)
        if term or trunc:
            break


def test_make_policy_and_tdoa_schemes():
    assert make_policy("gdop_k", k=4).k == 4
    with pytest.raises(ValueError, match="unknown anchor policy"):
        make_policy("nope")
    env = gym.make("uwbml/TdoaScheduling-v0", episode_slots=12)
    obs, info = env.reset(seed=0)
    inits = {s: [] for s in TdoaScheme.SCHEMES}
    for _ in range(12):
        for s in TdoaScheme.SCHEMES:
            a = make_policy(s, env_kind="tdoa").act(obs, info, env)
            assert env.action_space.contains(a)
            inits[s].append(a)
        obs, _, _, _, info = env.step(inits["ci_cr"][-1])
    assert set(inits["fi_fr"]) == {0}
    assert inits["ci_cr"][:10] == list(range(10))


def test_learned_anchor_policy_save_load_without_pickle(tmp_path):
    env = _env()
    oracle = HindsightOracle()
    x, y, w = collect(env, oracle, oracle, seeds=[0, 1], steps=STEPS, options_for_seed=lambda s: {"floor_plan_seed": s})
    assert x.shape[0] == y.shape[0] == w.shape[0] == 2 * STEPS * N
    pol = ImitationPolicy(max_iter=20, threshold=0.4).fit(x, y, sample_weight=w)
    pol.save(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.json", "scorer.skops"]
    back = ImitationPolicy.load(tmp_path)
    assert back.threshold == 0.4
    obs, info = env.reset(seed=9, options={"floor_plan_seed": 9})
    for _ in range(3):
        a = pol.act(obs, info, env)
        np.testing.assert_array_equal(a, back.act(obs, info, env))
        assert a.sum() >= env.unwrapped.min_anchors
        obs, _, _, _, info = env.step(a)
    (tmp_path / "scorer.skops").write_bytes((tmp_path / "scorer.skops").read_bytes() + b"x")
    with pytest.raises(ModelFileError, match="SHA-256"):
        ImitationPolicy.load(tmp_path)


def test_learned_initiator_policy_round_trip(tmp_path):
    from uwbml.envs.tdoa_scheduling import TdoaSchedulingEnv

    xs, ys = [], []
    for seed, obst in ((0, (2,)), (1, (5, 7))):
        env = TdoaSchedulingEnv(obstructed=obst, episode_slots=30)
        obs, info = env.reset(seed=seed)
        for _ in range(30):
            x, ini = tdoa_design_matrix(obs, env)
            xs.append(x[ini]), ys.append(env.obstructed[ini])
            obs, _, _, _, info = env.step(TdoaScheme("ci_cr").act(obs, info, env))
    pol = LearnedInitiatorPolicy(max_iter=20).fit(np.concatenate(xs), np.concatenate(ys))
    pol.save(tmp_path)
    back = LearnedInitiatorPolicy.load(tmp_path)
    env = TdoaSchedulingEnv(obstructed=(0,), episode_slots=25)
    obs, info = env.reset(seed=123)
    for _ in range(25):
        a = pol.act(obs, info, env)
        assert a == back.act(obs, info, env) and env.action_space.contains(a)
        obs, _, _, _, info = env.step(a)


def test_ppo_runs_on_the_env():
    sb3 = pytest.importorskip("stable_baselines3")
    env = _env()
    model = sb3.PPO("MlpPolicy", env, n_steps=32, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=32)
    obs, _ = env.reset(seed=0, options={"floor_plan_seed": 0})
    a, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(a)


def test_ppo_experiment_trains_on_the_batched_env():
    pytest.importorskip("stable_baselines3")
    from uwbml.experiments.ppo_anchor_policy import train_ppo

    setting = {"n_envs": 2, "n_steps": 16, "batch_size": 16, "n_epochs": 1, "total_timesteps": 32, "n_eval": 2}
    kw = {"n_anchors": 6, "episode_steps": 10, "lam": 0.05}
    policy, record, _ = train_ppo(setting, kw, 0, lambda msg: None)  # 16 steps per tag: autoresets included
    assert record["total_timesteps"] >= 32 and record["training_episodes"] >= 2 * 2
    assert record["held_out_plans_seen_in_training"] == 0 and record["curve"]
    env = AnchorSelectionEnv(**kw)
    obs, info = env.reset(seed=0)
    assert env.action_space.contains(policy.act(obs, info, env))


def _run_experiment(out, *extra) -> int:
    """Exit code of ``experiments/train_anchor_policy.py --out OUT --quick EXTRA...`` run as a script."""
    argv = sys.argv
    sys.argv = ["train_anchor_policy.py", "--out", str(out), "--quick", *extra]
    try:
        with pytest.raises(SystemExit) as ex:
            runpy.run_path(str(repo_root() / "experiments" / "train_anchor_policy.py"), run_name="__main__")
    finally:
        sys.argv = argv
    return ex.value.code


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("issue7")
    assert _run_experiment(out) == 0
    return out, json.loads((out / "report.json").read_text())


def test_quick_experiment_writes_the_issue_keys(quick_report):
    out, rep = quick_report
    keys = {"env", "name", "mean_err_m", "p95_err_m", "energy_mj_per_fix", "reward"}
    assert all(keys <= set(r) for r in rep["policies"])
    names = {(r["env"], r["name"]) for r in rep["policies"]}
    for n in ("all", "random_k", "strongest_k", "gdop_k", "nlos_filter", "oracle", "oracle_lagged", "learned"):
        assert ("uwbml/AnchorSelection-v0", n) in names
    # the experiment's default error model: the correlation measured on Hanyang 2025 dynamic
    assert rep["error_model"] == "fitted" and rep["env_options"]["error_correlation_m"] > 0
    assert 0 < rep["env_options"]["error_white_share"] < 1
    for n in ("fi_fr", "fi_cr", "ci_fr", "ci_cr", "learned"):
        assert ("uwbml/TdoaScheduling-v0", n) in names
    assert len({r["lam"] for r in rep["tradeoff"]}) >= 2
    assert rep["training_curves"]["anchor"] and "met" in rep["target"]
    anchor = {r["name"]: r for r in rep["policies"] if r["env"] == "uwbml/AnchorSelection-v0"}
    # the hindsight oracle is the best in reward on the held-out floor plans
    assert all(anchor["oracle"]["reward"] >= r["reward"] for r in anchor.values())
    for f in ("report.md", "figures/fig_tradeoff.png", "figures/fig_training.png", "policy_anchor/policy.json"):
        assert (out / f).exists(), f
    assert rep["runtime_s"] > 0  # recorded; its speed is a benchmark's business, not a test's


def test_subset_value_policy_round_trip(tmp_path):
    from uwbml.envs.subset_value import SUBSET_FEATURES, SubsetValuePolicy, collect_subset_values

    env = _env()
    x, y = collect_subset_values(env, AllAnchors(), seeds=[0], steps=STEPS, n_random=8,
                                 options_for_seed=lambda s: {"floor_plan_seed": s})
    assert x.shape[1] == len(SUBSET_FEATURES) and x.shape[0] == y.shape[0] > STEPS
    pol = SubsetValuePolicy(max_iter=20).fit(x, y)
    pol.save(tmp_path)
    back = SubsetValuePolicy.load(tmp_path)
    obs, info = env.reset(seed=4, options={"floor_plan_seed": 4})
    for _ in range(3):
        a = pol.act(obs, info, env)
        np.testing.assert_array_equal(a, back.act(obs, info, env))
        assert a.sum() >= env.unwrapped.min_anchors
        obs, _, _, _, info = env.step(a)


def test_leave_one_out_residual_isolates_a_biased_anchor():
    """Exact ranges except anchor 3 (+1.0 m): the fix without anchor 3 is exact, so its
    leave-one-out residual is its bias; every other anchor's fix includes the biased range,
    which pulls it (here up to 0.51 m of residual on another anchor), but the biased anchor
    stands out as the largest (P4's regularised GN, 8 anchors)."""
    from uwbml.envs.imitation import leave_one_out_residuals

    rng = np.random.default_rng(0)
    anchors = np.c_[rng.uniform(0, 20, (8, 2)), rng.uniform(0.5, 3.0, 8)]
    tag = np.array([9.0, 8.0, 1.1])
    d = np.linalg.norm(anchors - tag, axis=1)
    d[3] += 1.0
    feats = {"range_m": d, "age_steps": np.zeros(8)}
    loo = leave_one_out_residuals(feats, anchors, tag)
    assert abs(loo[3] - 1.0) < 0.02
    assert int(np.argmax(np.abs(loo))) == 3 and np.all(np.abs(np.delete(loo, 3)) < 0.6)
    # stale anchors (age > 0) are measured against the last fix instead
    feats["age_steps"] = np.r_[np.zeros(7), 3.0]
    loo2 = leave_one_out_residuals(feats, anchors, tag)
    np.testing.assert_allclose(loo2[7], d[7] - np.linalg.norm(anchors[7] - tag), atol=1e-12)


def test_residual_tracker_updates_only_ranged_anchors():
    from uwbml.envs.imitation import ResidualTracker

    tr = ResidualTracker()
    m = tr.update(np.array([1.0, 2.0, np.nan]), np.array([True, False, True]))
    assert m[0].tolist() == [1.0, 1.0] and np.all(np.isnan(m[1])) and np.all(np.isnan(m[2]))
    m = tr.update(np.array([3.0, 4.0, 5.0]), np.array([True, True, False]))
    fast, slow = ResidualTracker.ALPHAS
    np.testing.assert_allclose(m[0], [(1 - fast) * 1 + fast * 3, (1 - slow) * 1 + slow * 3])
    np.testing.assert_allclose(m[1], [4.0, 4.0])  # first value of anchor 1
    assert np.all(np.isnan(m[2]))
    tr.reset()
    assert np.all(np.isnan(tr.update(np.zeros(3), np.zeros(3, bool))))


def test_lagged_oracle_is_the_hindsight_oracle_when_errors_do_not_change():
    """Infinite decorrelation distance and no white share: a link's error changes only when
    its condition does, so at every epoch whose conditions equal the previous epoch's the
    lagged oracle scores every subset exactly as the hindsight oracle does."""
    from uwbml.envs.policies import LaggedOracle

    env = _env(error_correlation_m=float("inf"))
    hind, lag = HindsightOracle(), LaggedOracle()
    obs, info = env.reset(seed=4, options={"floor_plan_seed": 4})
    u = env.unwrapped
    same = 0
    for _ in range(STEPS):
        t = u._t
        if np.array_equal(u._geom.condition[t], u._geom.condition[t - 1]):
            _, r_h, _, _ = hind.subset_rewards(env)
            _, r_l, _, _ = lag.subset_rewards(env)
            np.testing.assert_allclose(r_l, r_h, rtol=0, atol=1e-9)
            same += 1
        obs, _, term, trunc, info = env.step(lag.act(obs, info, env))
        if term or trunc:
            break
    assert same >= STEPS // 2
    # with fresh errors every epoch the two differ
    env2 = _env()
    env2.reset(seed=4, options={"floor_plan_seed": 4})
    assert not np.allclose(lag.subset_rewards(env2)[1], hind.subset_rewards(env2)[1])
    with pytest.raises(ValueError, match="errors_m"):
        env2.unwrapped.evaluate_subsets(np.ones((1, N), bool), errors_m=np.zeros(N - 1))


@pytest.mark.parametrize("extra,message", [(["--error-model", "bogus"], "invalid choice"),
                                           (["--env-option"], "expected at least one")])
def test_experiment_rejects_bad_flags(tmp_path, capsys, extra, message):
    assert _run_experiment(tmp_path, *extra) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "report.json").exists()


@pytest.mark.parametrize("extra,message", [(["--n-train", "0"], "'n_train': Input should be greater than or equal to 1"),
                                           (["--n-train", "2", "--dagger-iters", "3"], "cannot exceed"),
                                           (["--env-option", "nokey"], "--env-option needs KEY=VALUE")])
def test_experiment_rejects_bad_settings(tmp_path, capsys, extra, message):
    assert _run_experiment(tmp_path, *extra) == 2  # one line on stderr, no traceback
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "report.json").exists()


def test_experiment_joins_repeated_env_options():
    """``--env-option a=1 --env-option b=2`` (the flag repeated, as before the registry) is one list."""
    join = runpy.run_path(str(repo_root() / "experiments" / "train_anchor_policy.py"))["join_repeated"]
    argv = ["--out", "o", "--env-option", "a=1", "--quick", "--env-option", "b=2", "--env-option=c=3"]
    assert join(argv) == ["--out", "o", "--env-option", "a=1", "b=2", "c=3", "--quick"]
    assert join(["--out", "o"]) == ["--out", "o"]
