"""Train a PPO policy (stable-baselines3) for AnchorSelection-v0 and compare it with the baselines (issue 18).

The evaluation is :mod:`uwbml.experiments.train_anchor_policy`'s: N = 10 anchors (quick: 8),
DW1000, lambda = 0.05 /mJ, range errors correlated along the path (``error_model``), the
held-out floor plans ``[EVAL_SEED0, EVAL_SEED0 + n_eval)`` one 100-epoch episode each
(:func:`~uwbml.experiments.train_anchor_policy.rollout`, :func:`~uwbml.experiments.train_anchor_policy.policy_row`),
the K of ``random_k`` / ``strongest_k`` / ``gdop_k`` tuned on the validation floor plans
``[n_train, n_train + n_val)``.  Rerun here: those heuristics, ``nlos_filter``, ``all`` and the
two privileged references (``oracle``, ``oracle_lagged``); the DAgger policy (``learned``) is
loaded from ``dagger_policy`` when given (a ``policy_anchor`` folder of a
``train_anchor_policy`` run), else its row is the full run's (docs/envs.md).

PPO: ``MlpPolicy`` (two hidden layers of 64, tanh), observations and rewards normalised
(``VecNormalize``; evaluation with the frozen statistics, deterministic actions), trained on
:class:`uwbml.envs.vector.AnchorSelectionVecEnv` (``n_envs`` tags stepped at once, same-step
autoreset) through a stable-baselines3 ``VecEnv`` adapter.  Training episodes draw a new
building each from the environment's training range (``floor_plan="train"``, seeds
``[0, 10^6)``); the seeds used are recorded and none may be a held-out one (checked).

Writes ``OUT/report.json`` (``policies``: the rows of ``train_anchor_policy``'s table plus
``ppo``; ``ppo``: settings, training steps, wall time, the training curve), ``OUT/report.md``,
``OUT/figures/fig_ppo_training.png`` and ``OUT/ppo_model.zip`` + ``OUT/ppo_vecnormalize.json``.

    uwbml run ppo_anchor_policy --out DIR [--quick]
    python -m uwbml.experiments.ppo_anchor_policy --out DIR [--quick] [--total-timesteps N]

``--quick`` (the test suite): N = 8, 2048 PPO steps, 2 held-out plans of 20 epochs.
Needs stable-baselines3 (``pip install uwbml[rl]``).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..evaluation.report import Report
from ..extras import require
from .train_anchor_policy import (
    EVAL_SEED0,
    LAM_MAIN,
    anchor_env,
    error_model_options,
    policy_row,
    rollout,
    tune_k,
)

__all__ = ["CONFIGS", "DAGGER_FULL_RUN", "Config", "PpoPolicy", "markdown", "run", "summary", "train_ppo"]

CONFIGS = {
    "quick": dict(n_anchors=8, steps=20, n_train=4, n_val=1, n_eval=2, k_grid=(4, 6), total_timesteps=2048,
                  n_envs=4, n_steps=128, batch_size=128, n_epochs=2),
    "full": dict(n_anchors=10, steps=100, n_train=30, n_val=6, n_eval=12, k_grid=(4, 5, 6, 8, 10),
                 total_timesteps=200_000, n_envs=16, n_steps=256, batch_size=512, n_epochs=10),
}
#: the DAgger row of the full train_anchor_policy run (docs/envs.md, lambda = 0.05, fitted errors)
DAGGER_FULL_RUN = {"env": "uwbml/AnchorSelection-v0", "name": "learned", "mean_err_m": 0.514, "p95_err_m": 1.478,
                   "energy_mj_per_fix": 1.205, "reward": -0.575, "source": "docs/envs.md (full run of train_anchor_policy)"}


class PpoPolicy:
    """A trained stable-baselines3 model as a policy: ``act(obs, info, env)`` (deterministic)."""

    name = "ppo"

    def __init__(self, model, obs_mean: np.ndarray, obs_var: np.ndarray, clip_obs: float, epsilon: float):
        self.model = model
        self.obs_mean, self.obs_var = np.asarray(obs_mean, float), np.asarray(obs_var, float)
        self.clip_obs, self.epsilon = float(clip_obs), float(epsilon)

    def reset(self) -> None:
        pass

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """VecNormalize's observation transform with the training statistics."""
        z = (np.asarray(obs, float) - self.obs_mean) / np.sqrt(self.obs_var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)

    def act(self, obs, info, env):
        action, _ = self.model.predict(self.normalize(obs)[None], deterministic=True)
        return np.asarray(action[0], dtype=np.int8)


def _sb3_vec_env(vec):
    """A stable-baselines3 ``VecEnv`` over a same-step-autoreset :class:`AnchorSelectionVecEnv`."""
    from stable_baselines3.common.vec_env import VecEnv

    class _Adapter(VecEnv):
        def __init__(self, venv):
            self.venv = venv
            self.plan_seeds: list[int] = []
            super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

        def _record_plans(self, rows) -> None:
            self.plan_seeds.extend(int(self.venv.envs[i].plan.seed) for i in rows)

        def reset(self):
            seeds = [s for s in self._seeds] if any(s is not None for s in self._seeds) else None
            obs, _ = self.venv.reset(seed=seeds)
            self._reset_seeds()
            self._record_plans(range(self.num_envs))
            return obs

        def step_async(self, actions):
            self._actions = actions

        def step_wait(self):
            obs, rew, term, trunc, infos = self.venv.step(np.asarray(self._actions))
            done = term | trunc
            out = [{} for _ in range(self.num_envs)]
            for i in np.flatnonzero(done).tolist():
                out[i]["terminal_observation"] = infos["final_obs"][i]
                out[i]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
            if done.any():
                self._record_plans(np.flatnonzero(done).tolist())
            return obs, rew.astype(np.float32), done, out

        def close(self):
            self.venv.close()

        def get_attr(self, attr_name, indices=None):
            return [getattr(self.venv.envs[i], attr_name) for i in self._get_indices(indices)]

        def set_attr(self, attr_name, value, indices=None):
            for i in self._get_indices(indices):
                setattr(self.venv.envs[i], attr_name, value)

        def env_method(self, method_name, *args, indices=None, **kwargs):
            return [getattr(self.venv.envs[i], method_name)(*args, **kwargs) for i in self._get_indices(indices)]

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False for _ in self._get_indices(indices)]

    return _Adapter(vec)


def train_ppo(setting: dict, env_kwargs: dict, seed: int, log, *, gamma: float = 0.9,
              ent_coef: float = 0.0) -> tuple[PpoPolicy, dict, object]:
    """PPO on the batched environment; returns the policy, the training record and the model."""
    require("stable_baselines3", "the PPO experiment (pip install uwbml[rl])")
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize

    from ..envs.vector import AnchorSelectionVecEnv

    torch.set_num_threads(1)
    vec = AnchorSelectionVecEnv(setting["n_envs"], autoreset_mode="same_step", floor_plan="train", **env_kwargs)
    adapter = _sb3_vec_env(vec)
    adapter.seed(seed)
    venv = VecNormalize(adapter, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=gamma)
    curve: list[dict] = []

    class _Curve(BaseCallback):
        def __init__(self):
            super().__init__()
            self._rewards: list[float] = []

        def _on_step(self) -> bool:
            self._rewards.extend(venv.get_original_reward().ravel().tolist())
            return True

        def _on_rollout_end(self) -> None:
            curve.append({"timesteps": int(self.num_timesteps), "mean_reward": float(np.mean(self._rewards))})
            log(f"ppo {self.num_timesteps} steps: mean training reward {curve[-1]['mean_reward']:.3f}")
            self._rewards = []

    hp = {"n_steps": setting["n_steps"], "batch_size": setting["batch_size"], "n_epochs": setting["n_epochs"],
          "learning_rate": 3e-4, "gamma": gamma, "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": ent_coef,
          "policy_kwargs": {"net_arch": [64, 64]}}
    model = PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **hp)
    t0 = time.perf_counter()
    model.learn(total_timesteps=int(setting["total_timesteps"]), callback=_Curve())
    wall = time.perf_counter() - t0
    policy = PpoPolicy(model, venv.obs_rms.mean, venv.obs_rms.var, venv.clip_obs, venv.epsilon)
    seeds = np.asarray(adapter.plan_seeds)
    held = (seeds >= EVAL_SEED0) & (seeds < EVAL_SEED0 + setting["n_eval"])
    record = {"total_timesteps": int(model.num_timesteps), "wall_s": round(wall, 1),
              "steps_per_s": round(model.num_timesteps / wall, 1), "n_envs": setting["n_envs"],
              "hyperparameters": {k: v for k, v in hp.items()}, "obs_normalisation": "VecNormalize (clip 10)",
              "reward_normalisation": f"VecNormalize (gamma {gamma})", "training_episodes": int(seeds.size),
              "training_floor_plans": int(np.unique(seeds).size), "held_out_plans_seen_in_training": int(held.sum()),
              "curve": curve, "torch_threads": 1}
    venv.close()
    return policy, record, model


def markdown(rep: dict) -> str:
    cols = [("policy", lambda r: r["name"] + (f" (K = {r['k']})" if "k" in r else "")),
            ("mean err (m)", lambda r: f"{r['mean_err_m']:.3f}"), ("P95 err (m)", lambda r: f"{r['p95_err_m']:.3f}"),
            ("energy/fix (mJ)", lambda r: f"{r['energy_mj_per_fix']:.3f}"), ("reward", lambda r: f"{r['reward']:.3f}"),
            ("source", lambda r: r.get("source", "this run"))]
    head = "| " + " | ".join(c for c, _ in cols) + " |\n|" + "---|" * len(cols)
    body = "\n".join("| " + " | ".join(f(r) for _, f in cols) + " |" for r in rep["policies"])
    p = rep["ppo"]
    return "\n".join([
        "# PPO for AnchorSelection-v0 (issue 18)", "",
        f"N = {rep['n_anchors']}, lambda = {LAM_MAIN} /mJ, error model `{rep['error_model']}`, held-out floor plans "
        f"{rep['seeds']['eval']} ({rep['n_eval_epochs']} epochs). PPO: {p['total_timesteps']} steps in {p['wall_s']} s "
        f"({p['steps_per_s']} steps/s, {p['n_envs']} batched tags), {p['training_floor_plans']} training floor plans, "
        f"held-out plans seen in training: {p['held_out_plans_seen_in_training']}.", "",
        head, body, "", "![training](figures/fig_ppo_training.png)", ""])


def figures(rep: dict) -> dict:
    from ..reporting import subplots

    fig, ax = subplots(figsize=(6, 4))
    c = rep["ppo"]["curve"]
    ax.plot([p["timesteps"] for p in c], [p["mean_reward"] for p in c], "o-", ms=3)
    ax.set_xlabel("PPO training steps")
    ax.set_ylabel("mean step reward in the rollout (training floor plans)")
    ax.set_title("PPO on AnchorSelection-v0")
    fig.tight_layout()
    return {"fig_ppo_training": fig}


class Config(BaseModel):
    """Settings of the PPO run (the rest -- N, steps, seeds -- is the quick / full setting)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    seed: int = Field(0, description="seed of PPO, of the training episodes and of the random-K baseline")
    total_timesteps: int | None = Field(None, ge=1, description="PPO steps (default: 200000 full, 2048 quick)")
    n_envs: int | None = Field(None, ge=1, description="tags stepped at once during training (default 16; quick 4)")
    error_model: Literal["fitted", "independent"] = Field(
        "fitted", description="range errors correlated along the path (configs/fitted/error_correlation.yaml) "
        "or independent every epoch, as in train_anchor_policy")
    gamma: float = Field(0.9, gt=0.0, le=1.0, description="PPO discount: the reward is per epoch and an action "
                         "reaches later epochs only through the ranging history (ages, residuals), so short")
    ent_coef: float = Field(0.0, ge=0.0, description="PPO entropy bonus")
    dagger_policy: str | None = Field(None, description="a policy_anchor folder of a train_anchor_policy run "
                                      "(evaluated here); default: the full run's DAgger row from docs/envs.md")


def run(cfg: Config, out: Path, quick: bool = False) -> Report:
    """PPO beside the heuristics and references of train_anchor_policy, on its held-out floor plans."""
    from ..envs.policies import (
        AllAnchors,
        GdopK,
        HindsightOracle,
        LaggedOracle,
        NlosFilter,
        RandomK,
        StrongestK,
    )

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    setting = dict(CONFIGS["quick" if quick else "full"])
    for key in ("total_timesteps", "n_envs"):
        if getattr(cfg, key) is not None:
            setting[key] = int(getattr(cfg, key))
    t0 = time.time()

    def log(msg):
        print(f"[{time.time() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    env_options = error_model_options(cfg.error_model)
    n, steps = setting["n_anchors"], setting["steps"]
    env_kwargs = dict(n_anchors=n, lam=LAM_MAIN, episode_steps=steps, mode="empirical", device="dw1000", **env_options)
    policy, record, model = train_ppo(setting, env_kwargs, cfg.seed, log, gamma=cfg.gamma, ent_coef=cfg.ent_coef)
    model.save(out / "ppo_model.zip")
    (out / "ppo_vecnormalize.json").write_text(json.dumps(
        {"obs_mean": policy.obs_mean.tolist(), "obs_var": policy.obs_var.tolist(), "clip_obs": policy.clip_obs,
         "epsilon": policy.epsilon}))
    log("ppo trained")

    seeds_val = list(range(setting["n_train"], setting["n_train"] + setting["n_val"]))
    seeds_eval = list(range(EVAL_SEED0, EVAL_SEED0 + setting["n_eval"]))
    env = anchor_env(n, LAM_MAIN, steps, env_options)
    ks = {name: tune_k(env, make, setting["k_grid"], seeds_val, n) for name, make in
          (("random_k", lambda k: RandomK(k=k, rng=cfg.seed)), ("strongest_k", lambda k: StrongestK(k=k)),
           ("gdop_k", lambda k: GdopK(k=k)))}
    pols = [AllAnchors(), RandomK(k=ks["random_k"], rng=cfg.seed), StrongestK(k=ks["strongest_k"]),
            GdopK(k=ks["gdop_k"]), NlosFilter(), policy, HindsightOracle(), LaggedOracle()]
    rows = []
    for p in pols:
        extra = {"k": ks[p.name]} if p.name in ks else {}
        rows.append(policy_row("uwbml/AnchorSelection-v0", p.name, rollout(env, p, seeds_eval), lam=LAM_MAIN, **extra))
        log(f"{p.name}: reward {rows[-1]['reward']:.3f}")
    if cfg.dagger_policy:
        from ..envs.imitation import ImitationPolicy

        dagger = ImitationPolicy.load(cfg.dagger_policy)
        rows.append(policy_row("uwbml/AnchorSelection-v0", "learned", rollout(env, dagger, seeds_eval), lam=LAM_MAIN,
                               source=f"{cfg.dagger_policy} (evaluated here)"))
    elif not quick:
        rows.append(dict(DAGGER_FULL_RUN))
    heur = [r for r in rows if r["name"] in ("all", "random_k", "strongest_k", "gdop_k", "nlos_filter")]
    best = max(heur, key=lambda r: r["reward"])
    ppo = next(r for r in rows if r["name"] == "ppo")
    rep = {"quick": quick, "seed": cfg.seed, "config": setting, "error_model": cfg.error_model, "env_options": env_options,
           "n_anchors": n, "lam": LAM_MAIN, "n_eval_epochs": int(ppo["n_epochs"]),
           "seeds": {"val": [seeds_val[0], seeds_val[-1]], "eval": [seeds_eval[0], seeds_eval[-1]]},
           "policies": rows, "ppo": record,
           "comparison": {"best_heuristic": best["name"], "best_heuristic_reward": best["reward"],
                          "ppo_reward": ppo["reward"],
                          "ppo_vs_best_heuristic": (ppo["reward"] - best["reward"]) / abs(best["reward"])}}
    if record["held_out_plans_seen_in_training"]:
        log(f"warning: {record['held_out_plans_seen_in_training']} training episodes used a held-out floor plan")
    rep["runtime_s"] = round(time.time() - t0, 1)
    return Report("ppo_anchor_policy", rep, markdown(rep), figures(rep))


def summary(rep: dict) -> dict:
    """What the script prints: run time, PPO's training time and its reward against the best heuristic."""
    c = rep["comparison"]
    return {"runtime_s": rep["runtime_s"], "ppo_wall_s": rep["ppo"]["wall_s"], "ppo_reward": c["ppo_reward"],
            "best_heuristic": c["best_heuristic"], "best_heuristic_reward": c["best_heuristic_reward"]}


if __name__ == "__main__":  # pragma: no cover - python -m uwbml.experiments.ppo_anchor_policy
    from . import cli_main

    sys.exit(cli_main("ppo_anchor_policy"))
