"""Train the learned anchor-selection and TDOA-initiator policies and compare them with the baselines (issue 7).

AnchorSelection-v0 (free-size action, DW1000 energy per exchange)

1. Floor plans: training seeds ``[0, n_train)``, validation seeds
   ``[n_train, n_train + n_val)`` (also training-side: used to tune every
   hyper-parameter -- the K of the K-heuristics, the learned policy's threshold),
   evaluation seeds ``[EVAL_SEED0, EVAL_SEED0 + n_eval)``, never touched before
   the final table.
2. Baselines ``all``, ``random_k``, ``strongest_k``, ``gdop_k`` (K tuned per
   lambda on the validation floor plans), ``nlos_filter``; ``oracle`` = the best
   subset in hindsight per epoch (``evaluate_subsets``).
3. ``learned`` = :class:`uwbml.envs.imitation.ImitationPolicy`: DAgger on the
   training floor plans, iteration 0 driven by the oracle, later ones by the
   learner, every visited state labelled with the oracle's subset; one scorer per
   lambda of the grid.
4. Trade-off curve: the whole procedure for every lambda of the grid; the
   ``policies`` table is at ``lam_main``.

TdoaScheduling-v0: ``fi_fr``, ``fi_cr``, ``ci_fr``, ``ci_cr`` and ``learned``
(:class:`~uwbml.envs.imitation.LearnedInitiatorPolicy`, trained on episodes with
random obstructed anchor sets, seeds < EVAL_SEED0) on held-out seeds with the P6
scenario (the fixed initiator, anchor 0, obstructed).

Writes ``OUT/report.json`` (``policies``: [{env, name, mean_err_m, p95_err_m,
energy_mj_per_fix, reward, ...}], ``tradeoff``, ``training_curves``, ``target``;
``config`` is the run's internal setting -- N, steps, seeds, lambdas), ``OUT/report.md``,
``OUT/figures/fig_tradeoff.png``, ``OUT/figures/fig_training.png`` and the trained
policies under ``OUT/policy_anchor`` / ``OUT/policy_tdoa`` (JSON + skops, no pickle).

Usage::

    uwbml run train_anchor_policy --out DIR [--quick] [--config FILE]
    python experiments/train_anchor_policy.py --out DIR [--quick] [--seed N]
        [--error-model {fitted,independent}] [--env-option KEY=VALUE ...]
        [--n-train N] [--dagger-iters N]

``error_model: fitted`` (default) draws each link's range error correlated along the
tag's path with the decorrelation distance and white share measured on real moving-tag
data (``configs/fitted/error_correlation.yaml``, written by
``experiments/measure_error_correlation.py``: Hanyang 2025 dynamic, D = 3.7 m,
w = 0.27); ``independent`` draws them independently every epoch (the env's default).
``env_option`` (``--env-option KEY=VALUE ...``; in a config file a list of ``"KEY=VALUE"``
strings) passes extra keywords to the AnchorSelection environment and overrides both
(e.g. ``error_correlation_m=1.0``; VALUE is parsed as YAML).

``--quick`` (the test suite): N = 8, few short episodes, two lambdas; < 90 s.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from ..errors import ConfigError, InvalidValueError
from ..evaluation.report import Report

__all__ = ["CONFIGS", "EVAL_SEED0", "LAM_MAIN", "REFERENCES", "Config", "anchor_env", "error_model_options",
           "figures", "markdown", "parse_env_option", "policy_row", "rollout", "run", "run_anchor", "run_tdoa",
           "summary", "target_check", "train_learned", "tune_k"]

EVAL_SEED0 = 100_000

CONFIGS = {
    "quick": dict(n_anchors=8, steps=20, n_train=4, n_val=1, n_eval=2, dagger_iters=2,
                  lams=(0.05, 1.0), k_grid=(4, 6), tdoa_train=4, tdoa_eval=1, tdoa_slots=40,
                  max_iter=40),
    "full": dict(n_anchors=10, steps=100, n_train=30, n_val=6, n_eval=12, dagger_iters=3,
                 lams=(0.0, 0.05, 0.5, 2.0), k_grid=(4, 5, 6, 8, 10), tdoa_train=30,
                 tdoa_eval=10, tdoa_slots=200, max_iter=200),
}
LAM_MAIN = 0.05
#: not heuristics: the learned policy and the two privileged references
REFERENCES = ("oracle", "oracle_lagged", "learned")


def anchor_env(n_anchors: int, lam: float, steps: int, env_options: dict | None = None):
    import gymnasium as gym

    from .. import envs  # noqa: F401  (registers the environments; gymnasium is the [envs] extra)

    kw = dict(n_anchors=n_anchors, lam=lam, episode_steps=steps, mode="empirical", device="dw1000")
    kw.update(env_options or {})
    return gym.make("uwbml/AnchorSelection-v0", **kw)


def parse_env_option(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` of ``--env-option``; VALUE parsed as YAML (``1.0`` -> float, ``none`` -> None)."""
    import yaml

    key, sep, value = text.partition("=")
    if not sep or not key.isidentifier():
        raise InvalidValueError(f"--env-option needs KEY=VALUE (e.g. error_correlation_m=1.0), got {text!r}")
    return key, yaml.safe_load(value)


def error_model_options(name: str) -> dict:
    """AnchorSelectionEnv keywords of an ``--error-model``: ``independent`` or ``fitted``."""
    if name == "independent":
        return {}
    if name != "fitted":
        raise InvalidValueError(f"--error-model must be 'fitted' or 'independent', got {name!r}")
    import yaml

    from ..paths import config_dir

    path = config_dir("fitted") / "error_correlation.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing; run experiments/measure_error_correlation.py --write-config "
                                "or pass --error-model independent")
    raw = yaml.safe_load(path.read_text())
    return {"error_correlation_m": float(raw["decorrelation_m"]), "error_white_share": float(raw["white_share"])}


def fp_options(seed: int) -> dict:
    return {"floor_plan_seed": int(seed)}


def rollout(env, policy, seeds) -> dict:
    """Run ``policy`` one episode per floor-plan seed; per-step arrays."""
    err, energy, reward, n_used = [], [], [], []
    for s in seeds:
        obs, info = env.reset(seed=int(s), options=fp_options(s))
        policy.reset()
        while True:
            action = policy.act(obs, info, env)
            obs, r, term, trunc, info = env.step(action)
            err.append(info["position_error_m"])
            energy.append(info["energy_mj"])
            reward.append(r)
            n_used.append(int(np.sum(action)))
            if term or trunc:
                break
    return {k: np.asarray(v, float) for k, v in
            (("err", err), ("energy", energy), ("reward", reward), ("n", n_used))}


def policy_row(env_id: str, name: str, r: dict, **extra) -> dict:
    """One row of the ``policies`` / ``tradeoff`` tables from a :func:`rollout`."""
    return {"env": env_id, "name": name, "mean_err_m": float(np.mean(r["err"])),
            "p95_err_m": float(np.percentile(r["err"], 95)),
            "energy_mj_per_fix": float(np.mean(r["energy"])), "reward": float(np.mean(r["reward"])),
            "anchors_per_fix": float(np.mean(r["n"])), "n_epochs": int(r["err"].size), **extra}


def train_learned(env, seeds_train, seeds_val, cfg, rng_seed: int):
    """DAgger; returns the policy and its training curve (validation reward per iteration)."""
    from ..envs.imitation import ImitationPolicy, collect
    from ..envs.policies import HindsightOracle

    oracle = HindsightOracle()
    pol = ImitationPolicy(random_state=rng_seed, max_iter=cfg["max_iter"])
    xs, ys, ws, curve = [], [], [], []
    n_iter = cfg["dagger_iters"]
    chunks = np.array_split(np.asarray(seeds_train), n_iter)
    for it in range(n_iter):
        driver = oracle if it == 0 else pol
        x, y, w = collect(env, driver, oracle, seeds=[int(s) for s in chunks[it]], steps=cfg["steps"],
                          options_for_seed=fp_options)
        xs.append(x), ys.append(y), ws.append(w)
        pol.fit(np.concatenate(xs), np.concatenate(ys), sample_weight=np.concatenate(ws))
        # threshold tuned on the validation floor plans (training side)
        best = None
        for tau in (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7):
            pol.threshold = tau
            r = float(np.mean(rollout(env, pol, seeds_val)["reward"]))
            if best is None or r > best[1]:
                best = (tau, r)
        pol.threshold = best[0]
        m = pol.model_
        curve.append({"iteration": it, "n_rows": int(sum(len(v) for v in ys)), "val_reward": best[1],
                      "threshold": best[0], "n_trees": int(m.n_iter_),
                      "train_loss": [-float(v) for v in getattr(m, "train_score_", [])],
                      "val_loss": [-float(v) for v in getattr(m, "validation_score_", [])]})
    pol.history_ = curve
    return pol, curve


def tune_k(env, make, k_grid, seeds_val, n_anchors):
    best = None
    for k in k_grid:
        if k > n_anchors:
            continue
        r = float(np.mean(rollout(env, make(k), seeds_val)["reward"]))
        if best is None or r > best[1]:
            best = (k, r)
    return best[0]


def run_anchor(cfg: dict, seed: int, out: Path, log, env_options: dict | None = None) -> dict:
    from ..envs.policies import (
        AllAnchors,
        GdopK,
        HindsightOracle,
        LaggedOracle,
        NlosFilter,
        RandomK,
        StrongestK,
    )

    n = cfg["n_anchors"]
    seeds_train = list(range(cfg["n_train"]))
    seeds_val = list(range(cfg["n_train"], cfg["n_train"] + cfg["n_val"]))
    seeds_eval = list(range(EVAL_SEED0, EVAL_SEED0 + cfg["n_eval"]))
    env_id = "uwbml/AnchorSelection-v0"
    lams = sorted(set(cfg["lams"]) | {LAM_MAIN})
    tradeoff, curves, main_rows, policy_saved = [], {}, [], None
    for lam in lams:
        t0 = time.time()
        env = anchor_env(n, lam, cfg["steps"], env_options)
        ks = {name: tune_k(env, make, cfg["k_grid"], seeds_val, n) for name, make in
              (("random_k", lambda k: RandomK(k=k, rng=seed)), ("strongest_k", lambda k: StrongestK(k=k)),
               ("gdop_k", lambda k: GdopK(k=k)))}
        learned, curves[str(lam)] = train_learned(env, seeds_train, seeds_val, cfg, seed)  # one scorer per lambda
        policies = [AllAnchors(), RandomK(k=ks["random_k"], rng=seed), StrongestK(k=ks["strongest_k"]),
                    GdopK(k=ks["gdop_k"]), NlosFilter(), HindsightOracle(), LaggedOracle(), learned]
        rows = []
        for p in policies:
            extra = {"k": ks[p.name]} if p.name in ks else {}
            rows.append(policy_row(env_id, p.name, rollout(env, p, seeds_eval), lam=lam, **extra))
        heur = [r for r in rows if r["name"] not in REFERENCES]
        best_h = max(heur, key=lambda r: r["reward"])
        for r in rows:
            tradeoff.append({**r, "best_heuristic": r["name"] == best_h["name"]})
        if lam == LAM_MAIN:
            main_rows = rows
            policy_saved = learned.save(out / "policy_anchor")
        log(f"lam={lam}: " + ", ".join(f"{r['name']} {r['reward']:.3f}" for r in rows) + f" ({time.time() - t0:.0f} s)")
    return {"rows": main_rows, "tradeoff": tradeoff, "curves": curves, "policy": str(policy_saved),
            "seeds": {"train": [seeds_train[0], seeds_train[-1]], "val": [seeds_val[0], seeds_val[-1]],
                      "eval": [seeds_eval[0], seeds_eval[-1]]}, "n_anchors": n}


def run_tdoa(cfg: dict, seed: int, out: Path) -> dict:
    from ..envs.imitation import LearnedInitiatorPolicy, tdoa_design_matrix
    from ..envs.policies import TdoaScheme
    from ..envs.tdoa_scheduling import TdoaSchedulingEnv

    rng = np.random.default_rng(seed)
    xs, ys = [], []
    base = TdoaScheme("ci_cr")
    for s in range(cfg["tdoa_train"]):
        obst = tuple(int(a) for a in rng.choice(10, size=int(rng.integers(1, 3)), replace=False))
        env = TdoaSchedulingEnv(obstructed=obst, episode_slots=cfg["tdoa_slots"])
        obs, info = env.reset(seed=s)
        for _ in range(cfg["tdoa_slots"]):
            x, ini = tdoa_design_matrix(obs, env)
            xs.append(x[ini]), ys.append(env.obstructed[ini])
            obs, _, term, trunc, info = env.step(base.act(obs, info, env))
            if term or trunc:
                break
    learned = LearnedInitiatorPolicy(random_state=seed).fit(np.concatenate(xs), np.concatenate(ys))
    learned.history_ = [{"n_rows": int(sum(len(v) for v in ys)), "n_trees": int(learned.model_.n_iter_),
                         "train_loss": [-float(v) for v in getattr(learned.model_, "train_score_", [])]}]
    learned.save(out / "policy_tdoa")
    rows = []
    for scenario, obst in (("obstructed_fixed_initiator", (0,)), ("clean_fixed_initiator", (1,))):
        env = TdoaSchedulingEnv(obstructed=obst, episode_slots=cfg["tdoa_slots"])
        for p in [TdoaScheme(s) for s in TdoaScheme.SCHEMES] + [learned]:
            err, energy, reward = [], [], []
            for s in range(EVAL_SEED0, EVAL_SEED0 + cfg["tdoa_eval"]):
                obs, info = env.reset(seed=s)
                p.reset()
                while True:
                    obs, r, term, trunc, info = env.step(p.act(obs, info, env))
                    err.append(info["position_error_m"]), energy.append(info["energy_mj"]), reward.append(r)
                    if term or trunc:
                        break
            r = {"err": np.asarray(err), "energy": np.asarray(energy), "reward": np.asarray(reward),
                 "n": np.full(len(err), env.k)}
            rows.append(policy_row("uwbml/TdoaScheduling-v0", p.name, r, scenario=scenario, obstructed=list(obst)))
    return {"rows": rows, "curve": learned.history_}


def target_check(rows: list[dict]) -> dict:
    by = {r["name"]: r for r in rows}
    heur = [r for r in rows if r["name"] not in REFERENCES]
    best = max(heur, key=lambda r: r["reward"])
    lr, orc = by["learned"], by["oracle"]
    # rewards are negative: "beats by 10 %" = reward at least 10 % closer to zero
    improvement = (lr["reward"] - best["reward"]) / abs(best["reward"])
    gap = orc["reward"] - best["reward"]
    closed = (lr["reward"] - best["reward"]) / gap if gap > 0 else float("nan")
    ok_energy = lr["energy_mj_per_fix"] <= best["energy_mj_per_fix"] + 1e-9
    return {"best_heuristic": best["name"], "best_heuristic_reward": best["reward"],
            "learned_reward": lr["reward"], "oracle_reward": orc["reward"],
            "improvement_over_best_heuristic": improvement, "gap_closed": closed,
            "energy_equal_or_lower": bool(ok_energy),
            "met": bool(improvement >= 0.10 and ok_energy and closed >= 0.5)}


def figures(rep: dict) -> dict:
    """``{"fig_tradeoff": Figure, "fig_training": Figure}`` (the :class:`Report`'s figures)."""
    from ..reporting import subplots

    figs = {}
    fig, ax = subplots(figsize=(6, 4.5))
    names = sorted({r["name"] for r in rep["tradeoff"]})
    for name in names:
        pts = sorted((r for r in rep["tradeoff"] if r["name"] == name), key=lambda r: r["lam"])
        ax.plot([p["energy_mj_per_fix"] for p in pts], [p["mean_err_m"] for p in pts], "o-", label=name, ms=4)
    ax.set_xlabel("energy per fix (mJ)")
    ax.set_ylabel("mean position error (m)")
    ax.set_title("error-energy trade-off over lambda (held-out floor plans)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    figs["fig_tradeoff"] = fig
    fig, axes = subplots(1, 2, figsize=(10, 4))
    for lam, curve in rep["training_curves"]["anchor"].items():
        axes[0].plot([c["n_rows"] for c in curve], [c["val_reward"] for c in curve], "o-", label=f"lam={lam}")
        last = curve[-1]
        if last["train_loss"]:
            axes[1].plot(last["train_loss"], label=f"train lam={lam}")
        if last["val_loss"]:
            axes[1].plot(last["val_loss"], "--", label=f"val lam={lam}")
    axes[0].set_xlabel("training rows (anchor-epochs, DAgger)")
    axes[0].set_ylabel("validation reward (training-side floor plans)")
    axes[1].set_xlabel("boosting iteration (last DAgger fit)")
    axes[1].set_ylabel("log loss")
    axes[0].legend(fontsize=7)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    figs["fig_training"] = fig
    return figs


def markdown(rep: dict) -> str:
    def table(rows, cols):
        head = "| " + " | ".join(c for c, _ in cols) + " |\n|" + "---|" * len(cols)
        body = ["| " + " | ".join(f(r) for _, f in cols) + " |" for r in rows]
        return "\n".join([head, *body])

    cols = [("env", lambda r: r["env"].split("/")[1]), ("policy", lambda r: r["name"]),
            ("mean err (m)", lambda r: f"{r['mean_err_m']:.3f}"), ("P95 err (m)", lambda r: f"{r['p95_err_m']:.3f}"),
            ("energy/fix (mJ)", lambda r: f"{r['energy_mj_per_fix']:.3f}"), ("reward", lambda r: f"{r['reward']:.4f}"),
            ("anchors/fix", lambda r: f"{r['anchors_per_fix']:.2f}"),
            ("note", lambda r: (f"K={r['k']}" if "k" in r else "") + r.get("scenario", ""))]
    t = rep["target"]
    L = ["# Issue 7: anchor selection and TDOA scheduling policies", "",
         f"Run {rep['runtime_s']} s{' (quick)' if rep['quick'] else ''}; N = {rep['anchor']['n_anchors']} anchors, "
         f"DW1000, empirical measurement mode, error model `{rep.get('error_model', 'independent')}` "
         f"(env options {rep.get('env_options') or {}}). Floor-plan seeds: train {rep['anchor']['seeds']['train']}, "
         f"validation {rep['anchor']['seeds']['val']} (tuning), evaluation {rep['anchor']['seeds']['eval']} (held out).", "",
         f"## Held-out evaluation (AnchorSelection at lambda = {LAM_MAIN} /mJ; TDOA lambda = 0)", "",
         table(rep["policies"], cols), "",
         "## Target", "",
         f"best heuristic `{t['best_heuristic']}` reward {t['best_heuristic_reward']:.4f}; learned "
         f"{t['learned_reward']:.4f}; oracle {t['oracle_reward']:.4f}.  Improvement over the best heuristic "
         f"{100 * t['improvement_over_best_heuristic']:.1f} % (target >= 10 %), gap to the oracle closed "
         f"{100 * t['gap_closed']:.1f} % (target >= 50 %), energy equal or lower: {t['energy_equal_or_lower']}. "
         f"**Met: {t['met']}**", "",
         "## Error-energy trade-off over lambda (held-out floor plans)", "",
         table(sorted(rep["tradeoff"], key=lambda r: (r["name"], r["lam"])),
               [("lambda", lambda r: f"{r['lam']}"), *cols[1:6], ("note", cols[7][1])]), "",
         "![trade-off](figures/fig_tradeoff.png)", "", "## Training curves", "",
         "![training](figures/fig_training.png)", ""]
    return "\n".join(L) + "\n"


class Config(BaseModel):
    """Settings of the issue-7 run (the rest -- N, steps, lambdas, K grid -- is the quick / full setting)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    seed: int = Field(0, description="seed of the learners, the random-K baseline and the TDOA training draws")
    env_option: tuple[str, ...] = Field(
        (), description="extra AnchorSelectionEnv keywords, KEY=VALUE each (VALUE parsed as YAML), e.g. "
        "error_correlation_m=1.0 (metres); they override error_model")
    error_model: Literal["fitted", "independent"] = Field(
        "fitted", description="range errors correlated along the path as measured on Hanyang 2025 dynamic "
        "(configs/fitted/error_correlation.yaml; default) or independent every epoch")
    n_train: int | None = Field(None, ge=1, description="training floor plans (default: 30 full, 4 quick); "
                                "the validation plans follow them")
    dagger_iters: int | None = Field(None, ge=1, description="DAgger iterations (default: 3 full, 2 quick)")

    @field_validator("env_option")
    @classmethod
    def _key_value(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for text in v:
            parse_env_option(text)
        return v


def run(cfg: Config, out: Path, quick: bool = False) -> Report:
    """Both environments' policy tables, the trade-off over lambda and the target check."""
    out = Path(out)
    env_options = {**error_model_options(cfg.error_model), **dict(parse_env_option(t) for t in cfg.env_option)}
    t0 = time.time()
    setting = dict(CONFIGS["quick" if quick else "full"])
    for key in ("n_train", "dagger_iters"):
        if getattr(cfg, key) is not None:
            setting[key] = int(getattr(cfg, key))
    if setting["dagger_iters"] > setting["n_train"]:
        raise ConfigError(f"--dagger-iters ({setting['dagger_iters']}) cannot exceed the training floor plans "
                          f"({setting['n_train']}, --n-train)")
    out.mkdir(parents=True, exist_ok=True)

    def log(msg):
        print(f"[{time.time() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    # one thread: the boosting models are small, and OpenMP spin-waiting on a shared machine
    # costs more than it gains
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        anchor = run_anchor(setting, cfg.seed, out, log, env_options)
        tdoa = run_tdoa(setting, cfg.seed, out)
    log("tdoa done")
    tdoa_main = [r for r in tdoa["rows"] if r["scenario"] == "obstructed_fixed_initiator"]
    rep = {"quick": quick, "seed": cfg.seed, "config": setting, "lam_main": LAM_MAIN, "error_model": cfg.error_model,
           "env_options": env_options,
           "policies": anchor["rows"] + tdoa_main, "tdoa_all_scenarios": tdoa["rows"],
           "tradeoff": anchor["tradeoff"], "anchor": {k: anchor[k] for k in ("seeds", "n_anchors", "policy")},
           "training_curves": {"anchor": anchor["curves"], "tdoa": tdoa["curve"]},
           "target": target_check(anchor["rows"])}
    rep["runtime_s"] = round(time.time() - t0, 1)
    return Report("train_anchor_policy", rep, markdown(rep), figures(rep))


def summary(rep: dict) -> dict:
    """What the script prints: the run time and whether the issue-7 target was met."""
    return {"runtime_s": rep["runtime_s"], "target_met": rep["target"]["met"]}
