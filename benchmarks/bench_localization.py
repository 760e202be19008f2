"""Cost of P4's localisation work: all-subset residuals vs one masked localisation.

Prints one JSON object on stdout (progress on stderr)::

    python benchmarks/bench_localization.py
    python benchmarks/bench_localization.py --max-n 14 --epochs-large 2

Runs on one core: ``OMP/MKL/OPENBLAS_NUM_THREADS`` are set to 1 before numpy is
imported.

``p4_experiment``: the localisation work of P4's synthetic experiment for one
device (sec. IV): a 9 x 20 m area, N in {5, 6, 7, 8, 9} anchors on its perimeter
(odd N: one more in the centre; :func:`uwbml.evaluation.p4_data.p4_anchors`), the
P4 tag grid (:func:`~uwbml.evaluation.p4_data.p4_grid`, 0.33 m: 1620 locations, P4's
"about 1700"), Q in {0, 0.3, 0.5}: ranges with 10 cm Gaussian noise plus a 1 m bias on
``floor(Q N)`` random anchors per location, and every anchor subset of size >= 3
(2-D) solved by :func:`uwbml.localization.subset_residuals` (eqs. 6-8).

``scaling``: per-epoch latency, for N = 4 .. ``--max-n`` anchors on a circle, of
(a) the all-subset residual enumeration (2^N - 1 - N - C(N, 2) solves) and
(b) one localisation with a given anchor mask, the constant-cost stand-in for
classifier-based mitigation (the classifier drops the anchors it flags, then
one localisation runs), both as batched cost per epoch and, for (b), as the
latency of a call with a single epoch (numpy call overhead dominates).  (a) is timed on fewer epochs as N grows
(``--rows-budget`` rows at most) and reported per epoch.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from math import comb  # noqa: E402

import numpy as np  # noqa: E402

from uwbml.localization import localize, subset_residuals  # noqa: E402

AREA_M = (9.0, 20.0)
GRID_STEP_M = 0.2


def p4_anchor_layout(n_anchors: int) -> np.ndarray:
    """P4's layout: corners, the rest spread on the long sides, odd N one in the centre.

    Parameters
    ----------
    n_anchors : int
        5 to 9.

    Returns
    -------
    ndarray of shape (N, 2), metres.
    """
    w, h = AREA_M
    n_perim = n_anchors - (n_anchors % 2)
    per_side = (n_perim - 4) // 2  # extra anchors on each long side
    ys = [h * (k + 1) / (per_side + 1) for k in range(per_side)]
    pts = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)]
    pts += [(0.0, y) for y in ys] + [(w, y) for y in ys]
    if n_anchors % 2:
        pts.append((w / 2, h / 2))
    return np.array(pts)


def p4_grid() -> np.ndarray:
    """Tag locations 20 cm apart strictly inside the area, shape (M, 2)."""
    w, h = AREA_M
    gx, gy = np.mgrid[GRID_STEP_M : w - 1e-9 : GRID_STEP_M, GRID_STEP_M : h - 1e-9 : GRID_STEP_M]
    return np.column_stack([gx.ravel(), gy.ravel()])


def _ranges(anchors, tags, rng, nlos_fraction=0.3, sigma_m=0.1, bias_m=1.0):
    d = np.linalg.norm(tags[:, None, :] - anchors, axis=-1)
    d = d + rng.normal(0.0, sigma_m, d.shape)
    n_nlos = int(np.floor(anchors.shape[0] * nlos_fraction))
    order = np.argsort(rng.random(d.shape), axis=1)[:, :n_nlos]
    np.put_along_axis(d, order, np.take_along_axis(d, order, 1) + bias_m, axis=1)
    return d


def _peak_rss_mb() -> float:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024


def p4_experiment(rng, grid_step_m: float = 0.33) -> dict:
    """The issue's workload: 5 N x 3 Q x the P4 grid (``grid_step_m``: 0.33 m = 1620 locations,
    P4's "about 1700"), all subsets of size >= 3, one call per (N, Q)."""
    from uwbml.evaluation.p4_data import p4_anchors
    from uwbml.evaluation.p4_data import p4_grid as p4_tag_grid

    tags = p4_tag_grid(grid_step_m)
    out = {"n_locations": int(tags.shape[0]), "grid_step_m": grid_step_m, "qs": [0.0, 0.3, 0.5], "per_n": {}}
    total = 0.0
    for n in range(5, 10):
        anchors = p4_anchors(n)
        secs, solves, subsets = 0.0, 0, 0
        for q in (0.0, 0.3, 0.5):
            d = _ranges(anchors, tags, rng, nlos_fraction=q)
            t0 = time.perf_counter()
            res = subset_residuals(anchors, d)
            secs += time.perf_counter() - t0
            solves += int(res.status.size)
            subsets = int(res.subsets.shape[0])
        total += secs
        out["per_n"][str(n)] = {"subsets": subsets, "solves": solves, "seconds": round(secs, 3)}
        print(f"p4 N={n}: {subsets} subsets x 3 Q, {secs:.2f} s", file=sys.stderr)
    out["total_seconds"] = round(total, 3)
    return out


def _timeit(fn, repeat: int = 3) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def scaling(rng, max_n: int, n_epochs: int, rows_budget: int) -> list[dict]:
    rows = []
    for n in range(4, max_n + 1):
        ang = 2 * np.pi * np.arange(n) / n
        anchors = np.column_stack([10 * np.cos(ang), 10 * np.sin(ang)])
        tags = rng.uniform(-5, 5, (n_epochs, 2))
        d = _ranges(anchors, tags, rng)
        n_sub = sum(comb(n, k) for k in range(3, n + 1))
        e_sub = int(max(1, min(n_epochs, rows_budget // n_sub)))
        t_all = _timeit(lambda d=d, a=anchors, e=e_sub: subset_residuals(a, d[:e]), repeat=2)
        mask = np.ones(n, dtype=bool)
        mask[0] = False  # "the classifier flagged anchor 0"
        t_one = _timeit(lambda d=d, a=anchors, m=mask: localize(a, d, m))
        t_single = _timeit(lambda d=d, a=anchors, m=mask: localize(a, d[:1], m), repeat=20)
        rows.append(
            {
                "n_anchors": n,
                "subsets": n_sub,
                "all_subsets_epochs_timed": e_sub,
                "all_subsets_ms_per_epoch": round(1e3 * t_all / e_sub, 4),
                "one_masked_ms_per_epoch": round(1e3 * t_one / n_epochs, 5),
                "one_masked_single_call_ms": round(1e3 * t_single, 4),
            }
        )
        r = rows[-1]
        print(
            f"scaling N={n}: all {r['all_subsets_ms_per_epoch']} ms, "
            f"one {r['one_masked_ms_per_epoch']} ms per epoch",
            file=sys.stderr,
        )
    return rows


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-n", type=int, default=16)
    parser.add_argument("--epochs", type=int, default=2000, help="epochs for the masked solve")
    parser.add_argument("--rows-budget", type=int, default=300_000, help="subset rows per timing")
    parser.add_argument("--skip-p4", action="store_true")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    result = {
        "benchmark": "localization",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "threads": 1,
    }
    if not args.skip_p4:
        result["p4_experiment"] = p4_experiment(rng)
    result["scaling"] = scaling(rng, args.max_n, args.epochs, args.rows_budget)
    result["peak_rss_mb"] = round(_peak_rss_mb(), 1)
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
