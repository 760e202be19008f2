"""Property tests over the data contract and the CSV map (issue 16).

* random valid frames round-trip through parquet and through a CSV map bit-exact;
* random corruptions of a valid frame are refused with a message naming the column and the
  row (the first bad one), never passed through;
* random byte flips in a written parquet file give an error, or (a flip in bytes no reader
  uses) the original table, never a changed table.

Hypothesis draws the cases with a fixed seed (``derandomize``), so CI runs the same examples
every time; ``max_examples`` keeps the file under about 30 s on the 2-core machine.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from uwbml.errors import DataValidationError, SchemaError, UwbmlError  # noqa: E402
from uwbml.io import read_parquet, validated_table, write_parquet  # noqa: E402
from uwbml.io.importers import read_csv_mapped  # noqa: E402
from uwbml.io.testing import make_frame  # noqa: E402

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
DROPPABLE = ["tag_id", "tag_x_m", "tag_y_m", "tag_z_m", "true_distance_m", "los", "condition", "rx_power_dbm",
             "fp_power_dbm", "noise_std", "diag", "cir_re", "cir_im", "cir_period_ns", "fp_index"]
TEXT = st.text(st.characters(blacklist_categories=("Cs",)), min_size=1, max_size=12)


def _bits(col: pa.ChunkedArray) -> np.ndarray:
    """Raw bits of a float column (nulls as a fixed pattern): -0.0 and 0.0 differ."""
    arr = col.combine_chunks()
    values = np.asarray(arr.fill_null(0).to_numpy(zero_copy_only=False))
    return np.concatenate([values.view(np.uint8), np.asarray(arr.is_null().to_numpy(zero_copy_only=False))])


def assert_bit_exact(a: pa.Table, b: pa.Table) -> None:
    assert a.schema.remove_metadata().equals(b.schema.remove_metadata())
    assert a.equals(b)
    for name in a.column_names:
        if pa.types.is_floating(a.schema.field(name).type):
            np.testing.assert_array_equal(_bits(a[name]), _bits(b[name]), err_msg=name)


@st.composite
def valid_frames(draw) -> pd.DataFrame:
    """A contract-valid frame: random geometry, values, strings, nulls and column subsets."""
    df = make_frame(draw(st.integers(1, 4)), devices=draw(st.sampled_from([("dw1000",), ("3db",), ("dw1000", "3db")])),
                    n_anchors=draw(st.integers(1, 5)), cir=draw(st.booleans()), rng=draw(st.integers(0, 2**31)))
    n = len(df)
    floats = st.floats(allow_nan=False, allow_infinity=False, allow_subnormal=True, width=64)
    distances = st.floats(min_value=0.0, max_value=1e6, allow_nan=False, allow_infinity=False)
    df["measured_distance_m"] = draw(st.lists(distances, min_size=n, max_size=n))
    df["tag_x_m"] = draw(st.lists(floats | st.none(), min_size=n, max_size=n))
    df["rx_power_dbm"] = draw(st.lists(st.floats(-200, 20, width=32) | st.none(), min_size=n, max_size=n))
    df["anchor_z_m"] = draw(st.lists(floats | st.none(), min_size=n, max_size=n))
    df["session"] = draw(TEXT)
    df["anchor_id"] = draw(st.lists(TEXT, min_size=n, max_size=n))
    drop = draw(st.lists(st.sampled_from(DROPPABLE), unique=True, max_size=6))
    cir_cols = {"cir_re", "cir_im", "cir_period_ns", "fp_index"}
    if cir_cols & set(drop):  # the CIR columns go together (cir_im alone is not optional for a complex CIR)
        drop = sorted(set(drop) | cir_cols)
    return df.drop(columns=[c for c in drop if c in df.columns])


@SETTINGS
@given(df=valid_frames())
def test_valid_frames_round_trip_through_parquet_bit_exact(tmp_path_factory, df):
    table = validated_table(df, source="draw")
    path = tmp_path_factory.mktemp("rt") / "a.parquet"
    write_parquet(table, path)
    assert_bit_exact(table, validated_table(read_parquet(path), source=str(path)))


@SETTINGS
@given(df=valid_frames())
def test_valid_frames_round_trip_through_a_csv_map_bit_exact(tmp_path_factory, df):
    cols = ["session", "epoch", "time_s", "anchor_id", "anchor_x_m", "anchor_y_m", "anchor_z_m",
            "measured_distance_m", "tag_x_m", "rx_power_dbm"]
    df = df[[c for c in cols if c in df.columns]].copy()
    df["anchor_id"] = df["anchor_id"].str.replace(r"[\s,\"'\x00-\x1f\x7f-\x9f\u2028\u2029\x85]", "x", regex=True)
    df["session"] = "s0"
    path = tmp_path_factory.mktemp("csv") / "r.csv"
    df.to_csv(path, index=False, float_format="%.17g")  # repr precision: every float64 survives
    cmap = {"dataset": "sim", "device": "dw1000",
            **{c: {"column": c, **({"unit": "m"} if c.endswith("_m") else {})} for c in df.columns}}
    cmap["time_s"] = {"column": "time_s", "unit": "s"}
    if "rx_power_dbm" in df.columns:
        cmap["rx_power_dbm"] = {"column": "rx_power_dbm", "unit": "dBm"}
    for c in ("anchor_z_m", "tag_x_m", "rx_power_dbm"):
        if c in cmap:
            cmap[c]["optional"] = True
    got = validated_table(read_csv_mapped(path, cmap).frame, source="csv")
    want = validated_table(df.assign(dataset="sim", device="dw1000"), source="frame")
    assert_bit_exact(want.select(got.column_names), got)


# ---- corruptions: refused, naming the column and the first bad row ---------------------------
CORRUPTIONS = {  # kind: (column, what the message says)
    "negative distance": ("measured_distance_m", "is negative"),
    "NaN in a required column": ("epoch", "missing value"),
    "inf in a float column": ("true_distance_m", "not finite"),
    "unknown device": ("device", "unknown device"),
    "text in a float column": ("tag_y_m", ""),
    "NaN CIR sample": ("cir_re", ""),
}


def _corrupt(df: pd.DataFrame, kind: str, row: int) -> pd.DataFrame:
    df = df.copy()
    column = CORRUPTIONS[kind][0]
    if kind == "NaN CIR sample":
        cir = [np.asarray(c, dtype=float).copy() for c in df["cir_re"]]
        cir[row][len(cir[row]) // 2] = np.nan
        df["cir_re"] = cir
        return df
    values = {"negative distance": -0.25, "NaN in a required column": np.nan, "inf in a float column": np.inf,
              "unknown device": "dw9999", "text in a float column": "3,5"}[kind]
    df[column] = df[column].astype(object if isinstance(values, str) else "float64")
    df.at[row, column] = values
    return df


@SETTINGS
@given(seed=st.integers(0, 2**31), kind=st.sampled_from(sorted(CORRUPTIONS)), data=st.data())
def test_corruptions_are_refused_naming_column_and_row(seed, kind, data):
    df = make_frame(3, devices=("dw1000",), n_anchors=4, cir=True, rng=seed)
    row = data.draw(st.integers(0, len(df) - 1))
    bad = _corrupt(df, kind, row)
    column, fragment = CORRUPTIONS[kind]
    with pytest.raises((SchemaError, DataValidationError)) as exc:
        validated_table(bad, source="run.parquet")
    msg = str(exc.value)
    assert msg.startswith("run.parquet")
    assert column in msg, msg
    assert fragment in msg, msg
    if kind != "text in a float column":  # a type error names the column and the first value that fails
        assert f"row {row}" in msg, msg


@SETTINGS
@given(seed=st.integers(0, 2**31), data=st.data())
def test_a_bad_csv_cell_names_file_column_and_line(tmp_path_factory, seed, data):
    df = make_frame(3, devices=("dw1000",), n_anchors=3, cir=False, rng=seed)[
        ["epoch", "time_s", "anchor_id", "anchor_x_m", "anchor_y_m", "measured_distance_m"]]
    row = data.draw(st.integers(0, len(df) - 1))
    cell = data.draw(st.sampled_from(["abc", "", "-1", "1e999", "nan"]))
    raw = df.astype(object)
    raw.iloc[row, raw.columns.get_loc("measured_distance_m")] = cell
    path = tmp_path_factory.mktemp("bad") / "r.csv"
    raw.to_csv(path, index=False)
    cmap = {"dataset": "sim", "session": "s0", "device": "dw1000", "epoch": {"column": "epoch"},
            "time_s": {"column": "time_s", "unit": "s"}, "anchor_id": {"column": "anchor_id"},
            **{c: {"column": c, "unit": "m"} for c in ("anchor_x_m", "anchor_y_m", "measured_distance_m")}}
    with pytest.raises(DataValidationError) as exc:
        read_csv_mapped(path, cmap)
    msg = str(exc.value)
    assert str(path) in msg and "measured_distance_m" in msg, msg
    # conversion errors name the CSV line (header = line 1), contract checks the 0-based data row
    assert f"line {row + 2}" in msg or f"row {row}" in msg, msg


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(where=st.floats(0.0, 1.0, exclude_max=True), bit=st.integers(0, 7))
def test_a_flipped_bit_is_an_error_or_no_change(tmp_path_factory, where, bit):
    df = make_frame(4, devices=("dw1000",), n_anchors=4, cir=True, rng=5)
    want = validated_table(df, source="x")
    path = tmp_path_factory.mktemp("flip") / "a.parquet"
    write_parquet(want, path)
    data = bytearray(path.read_bytes())
    i = int(where * len(data))
    data[i] ^= 1 << bit
    path.write_bytes(bytes(data))
    try:
        got = read_parquet(path)
    except UwbmlError:
        return  # refused, with a message naming the file (tests/test_integrity.py checks the text)
    assert_bit_exact(want, validated_table(got, source="flip"))
