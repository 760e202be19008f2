"""Derived quantities against hand-computed geometry."""

from __future__ import annotations

import numpy as np
import pandas as pd

from uwbml.io import derived_columns, range_error_m


def _frame():
    return pd.DataFrame(
        {
            "anchor_x_m": [0.0, 0.0, 1.0],
            "anchor_y_m": [0.0, 0.0, 1.0],
            "anchor_z_m": [1.0, 2.0, None],
            "tag_x_m": [3.0, 0.0, 1.0],
            "tag_y_m": [4.0, 2.0, 4.0],
            "tag_z_m": [1.0, 0.0, 1.5],
            "true_distance_m": [None, None, 7.0],
            "measured_distance_m": [5.1, 2.9, 7.2],
            "rx_power_dbm": [-80.0, -85.0, None],
            "fp_power_dbm": [-82.5, -97.0, -90.0],
        }
    )


def test_geometry_closed_forms():
    d = derived_columns(_frame())
    # row 0: 3-4-5 triangle in the plane; row 1: 2 m across and 2 m down
    np.testing.assert_allclose(d["horizontal_distance_m"][:2], [5.0, 2.0])
    np.testing.assert_allclose(d["true_distance_m"][:2], [5.0, np.sqrt(8.0)])
    np.testing.assert_allclose(d["height_diff_m"][:2], [0.0, -2.0])
    np.testing.assert_allclose(d["azimuth_deg"][:2], [np.degrees(np.arctan2(4, 3)), 90.0])
    np.testing.assert_allclose(d["elevation_deg"][:2], [0.0, -45.0])
    np.testing.assert_allclose(d["power_diff_db"][:2], [2.5, 12.0])


def test_unknowns_stay_unknown_and_given_truth_wins():
    d = derived_columns(_frame())
    assert np.isnan(d["height_diff_m"][2]) and np.isnan(d["elevation_deg"][2])
    assert np.isnan(d["power_diff_db"][2])
    assert d["true_distance_m"][2] == 7.0  # the stored truth, not the 2-D geometry
    np.testing.assert_allclose(range_error_m(_frame()), [0.1, 2.9 - np.sqrt(8.0), 0.2])
