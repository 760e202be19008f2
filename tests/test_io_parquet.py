"""Parquet files and shard datasets: round trip, determinism, resume, manifest."""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from uwbml.errors import ConfigError, DataValidationError, SchemaError
from uwbml.io import (
    MANIFEST_NAME,
    ShardWriter,
    iter_shards,
    read_dataset,
    read_manifest,
    read_parquet,
    sha256_file,
    to_arrow_table,
    write_parquet,
)
from uwbml.io.testing import make_frame

# float32 columns keep ~7 significant digits; 1e-6 relative is float32 eps x ~8
FLOAT32_RTOL = 1e-6
META = {"config": {"scene": "room", "anchors": [4, 2]}, "seed": 7}


@pytest.fixture
def frame() -> pd.DataFrame:
    return make_frame()


# ---- single files --------------------------------------------------------------
def test_round_trip(tmp_path, frame):
    path = write_parquet(frame.set_index(frame.index + 100), tmp_path / "sub" / "a.parquet")
    back = read_parquet(path)
    assert (
        isinstance(back.index, pd.RangeIndex) and back.index.start == 0
    )  # the index is not stored
    assert list(back.columns) == to_arrow_table(frame).column_names
    for col in ["dataset", "device", "anchor_id", "condition", "epoch", "los"]:
        assert back[col].tolist() == frame[col].tolist(), col
    for col in ["time_s", "anchor_x_m", "measured_distance_m", "true_distance_m", "truth_fp_index"]:
        np.testing.assert_array_equal(back[col].to_numpy(), frame[col].to_numpy())  # float64: exact
    for col in ["rx_power_dbm", "noise_std", "cir_period_ns", "fp_index"]:
        assert back[col].dtype == np.float32
        np.testing.assert_allclose(back[col], frame[col], rtol=FLOAT32_RTOL)
    for i in [0, 17]:
        assert back.loc[i, "cir_re"].dtype == np.float32
        np.testing.assert_allclose(
            back.loc[i, "cir_re"], frame.loc[i, "cir_re"], rtol=FLOAT32_RTOL, atol=1e-12
        )
    assert back.loc[17, "cir_im"] is None
    assert back.loc[0, "diag"] == frame.loc[0, "diag"]


def test_bytes_are_deterministic(tmp_path, frame):
    a = write_parquet(frame, tmp_path / "a.parquet").read_bytes()
    b = write_parquet(frame, tmp_path / "b.parquet").read_bytes()
    assert a == b
    # reading back and writing again gives the same file (the types are already the contract's)
    assert (
        write_parquet(read_parquet(tmp_path / "a.parquet"), tmp_path / "c.parquet").read_bytes()
        == a
    )
    # so does the same content in a differently chunked Arrow table
    table = to_arrow_table(frame)
    chunked = pa.concat_tables([table.slice(0, 5), table.slice(5)])
    assert write_parquet(chunked, tmp_path / "d.parquet").read_bytes() == a


def test_cir_lists_are_stored_plain_and_the_rest_compressed(tmp_path, frame):
    # issue 18: float waveforms don't compress (zstd kept ~95 % of their bytes) and their min/max
    # statistics serve no reader, so they are written plain and without statistics (the writer's time
    # per CIR row measured 38.5 -> 26.3 us); every other column keeps zstd and its statistics
    import pyarrow.parquet as pq

    path = write_parquet(frame, tmp_path / "a.parquet")
    rg = pq.ParquetFile(path).metadata.row_group(0)
    cols = {rg.column(i).path_in_schema.split(".")[0]: rg.column(i) for i in range(rg.num_columns)}
    for name in ("cir_re", "cir_im"):
        assert cols[name].compression == "UNCOMPRESSED" and cols[name].statistics is None, name
    for name in ("measured_distance_m", "anchor_id", "time_s"):
        assert cols[name].compression == "ZSTD" and cols[name].statistics is not None, name


def test_column_selection(tmp_path, frame):
    path = write_parquet(frame, tmp_path / "a.parquet")
    back = read_parquet(path, columns=["cir_im", "epoch"])
    assert list(back.columns) == ["cir_im", "epoch"]
    assert len(back.loc[0, "cir_im"]) == 1016
    with pytest.raises(
        SchemaError, match=re.escape(f"{path}: requested column 'nope' not in the file")
    ):
        read_parquet(path, columns=["epoch", "nope"])


def test_write_refuses_invalid_data(tmp_path, frame):
    frame.loc[3, "measured_distance_m"] = -1.0
    path = tmp_path / "bad.parquet"
    with pytest.raises(
        DataValidationError, match=re.escape(f"{path}: column 'measured_distance_m', row 3")
    ):
        write_parquet(frame, path)
    assert not path.exists() and not list(tmp_path.iterdir())


def test_read_names_the_file(tmp_path, frame):
    table = to_arrow_table(frame)
    values = table["true_distance_m"].to_numpy().copy()
    values[9] = -2.0
    i = table.column_names.index("true_distance_m")
    path = tmp_path / "foreign.parquet"
    pq.write_table(
        table.set_column(i, "true_distance_m", pa.array(values)), path
    )  # bypasses validation
    with pytest.raises(
        DataValidationError,
        match=re.escape(f"{path}: column 'true_distance_m', row 9: distance -2.0 m is negative"),
    ):
        read_parquet(path)
    assert read_parquet(path, validate=False).loc[9, "true_distance_m"] == -2.0


def test_read_checks_column_names_of_the_file(tmp_path, frame):
    path = tmp_path / "foreign.parquet"
    pq.write_table(to_arrow_table(frame).drop_columns(["session"]), path)
    with pytest.raises(SchemaError, match=re.escape(f"{path}: missing required column 'session'")):
        read_parquet(path, columns=["epoch"])


def test_read_not_parquet(tmp_path):
    path = tmp_path / "x.parquet"
    path.write_text("not parquet")
    with pytest.raises(SchemaError, match=re.escape(f"{path}: not a readable parquet file")):
        read_parquet(path)
    with pytest.raises(FileNotFoundError):
        read_parquet(tmp_path / "absent.parquet")


# ---- shard datasets --------------------------------------------------------------
def write_dataset(out_dir, n_shards=3, *, only=None, **kwargs):
    writer = ShardWriter(out_dir, dataset_name="unit", meta=META, n_shards=n_shards, **kwargs)
    written = []
    for i in range(n_shards) if only is None else only:
        if not writer.has_shard(i):
            writer.write_shard(
                i, make_frame(2, rng=i), seed=100 + i, skipped={"link_lost": i, "no_fp": 1}
            )
            written.append(i)
    return writer, written


def test_manifest_content(tmp_path):
    writer, _ = write_dataset(tmp_path / "ds")
    manifest = read_manifest(tmp_path / "ds")
    assert manifest == writer.manifest
    assert manifest["dataset_name"] == "unit" and manifest["meta"] == META
    assert manifest["format"] == "uwbml.shards" and manifest["n_shards"] == 3
    assert [s["file"] for s in manifest["shards"]] == [
        "part-00000.parquet",
        "part-00001.parquet",
        "part-00002.parquet",
    ]
    for i, shard in enumerate(manifest["shards"]):
        assert shard["index"] == i and shard["seed"] == 100 + i and shard["n_rows"] == 16
        assert shard["sha256"] == sha256_file(tmp_path / "ds" / shard["file"])
        assert shard["skipped"] == {"link_lost": i, "no_fp": 1}
    assert manifest["n_rows"] == 48
    assert manifest["skipped"] == {"link_lost": 3, "no_fp": 3}
    # no timestamps: the same run gives the same manifest and shards
    write_dataset(tmp_path / "ds2")
    assert (tmp_path / "ds2" / MANIFEST_NAME).read_bytes() == (
        tmp_path / "ds" / MANIFEST_NAME
    ).read_bytes()


def test_seed_sequence_is_recorded(tmp_path):
    writer = ShardWriter(tmp_path, dataset_name="unit", meta={})
    entry = writer.write_shard(0, make_frame(1), seed=np.random.SeedSequence([1, 2]))
    assert entry["seed"] == {"entropy": [1, 2], "spawn_key": []}


def test_resume_skips_finished_shards(tmp_path):
    out = tmp_path / "ds"
    _, first = write_dataset(out, only=[0, 1])
    assert first == [0, 1]
    with pytest.raises(
        DataValidationError, match=r"dataset incomplete, 1 of 3 shards missing \(indices 2\)"
    ):
        read_dataset(out)
    writer, second = write_dataset(out)
    assert second == [2]
    assert writer.missing_shards() == []
    # a shard whose bytes changed is no longer "done" and is redone
    path = writer.shard_path(1)
    path.write_bytes(path.read_bytes()[:-1] + b"\0")
    assert not writer.has_shard(1)
    _, third = write_dataset(out)
    assert third == [1]
    assert [s["sha256"] for s in read_manifest(out)["shards"]] == [
        s["sha256"] for s in read_manifest(write_dataset(tmp_path / "fresh")[0].out_dir)["shards"]
    ]


def test_resume_with_other_meta_is_refused(tmp_path):
    write_dataset(tmp_path, only=[0])
    with pytest.raises(ConfigError, match=r"existing dataset has meta=.*resuming would mix data"):
        ShardWriter(tmp_path, dataset_name="unit", meta={"seed": 8}, n_shards=3)


def test_read_dataset_concatenates_in_order(tmp_path):
    out = tmp_path / "ds"
    writer = ShardWriter(out, dataset_name="unit", meta=META)
    for i in [2, 0, 1]:  # written out of order, read in index order
        writer.write_shard(i, make_frame(1, rng=i))
    expected = pd.concat([read_parquet(writer.shard_path(i)) for i in range(3)], ignore_index=True)
    pd.testing.assert_frame_equal(read_dataset(out), expected)
    pd.testing.assert_frame_equal(read_parquet(out), expected)
    shards = list(iter_shards(out, columns=["epoch", "device"]))
    assert [len(s) for s in shards] == [8, 8, 8] and list(shards[0].columns) == ["epoch", "device"]


def test_read_dataset_fills_absent_optional_columns(tmp_path):
    writer = ShardWriter(tmp_path, dataset_name="unit", meta={})
    writer.write_shard(0, make_frame(1))
    writer.write_shard(1, make_frame(1, cir=False))
    df = read_dataset(tmp_path)
    assert df["cir_re"].iloc[8:].isna().all() and df["cir_re"].iloc[:8].notna().all()


def test_iter_shards_verify_detects_changed_file(tmp_path):
    writer, _ = write_dataset(tmp_path)
    pq.write_table(pq.read_table(writer.shard_path(1)), writer.shard_path(1), compression="snappy")
    assert len(list(iter_shards(tmp_path))) == 3
    with pytest.raises(
        DataValidationError, match=re.escape(f"{writer.shard_path(1)}: SHA-256 differs")
    ):
        list(iter_shards(tmp_path, verify=True))


def test_shard_file_missing(tmp_path):
    writer, _ = write_dataset(tmp_path)
    writer.shard_path(2).unlink()
    with pytest.raises(
        DataValidationError, match=re.escape(f"{writer.shard_path(2)}: shard 2 is listed")
    ):
        read_dataset(tmp_path)


def test_shard_row_count_mismatch(tmp_path):
    writer, _ = write_dataset(tmp_path)
    write_parquet(make_frame(1), writer.shard_path(0))
    with pytest.raises(DataValidationError, match="holds 8 rows but manifest.json records 16"):
        read_dataset(tmp_path)


def test_unlisted_shard_file_warns(tmp_path):
    write_dataset(tmp_path, n_shards=1)
    write_parquet(make_frame(1), tmp_path / "part-00007.parquet")
    with pytest.warns(
        UserWarning, match="ignoring shard files not listed in manifest.json.*part-00007"
    ):
        assert len(read_dataset(tmp_path)) == 16


def test_invalid_shard_names_the_file(tmp_path, frame):
    writer = ShardWriter(tmp_path, dataset_name="unit", meta={})
    frame.loc[4, "device"] = "nope"
    with pytest.raises(
        DataValidationError,
        match=re.escape(
            f"{writer.shard_path(3)}: column 'device', row 4: unknown device id 'nope'"
        ),
    ):
        writer.write_shard(3, frame)
    assert not writer.has_shard(3) and read_manifest(tmp_path)["shards"] == []


def test_writer_argument_errors(tmp_path, frame):
    writer = ShardWriter(tmp_path, dataset_name="unit", meta={}, n_shards=2)
    with pytest.raises(ValueError, match="shard index 2 out of range for n_shards=2"):
        writer.write_shard(2, frame)
    with pytest.raises(ValueError, match=r"skipped\['lost'\] must be a non-negative int"):
        writer.write_shard(0, frame, skipped={"lost": -1})
    with pytest.raises(TypeError, match="seed must be an int"):
        writer.write_shard(0, frame, seed=1.5)
    with pytest.raises(TypeError, match="meta must be JSON-serialisable"):
        ShardWriter(tmp_path / "x", dataset_name="unit", meta={"f": object()})
    with pytest.raises(ValueError, match="missing_shards\\(\\) needs n_shards"):
        ShardWriter(tmp_path / "y", dataset_name="unit", meta={}).missing_shards()


def test_manifest_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="is not a uwbml shard dataset"):
        read_dataset(tmp_path)
    (tmp_path / MANIFEST_NAME).write_text(json.dumps({"format": "other"}))
    with pytest.raises(SchemaError, match="not a uwbml shard manifest"):
        read_manifest(tmp_path)
    (tmp_path / MANIFEST_NAME).write_text("{")
    with pytest.raises(SchemaError, match="cannot parse the manifest"):
        read_manifest(tmp_path)


# ---- diag kept in Arrow (read_parquet(diag="arrow"), issue 16) ------------------------------
def test_diag_arrow_form_gives_the_numbers_of_the_dict_form(tmp_path):
    from uwbml.diagnosis.open_world import diag_values
    from uwbml.diagnosis.structure import expand_diag
    from uwbml.features.cir_shape import diag_values as diag_column
    from uwbml.features.diagnostics import register_values
    from uwbml.io import diag_arrow

    df = make_frame(10)
    rng = np.random.default_rng(2)
    df["diag"] = [None if i % 7 == 3 else {"RXPACC": float(i), **({"humidity_pct": rng.uniform(40, 60)} if i % 2 else {})}
                  for i in range(len(df))]
    path = write_parquet(df, tmp_path / "d.parquet")
    dicts, arrow = read_parquet(path), read_parquet(path, diag="arrow")
    assert isinstance(arrow["diag"].dtype, pd.ArrowDtype) and arrow.columns.tolist() == dicts.columns.tolist()
    assert diag_arrow(dicts["diag"]) is None
    pd.testing.assert_frame_equal(dicts.drop(columns="diag"), arrow.drop(columns="diag"))
    for sl in (slice(None), slice(5, 23)):  # a slice of an Arrow map keeps its parent's keys: must not leak
        a, b = dicts.iloc[sl].reset_index(drop=True), arrow.iloc[sl].reset_index(drop=True)
        pd.testing.assert_frame_equal(expand_diag(a["diag"]), expand_diag(b["diag"]))
        for key in ("RXPACC", "humidity_pct", "absent"):
            np.testing.assert_array_equal(diag_values(a["diag"], key), diag_values(b["diag"], key))
            np.testing.assert_array_equal(diag_column(a, key), diag_column(b, key))
        (va, sa), (vb, sb) = (register_values(f, "rxpacc", from_cir=False) for f in (a, b))
        np.testing.assert_array_equal(va, vb)
        assert sa == sb == "diag RXPACC"
    assert write_parquet(arrow, tmp_path / "again.parquet").read_bytes() == path.read_bytes()
    with pytest.raises(ValueError, match="diag must be one of"):
        read_parquet(path, diag="lists")
