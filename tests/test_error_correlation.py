"""Measuring the range-error decorrelation distance along a moving tag's path (uwbml.evaluation.error_correlation)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from uwbml.errors import DataValidationError
from uwbml.evaluation.error_correlation import (
    correlation_by_path_length,
    fit_exponential_nugget,
    measure_error_correlation,
)
from uwbml.sim.empirical import draw_correlated_range_errors


def _walk(d_m: float, w: float, *, n_t: int = 3000, n_links: int = 12, step_m: float = 0.1, seed: int = 0) -> pd.DataFrame:
    """A straight walk at ``step_m`` per 0.1 s; errors with the env's copula model (LOS marginal)."""
    rho = np.exp(-step_m / d_m)
    err = draw_correlated_range_errors(np.full((n_t, n_links), "los"), rho, rng=seed, white_share=w)
    t = np.arange(n_t) * 0.1
    rows = []
    for k in range(n_links):
        x = np.cumsum(np.full(n_t, step_m))
        true = 5.0 + np.zeros(n_t)
        rows.append(pd.DataFrame({"session": f"s{k % 2}", "anchor_id": f"A{k}", "time_s": t, "tag_x_m": x,
                                  "tag_y_m": 0.0, "true_distance_m": true, "measured_distance_m": true + err[:, k]}))
    return pd.concat(rows, ignore_index=True)


@pytest.mark.parametrize("d_m,w", [(2.0, 0.3), (5.0, 0.1)])
def test_fit_recovers_the_simulated_decorrelation(d_m, w):
    """Data drawn from the env's own model must give back D and w.  12 links x 3000 epochs:
    the binned correlations have sd ~0.02-0.04 (overlapping pairs of an AR(1)), so D within
    30 % and w within 0.08 (several sd of the estimates over seeds, checked at this seed)."""
    r = measure_error_correlation(_walk(d_m, w), max_lag_s=30.0)
    fit = r["pooled"]["fit"]
    assert abs(fit["decorrelation_m"] / d_m - 1) < 0.3, fit
    assert abs(fit["white_share"] - w) < 0.08, fit
    assert set(r["sessions"]) == {"s0", "s1"} and r["median_session"]["n_sessions"] == 2


def test_independent_errors_give_no_correlation():
    b = correlation_by_path_length(_walk(1e-6, 0.0), max_lag_s=20.0)
    c = np.asarray(b["correlation"], float)
    n = np.asarray(b["pairs"])
    ok = n > 1000
    assert ok.sum() >= 5 and np.all(np.abs(c[ok]) < 0.05)


def test_bad_input_is_named():
    df = _walk(2.0, 0.2, n_t=200, n_links=2).drop(columns=["tag_y_m"])
    with pytest.raises(DataValidationError, match="tag_y_m"):
        correlation_by_path_length(df)
    df = _walk(2.0, 0.2, n_t=200, n_links=2)
    df.loc[3, "measured_distance_m"] = np.nan
    df.loc[4, "measured_distance_m"] = 500.0
    b = correlation_by_path_length(df)
    assert b["n_dropped_nonfinite"] == 1 and b["n_dropped_outliers"] == 1
    short = correlation_by_path_length(df, min_link_rows=10_000)
    assert short["n_links"] == 0 and len(short["skipped_links"]) == 2
    with pytest.raises(ValueError, match="populated bins"):
        fit_exponential_nugget([0.5, 1.0], [0.5, 0.4], [10, 10])
    with pytest.raises(ValueError, match="increasing"):
        correlation_by_path_length(df, bins=[0.0, 1.0, 0.5])


# ---- the registered experiment (uwbml.experiments.measure_error_correlation) ----------------
def test_experiment_without_the_recordings_is_skipped(tmp_path):
    from uwbml.experiments import run_experiment

    rep = json.loads(run_experiment("measure_error_correlation", tmp_path / "o", config={"data_root": str(tmp_path)}).read_text())
    assert "Hanyang 2025 dynamic" in rep["skipped"] and not (tmp_path / "o" / "error_correlation.yaml").exists()


def test_experiment_on_the_recordings_leaves_the_committed_config(tmp_path):
    """The real run (~10 s): report, figure and the config in the report folder; configs/ untouched
    without --write-config, and the committed config is what this measurement gives."""
    from conftest import require_data

    from uwbml.experiments import run_experiment
    from uwbml.paths import config_dir

    require_data("hanyang2025", "Dynamic_measurements", what="hanyang2025 dynamic runs")
    committed = config_dir("fitted") / "error_correlation.yaml"
    before = committed.read_text()
    rep = json.loads(run_experiment("measure_error_correlation", tmp_path / "o", quick=True).read_text())
    assert rep["median_session"]["n_sessions"] >= 2 and rep["figures"] == ["figures/correlation.png"]
    assert (tmp_path / "o" / "figures" / "correlation.png").stat().st_size > 0
    assert committed.read_text() == before
    assert (tmp_path / "o" / "error_correlation.yaml").read_text() == before
