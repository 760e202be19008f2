"""Predictor speed on one core: throughput of each model head and training time on N rows.

Prints one JSON object on stdout (progress on stderr)::

    python benchmarks/bench_predict.py            # 100,000 simulated DW1000 rows
    python benchmarks/bench_predict.py --quick    # 5,000 rows, short torch training (smoke run)
    python benchmarks/bench_predict.py --device cuda   # torch training on a GPU (prediction stays on CPU)

What is measured:

* ``data``: N rows simulated (:func:`uwbml.sim.simulator.simulate_links`, CIRs
  stored, a LOS / drywall / concrete / human / metal mixture, 1-10 m, 20 sessions)
  and turned into the two inputs -- ``extended_features`` (a feature vector) and
  ``naive_window`` (P3's 40-sample TOA window) -- in chunks, so the CIRs never all
  sit in memory; ``representation_rows_per_s`` is that step's throughput.
* ``models``: for ``rf``, ``gbt``, ``mlp`` (feature vectors) and ``cnn`` (CIR
  windows), the range-error regressor of :func:`uwbml.models.make_estimator`
  trained on all N rows (``train_s``) and its prediction throughput
  (``predict_rows_per_s``, best of ``--repeats``) on N rows through
  :meth:`Predictor.predict_matrix` -- the estimator head of a Predictor on a
  precomputed representation, which is what the issue's targets refer to
  (trees >= 50,000 feature vectors/s, CNN >= 10,000 windows/s); and
  ``onnxruntime_rows_per_s``, the same head exported to ONNX (one thread).
* per model, ``end_to_end_rows_per_s``: :meth:`Predictor.correct` on the first chunk's
  data-contract rows with CIRs (row checks + representation + the head + the correction
  policy and output columns), and ``head_rows_per_s``: the head alone on the same rows'
  representation, timed in the same run (best of ``--repeats``; ``*_cpu_rows_per_s``: the
  same from process CPU time, which a shared machine disturbs less), and their ratio
  ``end_to_end_over_head``.  ``end_to_end`` keeps the rf figure under its old key.
* ``cir_read``: what reading the CIR arrays alone costs on this machine, in rows/s of the
  same rows: stacking the stored per-row buffers (``np.concatenate``, what ``correct``
  does once), one pass over the stacked float32 ``cir_re`` + ``cir_im``
  (``read_rows_per_s``, the memory read rate of the CIR data, ``bytes_per_row``), and
  ``np.abs`` of the complex samples in float64 (the first step of every CIR feature):
  the bound on any end-to-end rate that reads the CIRs.

Everything runs on one thread (``torch.set_num_threads(1)``, ``n_jobs=1``,
``threadpoolctl`` limit 1 for the OpenMP pool of HistGradientBoosting); the torch
models use their default early stopping with ``max_epochs`` capped by
``--max-epochs``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np
import pandas as pd


def log(msg: str) -> None:
    print(f"[bench_predict] {msg}", file=sys.stderr, flush=True)


def simulate_chunk(n: int, seed: int, device: str = "dw1000", n_sessions: int = 20) -> pd.DataFrame:
    from uwbml.sim.testing import line_frame

    return line_frame(device, n, seed, conditions=("los", "los", "drywall", "concrete", "human", "metal"),
                      n_sessions=n_sessions, random_sessions=True)


def build_data(n: int, chunk: int, seed: int):
    from uwbml.features.representation import make_representation
    from uwbml.io import range_error_m

    vec, win = make_representation("extended_features"), make_representation("naive_window")
    t0 = time.perf_counter()
    first = simulate_chunk(min(chunk, n), seed)
    t_first = time.perf_counter() - t0
    win.fit(first)  # per-device min-max from the first chunk (as a training frame would)
    Xv, Xw, y = [], [], []
    t_sim, t_rep = t_first, 0.0
    sample = None
    done = 0
    k = 0
    while done < n:
        m = min(chunk, n - done)
        t0 = time.perf_counter()
        df = first if k == 0 else simulate_chunk(m, seed + k)
        t_sim += time.perf_counter() - t0
        t0 = time.perf_counter()
        Xv.append(vec.transform(df))
        Xw.append(win.transform(df))
        t_rep += time.perf_counter() - t0
        y.append(range_error_m(df))
        if sample is None:
            sample = df
        done += len(df)
        k += 1
        log(f"data {done}/{n} rows")
    return vec, win, np.concatenate(Xv), np.concatenate(Xw), np.concatenate(y), sample, t_sim, t_rep


def throughput(fn, X: np.ndarray, repeats: int) -> float:
    return timed(fn, X, repeats)[0]


def timed(fn, X, repeats: int) -> tuple[float, float]:
    """Rows/s of ``fn(X)``, best of ``repeats``: wall clock and process CPU time."""
    best, best_cpu = np.inf, np.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn(X)
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return len(X) / best, len(X) / max(best_cpu, 1e-9)


def cir_read(sample: pd.DataFrame, repeats: int) -> dict:
    """Rows/s of reading the CIRs alone: stacking the row buffers, one pass, the complex magnitude."""
    re_rows, im_rows = sample["cir_re"].to_numpy(), sample["cir_im"].to_numpy()

    def stack(_):
        return np.concatenate(re_rows), np.concatenate(im_rows)

    re, im = (a.reshape(len(sample), -1) for a in stack(None))

    def read(_):
        return re.sum(axis=1), im.sum(axis=1)

    def magnitude(_):
        for lo in range(0, len(re), 256):  # in cache-sized chunks, as the features do
            c = np.empty((len(re[lo : lo + 256]), re.shape[1]), dtype=np.complex128)
            c.real, c.imag = re[lo : lo + 256], im[lo : lo + 256]
            np.abs(c)

    return {
        "rows": int(len(sample)),
        "bytes_per_row": int(re.shape[1] * (re.itemsize + im.itemsize)),
        "stack_rows_per_s": round(timed(stack, re, repeats)[0]),
        "read_rows_per_s": round(timed(read, re, repeats)[0]),
        "complex_abs_rows_per_s": round(timed(magnitude, re, repeats)[0]),
    }


def onnx_runner(est, n_features: int):
    """One-thread onnxruntime session of the exported head (what ``uwbml export --onnx`` writes)."""
    import tempfile

    import onnxruntime as ort

    from uwbml.models.export import write_onnx

    with tempfile.TemporaryDirectory() as tmp:
        path = f"{tmp}/regressor.onnx"
        write_onnx(est, "regressor", n_features, path)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        sess = ort.InferenceSession(path, sess_options=opts, providers=["CPUExecutionProvider"])
    return lambda X: sess.run(None, {"input": X})[0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="5,000 rows, max 5 epochs")
    ap.add_argument(
        "--n", type=int, default=None, help="training rows (default 100,000; --quick 5,000)"
    )
    ap.add_argument("--chunk", type=int, default=10_000, help="rows simulated at a time")
    ap.add_argument(
        "--max-epochs", type=int, default=None, help="cap on torch epochs (default 60; --quick 5)"
    )
    ap.add_argument("--repeats", type=int, default=3, help="prediction timings (best kept)")
    ap.add_argument("--models", default="rf,gbt,mlp,cnn")
    ap.add_argument("--device", default="cpu", help="torch training device (cpu, cuda, auto)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--no-onnx", dest="onnx", action="store_false", help="skip the onnxruntime timings"
    )
    ap.add_argument(
        "--rf-params",
        default="{}",
        help="JSON overrides of the rf defaults, e.g. '{\"max_depth\": 20}'",
    )
    args = ap.parse_args(argv)

    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    # HistGradientBoosting and BLAS use OpenMP / BLAS thread pools, not n_jobs: cap them too
    threadpool_limits(limits=1)
    os.environ["OMP_NUM_THREADS"] = "1"
    from uwbml.models import Predictor, make_estimator

    n = args.n or (5_000 if args.quick else 100_000)
    max_epochs = args.max_epochs or (5 if args.quick else 60)
    t0 = time.perf_counter()
    vec, win, Xv, Xw, y, sample, t_sim, t_rep = build_data(n, args.chunk, args.seed)
    out: dict = {
        "n_rows": int(n),
        "quick": bool(args.quick),
        "threads": {"torch": torch.get_num_threads(), "sklearn_n_jobs": 1, "openmp_blas": 1},
        "data": {
            "simulate_s": round(t_sim, 2),
            "representation_s": round(t_rep, 2),
            "representation_rows_per_s": round(n / t_rep),
            "n_features": int(Xv.shape[1]),
            "window_length": int(Xw.shape[1]),
        },
        "models": {},
    }
    predictors = {}
    for name in args.models.split(","):
        rep, X = (win, Xw) if name == "cnn" else (vec, Xv)
        params = {"max_epochs": max_epochs, "device": args.device} if name in ("mlp", "cnn") else {}
        if name == "rf":
            params = json.loads(args.rf_params)
        est = make_estimator(name, "regress", seed=args.seed, **params)
        log(f"training {name} on {len(X)} x {X.shape[1]}")
        t_fit = time.perf_counter()
        est.fit(X, y)
        train_s = time.perf_counter() - t_fit
        if hasattr(est, "module_"):
            est.module_.to("cpu")
            est._inference = None
        p = Predictor(rep, regressor=est, devices=("dw1000",))
        predictors[name] = p
        rps = throughput(p.predict_matrix, X, args.repeats)
        entry = {
            "input": rep.name,
            "train_s": round(train_s, 2),
            "predict_rows_per_s": round(rps),
            "estimator": type(est).__name__,
            "params": params,
        }
        if args.onnx:
            entry["onnxruntime_rows_per_s"] = round(
                throughput(onnx_runner(est, X.shape[1]), X, args.repeats)
            )
        if hasattr(est, "n_epochs_"):
            entry["epochs"] = int(est.n_epochs_)
            entry["stopped_early"] = bool(est.stopped_early_)
        target = 10_000 if name == "cnn" else (50_000 if name in ("rf", "gbt") else None)
        if target:
            entry["target_rows_per_s"] = target
            entry["meets_target"] = bool(rps >= target)
        # end to end on data-contract rows against the head on the same rows, in the same run
        Xs = rep.transform(sample)
        head, head_cpu = timed(p.predict_matrix, Xs, args.repeats)
        e2e, e2e_cpu = timed(p.correct, sample, args.repeats)
        entry.update({
            "end_to_end_rows": int(len(sample)),
            "head_rows_per_s": round(head),
            "end_to_end_rows_per_s": round(e2e),
            "end_to_end_over_head": round(e2e / head, 4),
            "head_cpu_rows_per_s": round(head_cpu),
            "end_to_end_cpu_rows_per_s": round(e2e_cpu),
        })
        out["models"][name] = entry
        log(f"{name}: {entry}")
    if "rf" in predictors:
        out["end_to_end"] = {
            "model": "rf",
            "representation": vec.name,
            "rows": int(len(sample)),
            "correct_rows_per_s": out["models"]["rf"]["end_to_end_rows_per_s"],
        }
    out["cir_read"] = cir_read(sample, args.repeats)
    out["load_average"] = [round(x, 2) for x in os.getloadavg()]
    out["total_s"] = round(time.perf_counter() - t0, 1)
    out["platform"] = {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "torch": torch.__version__,
        "torch_train_device": args.device,
    }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
