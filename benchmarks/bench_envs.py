"""Environment throughput: steps per second of every registered uwbml environment.

Prints one JSON object on stdout (progress on stderr)::

    python benchmarks/bench_envs.py                 # 20,000 steps per env id
    python benchmarks/bench_envs.py --steps 5000 --cir-steps 20

Runs in one process on one core (``OMP/MKL/OPENBLAS_NUM_THREADS=1`` before numpy
is imported).  Each env id is stepped with pre-drawn random actions (so the
policy costs nothing), resets included (every ``episode_steps`` steps), after a
warm-up episode that is not timed.  ``uwbml/AnchorSelection-v0`` runs with
N = 12 anchors in the empirical measurement mode (the issue's target is
>= 2,000 steps/s), also with the range errors correlated along the path
(``anchor_selection_correlated_errors``: the draw happens at reset); its CIR mode is
timed separately on ``--cir-steps`` steps.
``uwbml/TdoaScheduling-v0`` is timed when its module exists, otherwise it is
listed under ``skipped`` with the reason.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import uwbml.envs  # noqa: E402,F401  (registers the ids)

TARGET_STEPS_PER_S = 2000.0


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


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--cir-steps", type=int, default=20, help="steps of the CIR-mode run (0: skip)")
    args = ap.parse_args(argv)
    out: dict = {"python": platform.python_version(), "numpy": np.__version__, "env_ids": {}, "skipped": {}}
    print("timing uwbml/AnchorSelection-v0 (empirical, N=12)", file=sys.stderr)
    res = time_env("uwbml/AnchorSelection-v0", args.steps, n_anchors=12, mode="empirical")
    res["target_steps_per_s"] = TARGET_STEPS_PER_S
    res["meets_target"] = res["steps_per_s"] >= TARGET_STEPS_PER_S
    out["env_ids"]["uwbml/AnchorSelection-v0"] = res
    print("timing uwbml/AnchorSelection-v0 (empirical, N=12, errors correlated along the path)", file=sys.stderr)
    out["anchor_selection_correlated_errors"] = time_env(
        "uwbml/AnchorSelection-v0", args.steps, n_anchors=12, mode="empirical",
        error_correlation_m=3.68, error_white_share=0.27,  # configs/fitted/error_correlation.yaml
    )
    if args.cir_steps > 0:
        print("timing uwbml/AnchorSelection-v0 (cir, N=12)", file=sys.stderr)
        out["anchor_selection_cir_mode"] = time_env(
            "uwbml/AnchorSelection-v0", args.cir_steps, n_anchors=12, mode="cir", episode_steps=args.cir_steps
        )
    if importlib.util.find_spec("uwbml.envs.tdoa_scheduling") is not None:
        print("timing uwbml/TdoaScheduling-v0", file=sys.stderr)
        out["env_ids"]["uwbml/TdoaScheduling-v0"] = time_env("uwbml/TdoaScheduling-v0", args.steps)
    else:
        out["skipped"]["uwbml/TdoaScheduling-v0"] = "uwbml/envs/tdoa_scheduling.py does not exist yet"
    out["steps_per_s"] = {k: v["steps_per_s"] for k, v in out["env_ids"].items()}
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
