"""P6 Table 6 on the TDOA scheduling environment: positioning error per baseline schedule.

Moved here from :mod:`uwbml.envs.tdoa_scheduling` (issue 17): the harness is an evaluation,
the environment only coordinates.
"""

from __future__ import annotations

import numpy as np

from ..envs.tdoa_scheduling import BASELINE_SCHEMES, TdoaSchedulingEnv, baseline_schedule
from ..localization.tdoa import tdoa_gauss_newton
from ..sim.tdoa_slots import simulate_tdoa_slots, slot_duration_s

__all__ = ["tdoa_schedule_table"]


def _run_schedule_batched(env: TdoaSchedulingEnv, inits, resps, seed: int) -> np.ndarray:
    """Errors (S,) of one episode of a fixed schedule, fully vectorised over slots."""
    env.reset(seed=seed)
    n_slots = len(inits)
    durations = slot_duration_s((resps >= 0).sum(axis=1))
    t_start = np.concatenate([[0.0], np.cumsum(durations)[:-1]])
    tags = np.stack([env._tag_position(t) for t in t_start])
    meas = simulate_tdoa_slots(
        env.anchors_m,
        tags,
        inits,
        resps,
        tag_clock_error=env._e_tag,
        anchor_clock_error=env._e_anchor,
        obstructed=env.obstructed,
        noise=env.noise,
        delta_m=env.delta_m,
        delta_spread_m=env.delta_spread_m,
        cfo_correction=env.cfo_correction,
        rng=env.np_random,
    )
    w, k = env.window_slots, resps.shape[1]
    # window rows: slots s-w+1 .. s (missing ones invalid)
    lag = np.arange(n_slots)[:, None] - np.arange(w)[None, :]  # (S, W)
    have = lag >= 0
    lag = np.maximum(lag, 0)
    ii = np.broadcast_to(inits[lag][..., None], (n_slots, w, k)).reshape(n_slots, -1)
    jj = np.where(resps >= 0, resps, 0)[lag].reshape(n_slots, -1)
    dd = np.nan_to_num(meas["tdoa_m"])[lag].reshape(n_slots, -1)
    vv = (meas["valid"][lag] & have[..., None]).reshape(n_slots, -1)
    x, ok, _ = tdoa_gauss_newton(env.anchors_m, ii, jj, dd, vv, env.anchors_m.mean(axis=0))
    # rows without a fix hold the previous one (forward fill), as env.step does
    idx = np.where(ok, np.arange(n_slots), -1)
    idx = np.maximum.accumulate(idx)
    fix = np.where((idx >= 0)[:, None], x[np.maximum(idx, 0)], env.anchors_m.mean(axis=0))
    return np.linalg.norm(fix - tags, axis=1)


def tdoa_schedule_table(
    n_anchors: int = 10,
    *,
    obstructed=(1,),
    fixed_initiator: int = 1,
    k: int | None = None,
    n_episodes: int = 10,
    slots_per_episode: int = 500,
    seed: int = 0,
    schemes=BASELINE_SCHEMES,
    **env_kwargs,
) -> dict[str, dict[str, float]]:
    """Mean, median and P95 3-D error of each P6 scheme (qualitative P6 Table 6).

    Every scheme sees the same episodes (same seeds: clocks, rail, noise stream).
    The FI schemes use ``fixed_initiator`` (P6: A1, the obstructed anchor).

    Returns
    -------
    dict scheme -> {"mean_err_m", "p50_err_m", "p95_err_m", "energy_mj_per_fix"}
    """
    env = TdoaSchedulingEnv(n_anchors=n_anchors, k=k, obstructed=obstructed, **env_kwargs)
    out = {}
    for scheme in schemes:
        sched = [
            baseline_schedule(scheme, s, env.n_anchors, env.k, initiator=fixed_initiator)
            for s in range(slots_per_episode)
        ]
        inits = np.array([a for a, _ in sched], dtype=np.intp)
        resps = np.stack([r for _, r in sched]).astype(np.intp)
        errs = np.concatenate(
            [_run_schedule_batched(env, inits, resps, seed + ep) for ep in range(n_episodes)]
        )
        energy = env.rx_power_w * float(slot_duration_s(env.k)) * 1e3
        out[scheme] = {
            "mean_err_m": float(errs.mean()),
            "p50_err_m": float(np.median(errs)),
            "p95_err_m": float(np.percentile(errs, 95)),
            "energy_mj_per_fix": energy,
        }
    return out
