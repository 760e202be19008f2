"""Residual-based self-labelling of a contract frame (``label_dataset``) and ``uwbml label``."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from uwbml.cli import main as cli_main
from uwbml.errors import SchemaError
from uwbml.io import read_dataset, write_parquet
from uwbml.io.testing import make_frame
from uwbml.labeling import LABEL_AMBIGUOUS, SOURCE_KDE, kde_labels, label_dataset
from uwbml.localization import subset_residuals

#: 6 anchors on a 10 m x 8 m rectangle (corners + mid-sides), one height: 2-D
ANCHORS = np.array([[0, 0], [5, 0], [10, 0], [10, 8], [5, 8], [0, 8]], float)


def synthetic_frame(n_epochs=200, n_nlos=2, bias_m=0.5, noise_m=0.02, rng=0):
    """``n_nlos`` random anchors per epoch biased by ``bias_m``; Gaussian range noise."""
    g = np.random.default_rng(rng)
    n = len(ANCHORS)
    tag = g.uniform([1, 1], [9, 7], (n_epochs, 2))
    nlos = np.zeros((n_epochs, n), bool)
    np.put_along_axis(nlos, np.argsort(g.random((n_epochs, n)), axis=1)[:, :n_nlos], True, axis=1)
    true = np.linalg.norm(ANCHORS[None] - tag[:, None], axis=2)
    meas = true + bias_m * nlos + g.normal(0, noise_m, true.shape)
    return pd.DataFrame(
        {
            "dataset": "sim",
            "session": "s0",
            "epoch": np.repeat(np.arange(n_epochs), n),
            "time_s": np.repeat(np.arange(n_epochs) * 0.1, n),
            "device": "dw1000",
            "anchor_id": np.tile([f"a{i}" for i in range(n)], n_epochs),
            "anchor_x_m": np.tile(ANCHORS[:, 0], n_epochs),
            "anchor_y_m": np.tile(ANCHORS[:, 1], n_epochs),
            "anchor_z_m": 2.5,
            "measured_distance_m": meas.ravel(),
            "true_distance_m": true.ravel(),
            "los": ~nlos.ravel(),
        }
    )


def _accuracy(out, df):
    lab = out["label_nlos"]
    done = lab.notna().to_numpy()
    return float(np.mean(lab[done].to_numpy(bool) == ~df["los"].to_numpy()[done])), done


def test_biased_anchors_are_labelled_nlos_at_p4s_rates():
    df = synthetic_frame()
    out, summary = label_dataset(df)
    acc, done = _accuracy(out, df)
    share = summary["epochs_labelled"] / summary["epochs"]
    # Measured (seed 0): 58.5 % of epochs labelled, 77.8 % of labelled rows right.
    # P4 Table 4.2 (N = 6, Q = 30 %) reports 83.6 % balanced accuracy and 29.3 %
    # classified; with 2 of 6 anchors NLOS the biased position drags the LOS
    # residuals apart, so ~80 % (not ~100 %) is what the method gives here.
    # Bands: well above chance (50 %) and above P4's worst case (69 %, N = 9, Q = 50 %).
    assert acc >= 0.70
    assert 0.40 <= share <= 0.80
    assert summary["dims"] == 2 and summary["h"] == 0.04 and summary["rows"] == len(df)
    assert summary["label_source"][SOURCE_KDE] == done.sum()
    assert set(out.loc[~done, "label_source"]) <= {
        "ambiguous:several_minima",
        "ambiguous:one_cluster",
    }
    # a wider bandwidth trades labelled share for accuracy (measured: 91.7 %, 47 %)
    out_wide, _ = label_dataset(df, h=0.08)
    assert _accuracy(out_wide, df)[0] >= 0.85


def test_packing_matches_direct_subset_residuals_with_shuffled_rows_and_mixed_anchor_counts():
    df = synthetic_frame(n_epochs=60, rng=3)
    # epochs 0-19 lose their last anchor: two anchor-count groups (5 and 6)
    df = df[~((df["epoch"] < 20) & (df["anchor_id"] == "a5"))]
    shuffled = df.sample(frac=1.0, random_state=1)
    out, summary = label_dataset(shuffled)
    assert out.index.equals(shuffled.index) and list(out.columns[:-2]) == list(shuffled.columns)
    out = out.sort_index()
    got = out["label_nlos"].astype("float").fillna(LABEL_AMBIGUOUS).to_numpy()
    for n, sel in ((5, df["epoch"] < 20), (6, df["epoch"] >= 20)):
        part = df[sel]
        ranges = part["measured_distance_m"].to_numpy().reshape(-1, n)
        labels, _ = kde_labels(subset_residuals(ANCHORS[:n], ranges).anchor_residual, 0.04)
        np.testing.assert_array_equal(got[sel.to_numpy()], labels.ravel())
    assert summary["epochs"] == 60


def test_exclusions_keep_every_row_and_name_the_reason():
    df = synthetic_frame(n_epochs=4, rng=1)
    df.loc[(df["epoch"] == 0) & (df["anchor_id"].isin(["a3", "a4", "a5"])), "anchor_x_m"] = np.nan
    df.loc[(df["epoch"] == 1) & (df["anchor_id"] == "a2"), "measured_distance_m"] = np.nan
    df.loc[(df["epoch"] == 2) & (df["anchor_id"] == "a1"), "anchor_id"] = "a0"
    df["truth_keep"] = np.arange(len(df))
    out, summary = label_dataset(df)
    assert len(out) == len(df) and list(out.columns) == [*df.columns, "label_nlos", "label_source"]
    pd.testing.assert_frame_equal(out[df.columns], df)
    assert str(out["label_nlos"].dtype) == "boolean"
    src = out["label_source"]
    e = out["epoch"].to_numpy()
    # epoch 0: 3 anchors left in 2-D (< D + 2 = 4): nothing to compare
    assert (
        src[e == 0].tolist()
        == ["excluded:too_few_anchors"] * 3 + ["excluded:missing_anchor_position"] * 3
    )
    # epoch 1: the NaN range is excluded, the other 5 anchors are analysed
    assert src[(e == 1) & (out["anchor_id"] == "a2")].tolist() == ["excluded:nan_range"]
    assert not src[(e == 1) & (out["anchor_id"] != "a2")].str.startswith("excluded").any()
    assert (src[e == 2] == "excluded:duplicate_anchor").all()
    assert out.loc[src.str.startswith("excluded").to_numpy(), "label_nlos"].isna().all()
    assert summary["epoch_status"]["excluded:too_few_anchors"] == 1
    assert sum(summary["label_source"].values()) == len(df)


def test_dims_min_anchors_and_input_errors():
    df = synthetic_frame(n_epochs=3)
    assert label_dataset(df)[1]["dims"] == 2  # all anchors at 2.5 m
    df3 = df.assign(anchor_z_m=np.where(df["anchor_id"].isin(["a0", "a3"]), 0.5, 2.5))
    assert label_dataset(df3)[1]["dims"] == 3
    assert label_dataset(df3, dims=2)[1]["dims"] == 2
    # 3-D needs D + 2 = 5 anchors: min_anchors=6 leaves only the full epochs
    assert label_dataset(df3, min_anchors=6)[1]["min_anchors"] == 6
    with pytest.raises(ValueError, match="D \\+ 2 = 5"):
        label_dataset(df3, min_anchors=4)
    with pytest.raises(SchemaError, match="measured_distance_m"):
        label_dataset(df.drop(columns="measured_distance_m"))
    with pytest.raises(SchemaError, match="epoch columns"):
        label_dataset(df.drop(columns=["session", "epoch"]))
    with pytest.raises(SchemaError, match="no rows"):
        label_dataset(df.iloc[:0])
    with pytest.raises(ValueError, match="bandwidth"):
        label_dataset(df, h=0.0)
    with pytest.raises(SchemaError, match="anchor_z_m"):
        label_dataset(df.drop(columns="anchor_z_m"), dims=3)


def test_cli_round_trip(tmp_path, capsys):
    df = synthetic_frame(n_epochs=40)
    data = write_parquet(df, tmp_path / "in.parquet")
    out_dir = tmp_path / "labels"
    assert cli_main(["label", str(data), "--out", str(out_dir), "--h", "0.05"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["h"] == 0.05 and summary["rows"] == len(df) and summary["out"] == str(out_dir)
    field = pq.read_schema(out_dir / "part-00000.parquet").field("label_nlos")
    assert field.type == pa.bool_()
    back = read_dataset(out_dir)
    assert len(back) == len(df)
    lab = back["label_nlos"].astype("boolean")  # arrow bool with nulls -> True / False / NA
    assert lab.isna().any() and lab.notna().any()
    expected, _ = label_dataset(
        read_dataset(out_dir).drop(columns=["label_nlos", "label_source"]), h=0.05
    )
    assert lab.equals(expected["label_nlos"])
    # the shard directory is itself valid DATA (relabelling replaces the columns)
    assert cli_main(["label", str(out_dir), "--out", str(tmp_path / "again"), "--dims", "2"]) == 0


def test_cli_errors(tmp_path, capsys):
    assert cli_main(["label", str(tmp_path / "nope.parquet"), "--out", str(tmp_path / "o")]) == 2
    assert "no such file" in capsys.readouterr().err
    frame = make_frame(2, devices=("dw1000",), cir=False).drop(columns="measured_distance_m")
    bad = tmp_path / "bad.parquet"
    pq.write_table(pa.Table.from_pandas(frame, preserve_index=False), bad)
    assert cli_main(["label", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "measured_distance_m" in capsys.readouterr().err
    empty = write_parquet(synthetic_frame(n_epochs=1).iloc[:0], tmp_path / "empty.parquet")
    assert cli_main(["label", str(empty), "--out", str(tmp_path / "o")]) == 2
    assert "no rows" in capsys.readouterr().err
