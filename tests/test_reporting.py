"""The shared report primitives: uwbml.reporting (JSON, figures) and uwbml.metrics (issue 17)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from uwbml.errors import InvalidValueError
from uwbml.metrics import STATISTICS, error_stats
from uwbml.reporting import jsonable, subplots, write_json


def test_jsonable_makes_strict_json():
    obj = {1: np.float32(0.25), "a": (np.int64(3), np.nan, np.inf), "b": np.array([[1.5, np.nan]]), "c": np.bool_(False),
           "d": {np.str_("k"): {2.0}}, "e": None, "f": "text"}
    out = jsonable(obj)
    assert out == {"1": 0.25, "a": [3, None, None], "b": [[1.5, None]], "c": False, "d": {"k": [2.0]}, "e": None, "f": "text"}
    json.dumps(out, allow_nan=False)  # raises on NaN: there is none left
    assert type(out["a"][0]) is int and type(out["c"]) is bool


def test_write_json_round_trips(tmp_path):
    path = write_json(tmp_path / "sub" / "r.json", {"x": np.float64(1.0), "y": [np.nan]})
    assert json.loads(path.read_text()) == {"x": 1.0, "y": [None]} and path.read_text().endswith("\n")


def test_subplots_leaves_the_backend_alone(tmp_path):
    matplotlib = pytest.importorskip("matplotlib")
    before = matplotlib.get_backend()
    fig, axes = subplots(1, 2, figsize=(4, 2))
    axes[0].plot([0, 1], [1, 0])
    fig.savefig(tmp_path / "f.png")
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"
    assert matplotlib.get_backend() == before and len(axes) == 2


def test_error_stats_are_the_numpy_numbers():
    e = np.random.default_rng(0).normal(0.1, 0.3, 1001)
    bad = np.r_[e, np.nan, np.inf]
    s = error_stats(bad, tuple(STATISTICS))
    assert list(s) == list(STATISTICS)
    q75, q25 = np.percentile(e, [75, 25])
    assert s["n"] == 1001 and s["failed"] == 2
    assert s["mean_m"] == e.mean() and s["std_m"] == e.std() and s["median_m"] == np.median(e)
    assert s["rmse_m"] == np.sqrt(np.mean(e**2)) and s["mean_abs_m"] == s["mae_m"] == np.abs(e).mean()
    assert s["iqr_m"] == q75 - q25 and s["p95_m"] == np.quantile(e, 0.95) and s["p95_abs_m"] == np.quantile(np.abs(e), 0.95)
    assert np.isnan(error_stats(bad, ("rmse_m",), finite_only=False)["rmse_m"])
    assert error_stats([], ("n", "rmse_m"))["n"] == 0 and np.isnan(error_stats([], ("rmse_m",))["rmse_m"])
    with pytest.raises(InvalidValueError, match="unknown error statistic"):
        error_stats(e, ("rms",))


def test_correction_stats_are_the_expressions_the_harness_and_the_training_used():
    """range_metrics (cross-platform) and the training's held-out metrics both come from
    correction_stats: each value equals the numpy expression the two copies computed."""
    from uwbml.evaluation.cross_platform import range_metrics
    from uwbml.metrics import correction_stats
    from uwbml.models.training import _regression_metrics

    rng = np.random.default_rng(3)
    e = rng.normal(0.2, 0.3, 500)
    h = e + rng.normal(0.0, 0.1, 500)
    r = e - h
    want = {"n": 500, "mu_init_m": np.mean(np.abs(e)), "mu_corr_m": np.mean(np.abs(r)), "std_init_m": np.std(e),
            "std_corr_m": np.std(r), "p95_init_m": np.percentile(np.abs(e), 95),
            "p95_corr_m": np.percentile(np.abs(r), 95), "rmse_init_m": np.sqrt(np.mean(e**2)),
            "rmse_corr_m": np.sqrt(np.mean(r**2)), "reduction": 1 - np.mean(np.abs(r)) / np.mean(np.abs(e)),
            "corr_over_init": np.mean(np.abs(r)) / np.mean(np.abs(e))}
    assert correction_stats(e, h) == want
    rm = range_metrics(e, h, offset_m=0.2)
    assert {k: rm[k] for k in rm if k in want} == {k: want[k] for k in rm if k in want}
    assert rm["mu_cal_m"] == np.mean(np.abs(e - 0.2))
    tm = _regression_metrics(e, h, offset_m=0.2, los=np.arange(500) < 100)
    assert {k: tm[k] for k in tm if k in want} == {k: want[k] for k in tm if k in want}
    assert tm["constant_offset"]["mu_corr_m"] == np.mean(np.abs(e - 0.2))
    assert np.isnan(correction_stats(np.zeros(3), np.zeros(3))["reduction"])  # no error to reduce
    with pytest.raises(ValueError, match="unknown correction statistic"):
        correction_stats(e, h, ("mu_m",))
