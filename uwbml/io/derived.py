"""Quantities derived from data-contract columns (computed, never stored twice).

DESIGN.md: range error, azimuth / elevation between the nodes, horizontal distance
and height difference are computed by helpers.  Everything is vectorised over the
rows; a value whose inputs are unknown (null) comes out as NaN, never invented.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["DERIVED_COLUMNS", "derived_columns", "range_error_m"]

#: names of the columns :func:`derived_columns` returns
DERIVED_COLUMNS = (
    "true_distance_m",
    "range_error_m",
    "horizontal_distance_m",
    "height_diff_m",
    "azimuth_deg",
    "elevation_deg",
    "power_diff_db",
)


def _col(df: pd.DataFrame, name: str) -> np.ndarray:
    if name not in df.columns:
        return np.full(len(df), np.nan)
    return pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=float)


def range_error_m(df: pd.DataFrame) -> np.ndarray:
    """``measured - true`` distance (m); NaN where the truth is unknown.

    The true distance is the ``true_distance_m`` column where present, otherwise the
    anchor-tag distance from the positions (2-D when either height is unknown).
    """
    return df["measured_distance_m"].to_numpy(dtype=float) - derived_columns(df)["true_distance_m"].to_numpy()


def derived_columns(df: pd.DataFrame) -> pd.DataFrame:
    """The :data:`DERIVED_COLUMNS` for every row of a data-contract frame.

    Geometry is from the anchor to the tag: azimuth in degrees counter-clockwise from
    +x in the x-y plane, elevation in degrees above the horizontal (positive when the
    tag is higher), height difference ``tag_z - anchor_z``.  ``power_diff_db`` is
    ``rx_power_dbm - fp_power_dbm`` (DW1000 UM 4.7: < 6 dB suggests LOS, > 10 dB NLOS).

    Returns
    -------
    pandas.DataFrame indexed like ``df``.
    """
    ax, ay, az = _col(df, "anchor_x_m"), _col(df, "anchor_y_m"), _col(df, "anchor_z_m")
    tx, ty, tz = _col(df, "tag_x_m"), _col(df, "tag_y_m"), _col(df, "tag_z_m")
    dx, dy, dz = tx - ax, ty - ay, tz - az
    horiz = np.hypot(dx, dy)
    geo = np.where(np.isfinite(dz), np.sqrt(horiz**2 + np.nan_to_num(dz) ** 2), horiz)
    true = _col(df, "true_distance_m")
    true = np.where(np.isfinite(true), true, geo)
    with np.errstate(invalid="ignore"):
        out = {
            "true_distance_m": true,
            "range_error_m": df["measured_distance_m"].to_numpy(dtype=float) - true
            if "measured_distance_m" in df.columns
            else np.full(len(df), np.nan),
            "horizontal_distance_m": horiz,
            "height_diff_m": dz,
            "azimuth_deg": np.degrees(np.arctan2(dy, dx)),
            "elevation_deg": np.degrees(np.arctan2(dz, horiz)),
            "power_diff_db": _col(df, "rx_power_dbm") - _col(df, "fp_power_dbm"),
        }
    return pd.DataFrame(out, index=df.index)
