"""Environment throughput: steps per second of every registered uwbml environment, against CartPole-v1.

Prints one JSON object on stdout (progress on stderr)::

    python benchmarks/bench_envs.py                       # 20,000 steps per env id, 3 repeats
    python benchmarks/bench_envs.py --steps 5000 --repeats 5 --cir-steps 20
    python benchmarks/bench_envs.py --batch-sizes 1 4 16 64 --figure docs/figures/envs/batch_steps_per_s.png

Runs in one process on one core (``OMP/MKL/OPENBLAS_NUM_THREADS=1`` before numpy is
imported).  Machines differ and are shared, so every rate is reported beside gymnasium's
``CartPole-v1`` timed by the same harness in the same repeat, interleaved with it
(``cartpole_steps_per_s``, ``ratio_to_cartpole``; medians over ``--repeats``).  Each env id
is stepped with pre-drawn random actions (the policy costs nothing), resets included (every
``episode_steps`` steps), after a warm-up episode that is not timed, through ``gym.make``
(without the env checker).  ``uwbml/AnchorSelection-v0`` runs with N = 12 anchors in the
empirical measurement mode (target: >= 0.25 x CartPole), also with the range errors
correlated along the path (``anchor_selection_correlated_errors``); its CIR mode is timed
separately on ``--cir-steps`` steps.  ``uwbml/TdoaScheduling-v0``: target >= 0.1 x CartPole.

The batch mode (``batch``): ``gym.make_vec(env_id, num_envs=B)`` (:mod:`uwbml.envs.vector`,
B tags stepped at once), ``env_steps_per_s`` = B x batch steps per second over whole episodes
(about ``--batch-env-steps`` sub-environment steps, at least one episode each, so the resets
are charged as in the single-env timing), for every ``--batch-sizes``; ``--figure`` draws it.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import uwbml.envs  # noqa: E402,F401  (registers the ids)

#: env id -> steps/s target as a share of CartPole-v1's in the same run (issue 18)
TARGET_RATIO = {"uwbml/AnchorSelection-v0": 0.25, "uwbml/TdoaScheduling-v0": 0.1}
ENV_KWARGS = {"uwbml/AnchorSelection-v0": {"n_anchors": 12, "mode": "empirical"}, "uwbml/TdoaScheduling-v0": {}}


def _actions(space: gym.Space, n: int, seed: int) -> list:
    space.seed(seed)
    return [space.sample() for _ in range(min(n, 4096))]


def time_env(env_id: str, steps: int, seed: int = 0, **kwargs) -> dict:
    env = gym.make(env_id, disable_env_checker=True, **kwargs)
    acts = _actions(env.action_space, steps, seed)
    env.reset(seed=seed)
    done = False
    while not done:  # warm-up episode (imports, caches)
        _, _, term, trunc, _ = env.step(acts[0])
        done = term or trunc
    env.reset(seed=seed + 1)
    resets = 0
    t0 = time.perf_counter()
    for i in range(steps):
        _, _, term, trunc, _ = env.step(acts[i % len(acts)])
        if term or trunc:
            env.reset()
            resets += 1
    dt = time.perf_counter() - t0
    env.close()
    return {"steps": steps, "seconds": round(dt, 4), "steps_per_s": round(steps / dt, 1), "resets": resets,
            "kwargs": {k: v for k, v in kwargs.items()}}


def time_vector(env_id: str, num_envs: int, env_steps: int, seed: int = 0, **kwargs) -> dict:
    """About ``env_steps`` sub-environment steps of ``gym.make_vec(env_id, num_envs)``, in whole episodes.

    The sub-environments run in step, so every ``episode + 1`` batch steps (next-step autoreset)
    each resets once: timing whole episodes charges the resets as the single env's timing does.
    """
    envs = gym.make_vec(env_id, num_envs=num_envs, **kwargs)
    env0 = envs.envs[0] if hasattr(envs, "envs") else envs.env
    cycle = int(getattr(env0, "episode_steps", getattr(env0, "episode_slots", 0))) + 1
    n_batch = cycle * max(1, round(env_steps / (num_envs * cycle)))
    envs.action_space.seed(seed)
    acts = [envs.action_space.sample() for _ in range(min(n_batch, 256))]
    envs.reset(seed=seed)
    t0 = time.perf_counter()
    for i in range(n_batch):
        envs.step(acts[i % len(acts)])
    dt = time.perf_counter() - t0
    envs.close()
    return {"num_envs": num_envs, "batch_steps": n_batch, "episodes_per_sub_env": n_batch // cycle,
            "seconds": round(dt, 4), "env_steps_per_s": round(n_batch * num_envs / dt, 1)}


def _median(values) -> float:
    return float(np.median(np.asarray(values, dtype=float)))


def compare(env_id: str, steps: int, repeats: int, cartpole_steps: int, **kwargs) -> dict:
    """``repeats`` interleaved (CartPole, env) timings; medians of both and of their ratio."""
    runs = []
    for r in range(repeats):
        cp = time_env("CartPole-v1", cartpole_steps, seed=r)["steps_per_s"]
        res = time_env(env_id, steps, seed=r, **kwargs)
        runs.append({"steps_per_s": res["steps_per_s"], "cartpole_steps_per_s": cp,
                     "ratio_to_cartpole": round(res["steps_per_s"] / cp, 4), "resets": res["resets"]})
    out = {"steps": steps, "repeats": repeats, "kwargs": kwargs,
           "steps_per_s": _median([r["steps_per_s"] for r in runs]),
           "cartpole_steps_per_s": _median([r["cartpole_steps_per_s"] for r in runs]),
           "ratio_to_cartpole": round(_median([r["ratio_to_cartpole"] for r in runs]), 4), "runs": runs}
    if env_id in TARGET_RATIO:
        out["target_ratio_to_cartpole"] = TARGET_RATIO[env_id]
        out["meets_target"] = out["ratio_to_cartpole"] >= TARGET_RATIO[env_id]
    return out


def batch_curve(env_id: str, sizes, env_steps: int, repeats: int, cartpole_steps_per_s: float, **kwargs) -> list[dict]:
    rows = []
    for b in sizes:
        rates = [time_vector(env_id, b, env_steps, seed=r, **kwargs)["env_steps_per_s"] for r in range(repeats)]
        rate = _median(rates)
        rows.append({"num_envs": b, "env_steps_per_s": rate, "runs": rates,
                     "ratio_to_cartpole": round(rate / cartpole_steps_per_s, 4)})
        print(f"  {env_id} B={b}: {rate:.0f} env-steps/s", file=sys.stderr)
    return rows


def figure(out: dict, path: str) -> None:
    """Env steps/s (left) and their ratio to CartPole-v1 (right) against the batch size."""
    from uwbml.reporting import subplots

    fig, (ax_rate, ax) = subplots(1, 2, figsize=(11, 4.2), what="the benchmark figure")
    for env_id, rows in out["batch"].items():
        name = env_id.split("/")[1]
        b = [r["num_envs"] for r in rows]
        line = ax_rate.plot(b, [r["env_steps_per_s"] for r in rows], "o-", label=f"{name}, batched")[0]
        ax_rate.axhline(out["env_ids"][env_id]["steps_per_s"], color=line.get_color(), ls=":", lw=1,
                        label=f"{name}, gym.make (one tag)")
        ax.plot(b, [r["ratio_to_cartpole"] for r in rows], "o-", color=line.get_color(), label=f"{name}, batched")
        ax.axhline(out["env_ids"][env_id]["ratio_to_cartpole"], color=line.get_color(), ls=":", lw=1,
                   label=f"{name}, gym.make (one tag)")
        if env_id in TARGET_RATIO:
            ax.axhline(TARGET_RATIO[env_id], color=line.get_color(), ls="--", lw=0.8, alpha=0.6,
                       label=f"{name}, issue-18 target")
    for a in (ax_rate, ax):
        a.set_xscale("log", base=2)
        a.set_yscale("log")
        a.set_xlabel("batch size B (tags stepped at once)")
        a.legend(fontsize=7)
    ax_rate.set_ylabel("env steps/s (B x batch steps/s, resets included)")
    ax.set_ylabel("env steps/s / CartPole-v1 steps/s (same run)")
    ax_rate.set_title("Environment throughput", fontsize=9)
    ax.set_title(f"against CartPole-v1 ({out['cartpole_steps_per_s']:.0f} steps/s in this run)", fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    fig.savefig(path, dpi=120)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=3, help="interleaved CartPole / env timings (medians reported)")
    ap.add_argument("--cartpole-steps", type=int, default=100_000)
    ap.add_argument("--cir-steps", type=int, default=20, help="steps of the CIR-mode run (0: skip)")
    ap.add_argument("--batch-sizes", type=int, nargs="*", default=[1, 4, 16, 64, 256])
    ap.add_argument("--batch-env-steps", type=int, default=20_000, help="sub-environment steps per batch timing")
    ap.add_argument("--figure", default=None, help="write the batch-size figure here (PNG)")
    args = ap.parse_args(argv)
    out: dict = {"python": platform.python_version(), "numpy": np.__version__, "gymnasium": gym.__version__,
                 "env_ids": {}, "batch": {}}
    for env_id, kw in ENV_KWARGS.items():
        print(f"timing {env_id} {kw} against CartPole-v1 ({args.repeats} repeats)", file=sys.stderr)
        out["env_ids"][env_id] = compare(env_id, args.steps, args.repeats, args.cartpole_steps, **kw)
    print("timing uwbml/AnchorSelection-v0 (errors correlated along the path)", file=sys.stderr)
    out["anchor_selection_correlated_errors"] = compare(
        "uwbml/AnchorSelection-v0", args.steps, args.repeats, args.cartpole_steps, n_anchors=12, mode="empirical",
        error_correlation_m=3.68, error_white_share=0.27,  # configs/fitted/error_correlation.yaml
    )
    if args.cir_steps > 0:
        print("timing uwbml/AnchorSelection-v0 (cir, N=12)", file=sys.stderr)
        out["anchor_selection_cir_mode"] = time_env(
            "uwbml/AnchorSelection-v0", args.cir_steps, n_anchors=12, mode="cir", episode_steps=args.cir_steps
        )
    cp = _median([v["cartpole_steps_per_s"] for v in out["env_ids"].values()])
    out["cartpole_steps_per_s"] = cp
    for env_id, kw in ENV_KWARGS.items():
        if args.batch_sizes:
            print(f"timing {env_id} batched", file=sys.stderr)
            out["batch"][env_id] = batch_curve(env_id, args.batch_sizes, args.batch_env_steps, args.repeats, cp, **kw)
    out["steps_per_s"] = {k: v["steps_per_s"] for k, v in out["env_ids"].items()}
    out["ratio_to_cartpole"] = {k: v["ratio_to_cartpole"] for k, v in out["env_ids"].items()}
    out["batch_env_steps_per_s"] = {k: {r["num_envs"]: r["env_steps_per_s"] for r in rows} for k, rows in out["batch"].items()}
    if args.figure:
        figure(out, args.figure)
        out["figure"] = args.figure
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
