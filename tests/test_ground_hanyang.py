"""The ground-roughness effect fitted to the Hanyang 2025 LOS ranges (issue 19 item 2)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from conftest import require_data

from uwbml.errors import DataValidationError
from uwbml.experiments.ground_hanyang import Config, cell_stats, fit_loss, run


def test_cell_stats_counts_lost_and_outlying_ranges():
    # 10 ranges tried in one cell, 8 present: 2 lost, and one of the 8 is 1 m off its cell's median
    e = np.r_[np.zeros(7), 1.0]
    frame = pd.DataFrame({"measured_distance_m": 5.0 + e, "true_distance_m": 5.0, "tag_x_m": 5.0, "tag_y_m": 0.0,
                          "anchor_x_m": 0.0, "anchor_y_m": 0.0, "anchor_z_m": 1.0})
    st = cell_stats(frame, expected=10).iloc[0]
    assert st["n"] == 8 and st["lost_share"] == pytest.approx(0.2)
    assert st["outlier_share"] == pytest.approx(1 / 8) and st["failed_share"] == pytest.approx(0.3)
    assert cell_stats(frame).iloc[0]["failed_share"] == pytest.approx(1 / 8)  # tries unknown: none lost
    with pytest.raises(DataValidationError, match="no \\(height, distance\\) cell in common"):
        fit_loss(cell_stats(frame), cell_stats(frame.assign(anchor_z_m=2.0)))


def test_fit_on_four_heights_removes_the_ground_nulls_at_the_six_held_out(tmp_path):
    require_data("hanyang2025", what="Hanyang 2025 dataset")
    rep = run(Config(), tmp_path, quick=True).data
    # the smooth ground loses or throws > 0.5 m off 5-9 % of the ranges (measured: 0.01-0.02 %); the
    # fitted roughness must bring the held-out heights (never fitted) under a quarter of that
    # (quick run measured: held-out 8.5 % -> 1.2 %; the rest is the link budget at 54-60 m)
    grid = {g["roughness_m"]: g["fit_loss"] for g in rep["grid"]}
    assert rep["fitted_roughness_m"] > 0 and grid[rep["fitted_roughness_m"]] < grid[0.0] / 4
    s = {x["part"]: x for x in rep["summary"]}
    assert set(s["held_out"]["heights_m"]).isdisjoint(rep["fit_heights_m"])
    ho = s["held_out"]
    assert ho["failed_share_before"] > 0.04 and ho["failed_share_after"] < ho["failed_share_before"] / 4
    assert ho["cells_failing_over_10pct_after"] < ho["cells_failing_over_10pct_before"] / 2
    assert ho["failed_share_meas"] < 0.005
    # never fitted: the median error per distance (the level bias, -0.07 to +0.3 m over 2-60 m) follows
    # the measured one within a few cm after one constant offset (full run: 3.4 cm, correlation 0.91)
    assert ho["median_residual_m"] < 0.06 and ho["median_corr"] > 0.8
