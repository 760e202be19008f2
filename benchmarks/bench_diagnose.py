"""How long the closed loop takes on a large measured-like dataset (issue 13: 100k rows under 120 s).

A generated open-world dataset (:mod:`uwbml.diagnosis.open_world`: 8 anchors, 3 moving tags,
5 sessions at 10 Hz) with three undeclared effects at once (a per-anchor range scale, a bias in
one region of the room, a global linear drift) and 3 cm of white noise goes through
``uwbml.diagnosis.diagnose`` with its defaults.  The reference measured in the same run is a
plain scikit-learn model on the same rows: a ``HistGradientBoostingRegressor`` fitted to the
range error from the same covariates (distance, positions, time, received level, anchor), so
``ratio_to_reference`` compares machines.  Prints one JSON object.

Usage::

    python benchmarks/bench_diagnose.py [--rows 100000] [--max-steps 6] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time

import numpy as np


def dataset(rows: int, seed: int):
    from uwbml.diagnosis.open_world import Layout, geometry_frame

    gen = np.random.default_rng(seed)
    lx, ly = 20.0, 15.0
    anchors = np.array([[0.2, 0.2, 2.4], [10.0, 0.2, 2.6], [19.8, 0.2, 2.4], [19.8, 7.5, 2.2],
                        [19.8, 14.8, 2.5], [10.0, 14.8, 2.7], [0.2, 14.8, 2.4], [0.2, 7.5, 2.3]])
    n_tags, n_sessions = 3, 5
    n_samples = int(np.ceil(rows / (len(anchors) * n_tags * n_sessions)))
    df = geometry_frame(Layout((lx, ly), anchors, n_tags, n_sessions, True, 0.1, n_samples, 1.0), gen)
    df = df.iloc[:rows].reset_index(drop=True)
    a = df["anchor_id"].astype(str).to_numpy()
    k = dict(zip([f"A{i}" for i in range(8)], gen.normal(0, 0.004, 8), strict=True))
    d = df["true_distance_m"].to_numpy()
    t = df["time_s"].to_numpy(float)
    inside = ((df["tag_x_m"] - 6.0) / 3.0) ** 2 + ((df["tag_y_m"] - 9.0) / 2.0) ** 2 <= 1.0
    offset = np.array([k[x] for x in np.unique(a)])[np.unique(a, return_inverse=True)[1]] * d
    offset = offset + np.where(inside, 0.15, 0.0) + 0.06 * (t - t.min()) / np.ptp(t)
    df["measured_distance_m"] = d + offset + gen.normal(0, 0.03, len(df))
    return df


def reference_seconds(df) -> float:
    """Fit of a plain scikit-learn gradient-boosting model of the range error (same rows)."""
    import pandas as pd
    from sklearn.ensemble import HistGradientBoostingRegressor

    X = np.c_[df["true_distance_m"], df["tag_x_m"], df["tag_y_m"], df["time_s"], df["rx_power_dbm"],
              pd.factorize(df["anchor_id"])[0]]
    y = (df["measured_distance_m"] - df["true_distance_m"]).to_numpy()
    t0 = time.perf_counter()
    HistGradientBoostingRegressor(max_iter=200, early_stopping=False, random_state=0).fit(X, y)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=100_000)
    ap.add_argument("--max-steps", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    from uwbml.diagnosis import diagnose

    df = dataset(args.rows, args.seed)
    print(f"bench_diagnose: {len(df)} rows generated", file=sys.stderr)
    ref = reference_seconds(df)
    t0 = time.perf_counter()
    rep = diagnose(df, max_steps=args.max_steps, rng=args.seed)
    secs = time.perf_counter() - t0
    out = {
        "rows": int(len(df)),
        "seconds": round(secs, 2),
        "target_seconds_2_cores": 120.0,
        "reference": "HistGradientBoostingRegressor(max_iter=200, no early stopping) fit on the same rows",
        "reference_seconds": round(ref, 2),
        "ratio_to_reference": round(secs / ref, 2),
        "cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "steps": [f"{s['effect']} ({s['explained']})" for s in rep["steps"]],
        "baseline_rmse_m": rep["baseline"]["rmse_m"],
        "final_rmse_m": rep["final"]["rmse_m"],
        "noise_floor_m": rep["noise_floor_m"],
        "injected_noise_m": 0.03,
        "verdict": rep["verdict"],
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
