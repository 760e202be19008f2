"""Tests of the eWINE LOS/NLOS importer on small files in the dataset's layout."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from uwbml.devices import get_device
from uwbml.errors import ConfigError, DataValidationError
from uwbml.io import (
    UNKNOWN_ANCHOR_ID,
    magnitude_cir_rows,
    range_only_datasets,
    read_parquet,
    validate_table,
    write_parquet,
)
from uwbml.io.importers import IMPORTERS
from uwbml.io.importers.ewine import COLUMNS, N_TAPS, read_ewine

SEED = 20240614
HEADER = ",".join(COLUMNS)
# NLOS, RANGE, FP_IDX, FP_AMP1-3, STDEV_NOISE, CIR_PWR, MAX_NOISE, RXPACC, CH, FRAME_LEN,
# PREAM_LEN, BITRATE, PRFR
META_LOS = [0, 3.9, 745, 6713, 5905, 7210, 48, 10244, 1532, 1013, 2, 39, 1024, 110, 64]
META_NLOS = [1, 7.86, 747, 1702, 2451, 1896, 72, 6122, 2044, 1002, 2, 39, 1024, 110, 16]
ATOL_DB = 1e-4  # levels are float32 in the contract


def cir(seed: int) -> np.ndarray:
    return np.random.default_rng([SEED, seed]).integers(0, 20000, N_TAPS)


def line(meta: list, seed: int, cir_values: np.ndarray | None = None) -> str:
    taps = cir(seed) if cir_values is None else cir_values
    return ",".join(map(str, meta)) + "," + ",".join(map(str, taps))


def write_part(folder: Path, part: int, lines: list[str]) -> Path:
    path = folder / "dataset" / f"uwb_dataset_part{part}.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join([HEADER, *lines]) + "\n")
    return path


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    write_part(tmp_path, 1, [line(META_LOS, 1), line(META_NLOS, 2)])
    write_part(tmp_path, 2, [line(META_NLOS, 3), "", line(META_LOS, 4)])
    (tmp_path / "dataset" / "notes.txt").write_text("not a part\n")
    return tmp_path


def um_levels(meta: list) -> tuple[float, float]:
    """DW1000 UM 4.7.2 / 4.7.1, written out independently of the importer."""
    a = {64: 121.74, 16: 113.77}[meta[14]]
    n = meta[9]
    rx = 10 * math.log10(meta[7] * 2**17 / n**2) - a
    fp = 10 * math.log10((meta[3] ** 2 + meta[4] ** 2 + meta[5] ** 2) / n**2) - a
    return rx, fp


def test_rows_values_and_counts(dataset: Path) -> None:
    res = read_ewine(dataset)
    df = res.frame
    validate_table(df, source="test")
    assert res.counts == {
        "files": 2,
        "lines": 5,
        "rows": 4,
        "level_not_finite": 0,
        "skipped": {"other_file": 1, "blank_line": 1},
        "files_ignored": {"other_file": ["notes.txt"]},
    }
    assert df.session.tolist() == ["part1", "part1", "part2", "part2"]
    assert df.epoch.tolist() == [0, 1, 0, 2]  # the data line, so the blank line leaves a gap
    np.testing.assert_allclose(df.measured_distance_m, [3.9, 7.86, 7.86, 3.9], rtol=1e-12)
    assert df.los.tolist() == [True, False, False, True]
    assert df.condition.tolist() == ["los", "nlos", "nlos", "los"]
    np.testing.assert_allclose(df.fp_index, [745, 747, 747, 745])
    np.testing.assert_allclose(df.noise_std, [48, 72, 72, 48])
    for i, meta in enumerate([META_LOS, META_NLOS]):
        rx, fp = um_levels(meta)
        np.testing.assert_allclose(df.rx_power_dbm.iloc[i], rx, atol=ATOL_DB)
        np.testing.assert_allclose(df.fp_power_dbm.iloc[i], fp, atol=ATOL_DB)
    assert df.diag.iloc[1] == {
        "FP_AMPL1": 1702.0,
        "FP_AMPL2": 2451.0,
        "FP_AMPL3": 1896.0,
        "RXPACC": 1002.0,
        "STD_NOISE": 72.0,
        "MAX_NOISE": 2044.0,
        "CIR_PWR": 6122.0,
        "CH": 2.0,
        "FRAME_LEN": 39.0,
        "PREAM_LEN": 1024.0,
        "BITRATE": 110.0,
        "PRFR": 16.0,
    }


def test_cir_is_the_stored_magnitude(dataset: Path) -> None:
    df = read_ewine(dataset).frame
    # stored as in the file (not divided by RXPACC): native accumulator units
    np.testing.assert_array_equal(df.cir_re.iloc[0], cir(1).astype(np.float32))
    assert df.cir_re.iloc[0].dtype == np.float32 and df.cir_re.iloc[0].shape == (N_TAPS,)
    assert "cir_im" not in df.columns
    assert magnitude_cir_rows(df).all()
    np.testing.assert_allclose(df.cir_period_ns, get_device("dw1000").cir_period_ns, rtol=1e-7)


def test_range_only_nothing_invented(dataset: Path, tmp_path: Path) -> None:
    df = read_ewine(dataset).frame
    assert df.time_s.isna().all()
    assert df[["anchor_x_m", "anchor_y_m", "anchor_z_m"]].isna().all().all()
    assert not {"tag_x_m", "tag_y_m", "tag_z_m", "true_distance_m"} & set(df.columns)
    assert (df.anchor_id == UNKNOWN_ANCHOR_ID).all() and (df.device == "dw1000").all()
    assert range_only_datasets(df) == {"ewine"}
    # the range-only rows survive the parquet round trip with its validation
    path = write_parquet(df, tmp_path / "ewine.parquet")
    back = read_parquet(path)
    assert back.time_s.isna().all() and len(back) == 4


def test_registry_skips_and_counts(tmp_path: Path) -> None:
    bad = line(META_LOS, 5).replace("3.9,", "3.9,,", 1)  # one field too many
    write_part(tmp_path, 1, [line(META_LOS, 1), bad, line(META_NLOS, 2)])
    res = IMPORTERS["ewine"](tmp_path)
    assert res.counts["skipped"] == {"wrong_field_count": 1}
    assert res.counts["lines"] == 3 and res.counts["rows"] == 2
    assert res.frame.epoch.tolist() == [0, 2]


@pytest.mark.parametrize(
    ("meta", "taps", "reason", "match"),
    [
        (
            [2, *META_LOS[1:]],
            None,
            "unknown_label",
            r"part1\.csv, line 3: column 'NLOS' is 2; expected 0 \(LOS\) or 1 \(NLOS\)",
        ),
        (
            [*META_LOS[:14], 32],
            None,
            "unknown_prf",
            r"line 3: column 'PRFR' is 32 MHz; the DW1000 PRF is 16 or 64",
        ),
        (
            [*META_LOS[:2], 1016, *META_LOS[3:]],
            None,
            "fp_index_outside_cir",
            r"line 3: column 'FP_IDX' is 1016, outside the 1016-tap CIR",
        ),
        (
            META_LOS,
            np.r_[cir(9)[:700], -5, cir(9)[701:]],
            "negative_cir_sample",
            r"line 3: column 'CIR700' is -5; the README stores the absolute value",
        ),
    ],
)
def test_bad_values_raise_or_are_counted(tmp_path, meta, taps, reason, match) -> None:
    write_part(tmp_path, 1, [line(META_LOS, 1), line(meta, 9, taps), line(META_NLOS, 2)])
    with pytest.raises(DataValidationError, match=match):
        read_ewine(tmp_path)
    res = read_ewine(tmp_path, errors="skip")
    assert res.counts["skipped"] == {reason: 1}
    assert res.counts["rows"] == 2 and res.frame.epoch.tolist() == [0, 2]


def test_malformed_lines_name_file_line_and_column(tmp_path: Path) -> None:
    write_part(tmp_path, 3, [line(META_LOS, 1), line(META_LOS, 2).replace(",745,", ",x7,", 1)])
    with pytest.raises(
        DataValidationError,
        match=r"uwb_dataset_part3\.csv, line 3: column 'FP_IDX' is 'x7', not a finite number",
    ):
        read_ewine(tmp_path)
    write_part(tmp_path, 3, [line(META_LOS, 1), ",".join(line(META_LOS, 2).split(",")[:-1])])
    with pytest.raises(
        DataValidationError, match=r"part3\.csv, line 3: 1030 fields, the header has 1031"
    ):
        read_ewine(tmp_path)
    header = tmp_path / "dataset" / "uwb_dataset_part3.csv"
    header.write_text(HEADER.replace("RXPACC", "RX_PACC") + "\n" + line(META_LOS, 1) + "\n")
    with pytest.raises(
        DataValidationError, match=r"part3\.csv, line 1: header lacks column 'RXPACC'"
    ):
        read_ewine(tmp_path)


def test_zero_rxpacc_gives_null_levels(tmp_path: Path) -> None:
    meta = [*META_LOS[:9], 0, *META_LOS[10:]]
    write_part(tmp_path, 1, [line(meta, 1)])
    res = read_ewine(tmp_path)
    assert res.counts["level_not_finite"] == 2
    assert res.frame.rx_power_dbm.isna().all() and res.frame.fp_power_dbm.isna().all()


def test_missing_folder_and_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="folder not found"):
        read_ewine(tmp_path / "nope")
    (tmp_path / "dataset").mkdir()
    with pytest.raises(ConfigError, match=r"no uwb_dataset_part<N>\.csv files"):
        read_ewine(tmp_path)
    with pytest.raises(ConfigError, match="errors must be 'raise' or 'skip'"):
        read_ewine(tmp_path, errors="ignore")


def test_power_constants_match_the_device_profile() -> None:
    from uwbml.io.importers.range_only import DW1000_A_DB, DW1000_QUANT_BITS

    formula = get_device("dw1000").power_formula
    assert DW1000_A_DB[64] == formula.a_db and DW1000_QUANT_BITS == formula.quant_bits


def test_a_contract_error_names_the_part_file_and_line(tmp_path: Path) -> None:
    # a negative RANGE passes the line parser (a finite number) but not the contract
    bad = list(META_NLOS)
    bad[1] = -0.5
    path = write_part(tmp_path, 1, [line(META_LOS, 1), "", line(bad, 2)])
    with pytest.raises(DataValidationError, match=rf"{path}, line 4: column 'measured_distance_m': distance -0.5 m"):
        read_ewine(tmp_path)


def test_every_file_is_read_or_listed_with_a_reason(tmp_path: Path) -> None:
    write_part(tmp_path, 1, [line(META_LOS, 1)])
    (tmp_path / "dataset" / "UWB_dataset_part2.csv").write_text(HEADER + "\n")  # case differs
    (tmp_path / "dataset" / "old").mkdir()
    res = read_ewine(tmp_path)
    assert res.counts["files"] == 1
    assert res.counts["files_ignored"] == {"name_case_differs": ["UWB_dataset_part2.csv"], "folder": ["old"]}
