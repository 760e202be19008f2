"""ONNX export of a model directory's estimator heads, with an onnxruntime parity check.

``uwbml export MODEL_DIR --onnx`` writes ``MODEL_DIR/onnx/classifier.onnx`` and/or
``regressor.onnx`` and ``MODEL_DIR/onnx/export.json``.  Each ONNX graph maps the
representation's float32 matrix ``input`` of shape ``(n, n_features)`` to

* classifier: ``nlos_prob`` of shape ``(n, 1)`` (probability of NLOS),
* regressor: ``error_m`` of shape ``(n, 1)`` (range error in metres; correct
  with ``measured_distance_m - error_m``).

``export.json`` also carries the out-of-distribution guard's state and the constant-offset
fallback (:mod:`uwbml.models.ood`), so a device can refuse to extrapolate the same way, and
the correction policy (:mod:`uwbml.models.policy`) that ``Predictor.correct`` applies to the
regressor's ``error_m`` by default.

The representation itself (TOA window or features from the CIR) stays in Python:
compute it with ``Predictor.load(MODEL_DIR).features(df)`` (or re-implement the
documented :mod:`uwbml.features.representation` on the device); ``export.json``
lists the representation name, its state and the feature order.

Trees go through skl2onnx (zipmap off, probabilities only); torch estimators
through ``torch.onnx.export`` of their ``onnx_module()`` (scalers included).
The parity check feeds 1,000 rows to both the Python estimator and onnxruntime
and requires ``max |difference| < 1e-4``.  Rows are the given data's
representation when a frame is passed, else draws from the training
``feature_stats`` (uniform between each input's min and max).
"""

from __future__ import annotations

import contextlib
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidValueError, UwbmlError
from .persistence import file_sha256
from .predictor import HEADS, Predictor, positive_column

__all__ = [
    "PARITY_ATOL",
    "ExportError",
    "export_onnx",
    "onnx_parity",
    "parity_inputs",
    "write_onnx",
]

#: required max absolute difference between the Python estimator and onnxruntime
PARITY_ATOL = 1e-4
OPSET = 17


class ExportError(UwbmlError, RuntimeError):
    """Export failed or the exported graph disagrees with the Python model."""


def _is_torch(est: Any) -> bool:
    return hasattr(est, "onnx_module")


@contextlib.contextmanager
def _int_missing_flags():
    """skl2onnx <= 1.20 passes HistGradientBoosting's leaf ``missing`` flag as a Python bool,
    which onnx >= 1.18 refuses in an INTS attribute; cast it to int for the conversion only."""
    from skl2onnx.common import tree_ensemble

    original = tree_ensemble.add_node

    def add_node(*args, **kwargs):
        if "nodes_missing_value_tracks_true" in kwargs:
            kwargs["nodes_missing_value_tracks_true"] = int(
                kwargs["nodes_missing_value_tracks_true"]
            )
        return original(*args, **kwargs)

    tree_ensemble.add_node = add_node
    try:
        yield
    finally:
        tree_ensemble.add_node = original


def _sklearn_to_onnx(est: Any, n_features: int, head: str):
    from skl2onnx import convert_sklearn
    from skl2onnx.common.data_types import FloatTensorType

    options = {id(est): {"zipmap": False}} if head == "classifier" else None
    initial = [("input", FloatTensorType([None, n_features]))]
    with _int_missing_flags():
        model = convert_sklearn(
            est, initial_types=initial, options=options, target_opset={"": OPSET, "ai.onnx.ml": 3}
        )
    if head != "classifier":
        return model
    # keep one output: the NLOS column of the probabilities, as (n, 1)
    import onnx
    from onnx import TensorProto, helper

    graph = model.graph
    prob_name = [o.name for o in graph.output if o.name != "label"][0]
    col = positive_column(est)
    idx = helper.make_tensor("nlos_col_idx", TensorProto.INT64, [1], [col])
    graph.initializer.append(idx)
    graph.node.append(
        helper.make_node("Gather", [prob_name, "nlos_col_idx"], ["nlos_prob"], axis=1)
    )
    del graph.output[:]
    graph.output.append(helper.make_tensor_value_info("nlos_prob", TensorProto.FLOAT, [None, 1]))
    onnx.checker.check_model(model)
    return model


def _torch_to_onnx(est: Any, n_features: int, head: str, path: Path) -> None:
    import torch

    module = est.onnx_module().eval()
    dummy = torch.zeros(2, n_features, dtype=torch.float32)
    out = "nlos_prob" if head == "classifier" else "error_m"
    with warnings.catch_warnings():
        # torch 2.x warns that the TorchScript exporter (dynamo=False) is deprecated;
        # it is the exporter that needs no onnxscript and gives a static opset graph
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", FutureWarning)
        torch.onnx.export(
            module,
            (dummy,),
            str(path),
            input_names=["input"],
            output_names=[out],
            dynamic_axes={"input": {0: "n"}, out: {0: "n"}},
            opset_version=OPSET,
            dynamo=False,
        )


def _rename_output(model, new: str) -> None:
    old = model.graph.output[0].name
    if old == new:
        return
    for node in model.graph.node:
        node.output[:] = [new if o == old else o for o in node.output]
    model.graph.output[0].name = new


def write_onnx(est: Any, head: str, n_features: int, path: str | Path) -> str:
    """Write one estimator head as an ONNX graph ``input (n, n_features) -> output (n, 1)``.

    Parameters
    ----------
    est : fitted estimator
        A tree ensemble (skl2onnx) or a uwbml torch estimator (``onnx_module``).
    head : "classifier" or "regressor"
        Classifiers output the NLOS probability ``nlos_prob``; regressors ``error_m``.
    n_features : int
    path : path

    Returns
    -------
    str
        The output name.
    """
    if head not in HEADS:
        raise InvalidValueError(f"head must be one of {HEADS}, got {head!r}")
    path = Path(path)
    output = "nlos_prob" if head == "classifier" else "error_m"
    if _is_torch(est):
        _torch_to_onnx(est, n_features, head, path)
    else:
        model = _sklearn_to_onnx(est, n_features, head)
        if head == "regressor":
            _rename_output(model, output)
        path.write_bytes(model.SerializeToString())
    return output


def parity_inputs(
    predictor: Predictor, n_rows: int = 1000, *, frame=None, rng: int | None = 0
) -> np.ndarray:
    """``n_rows`` float32 rows for the parity check (see the module docstring)."""
    if frame is not None:
        X, status = predictor.features(frame)
        X = X[status == "ok"]
        if len(X) == 0:
            raise ExportError("parity data: no row of the given frame has a usable representation")
        idx = np.resize(np.arange(len(X)), n_rows)
        return np.ascontiguousarray(X[idx], dtype=np.float32)
    stats = predictor.metadata.get("feature_stats")
    if not stats:
        raise ExportError(
            "the model has no feature_stats in metadata.json; pass data for the parity check"
        )
    lo, hi = np.asarray(stats["min"], float), np.asarray(stats["max"], float)
    g = np.random.default_rng(rng)
    return g.uniform(lo, hi, size=(n_rows, lo.size)).astype(np.float32)


def onnx_parity(est: Any, head: str, onnx_path: Path, X: np.ndarray) -> float:
    """Max absolute difference between ``est`` and onnxruntime on ``X``."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(
        str(onnx_path), sess_options=opts, providers=["CPUExecutionProvider"]
    )
    got = sess.run(None, {"input": X})[0].reshape(len(X))
    if head == "classifier":
        want = est.predict_proba(X)[:, positive_column(est)]
    else:
        want = np.asarray(est.predict(X)).reshape(len(X))
    return float(np.max(np.abs(got.astype(np.float64) - want.astype(np.float64))))


def export_onnx(
    model_dir: str | Path,
    *,
    out_dir: str | Path | None = None,
    n_rows: int = 1000,
    frame=None,
    atol: float = PARITY_ATOL,
    rng: int | None = 0,
) -> dict[str, Any]:
    """Export every head of a model directory to ONNX and check parity.

    Parameters
    ----------
    model_dir : path
        A directory written by :meth:`Predictor.save` / ``uwbml train``.
    out_dir : path, optional
        Default ``MODEL_DIR/onnx``.
    n_rows : int
        Parity rows (default 1,000).
    frame : DataFrame, optional
        Data whose representation feeds the parity check (default: draws from
        the training feature ranges).
    atol : float
        Largest accepted absolute difference.

    Returns
    -------
    dict
        The content of ``export.json``: per head the file, its SHA-256, the
        output name and ``max_abs_diff``.

    Raises
    ------
    ExportError
        A head disagrees with onnxruntime by ``atol`` or more.
    MissingExtraError
        onnx, onnxruntime or skl2onnx not installed (the ``[export]`` extra).
    """
    from ..extras import require

    for mod in ("onnx", "onnxruntime", "skl2onnx"):
        require(mod, "ONNX export")
    import onnx

    p = Predictor.load(model_dir)
    out = Path(out_dir) if out_dir is not None else Path(model_dir) / "onnx"
    out.mkdir(parents=True, exist_ok=True)
    X = parity_inputs(p, n_rows, frame=frame, rng=rng)
    d = X.shape[1]
    heads: dict[str, Any] = {}
    for head in HEADS:
        est = getattr(p, head)
        if est is None:
            continue
        path = out / f"{head}.onnx"
        output = write_onnx(est, head, d, path)
        model = onnx.load(str(path))
        meta = {
            "uwbml_head": head,
            "uwbml_representation": p.representation.name,
            "uwbml_features": json.dumps(p.feature_names),
            "uwbml_output": output,
        }
        for k, v in meta.items():
            model.metadata_props.add(key=k, value=v)
        onnx.save(model, str(path))
        diff = onnx_parity(est, head, path, X)
        heads[head] = {
            "file": path.name,
            "sha256": file_sha256(path),
            "input": "input",
            "output": output,
            "estimator": type(est).__name__,
            "max_abs_diff": diff,
            "parity_rows": int(len(X)),
            "parity_ok": bool(diff < atol),
        }
    report = {
        "model_dir": str(model_dir),
        "representation": {
            "name": p.representation.name,
            "state": p.representation.get_state(),
            "note": "computed in Python (uwbml.features.representation), not part of the ONNX graphs",
        },
        "features": p.feature_names,
        "input_shape": [None, d],
        "parity_atol": atol,
        "parity_data": "frame"
        if frame is not None
        else "uniform draws within the training feature ranges",
        "heads": heads,
        # what Predictor.correct does around the heads, for a device implementation: the guard
        # (uwbml.models.ood: per-feature range + Mahalanobis score, state as JSON) and the
        # constant-offset fallback for rows it flags
        "ood_guard": p.metadata.get("ood_guard"),
        "fallback": {"constant_offset_m": p.fallback_offset_m,
                     "rule": "rows the guard flags get error_m = constant_offset_m and no NLOS probability"},
        # the default correction applied to error_m (uwbml.models.policy.apply_policy):
        # e = offset_m + alpha (error_m - offset_m), or los_offset_m where nlos_prob < tau
        "correction_policy": {k: v for k, v in (p.metadata.get("correction_policy") or {}).items()
                              if k != "candidates"} or None,
    }
    (out / "export.json").write_text(json.dumps(report, indent=2) + "\n")
    bad = {h: v["max_abs_diff"] for h, v in heads.items() if not v["parity_ok"]}
    if bad:
        raise ExportError(
            f"{out}: ONNX disagrees with the Python model: max abs diff {bad} (limit {atol:g})"
        )
    return report
