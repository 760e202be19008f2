"""Tests of the Sang et al. (cliansang) LOS/NLOS/MP importer on small files in its layout."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from uwbml.errors import ConfigError, DataValidationError
from uwbml.io import range_only_datasets, validate_table
from uwbml.io.importers import IMPORTERS
from uwbml.io.importers.cliansang import COLUMNS, read_cliansang

HEADER = ",".join(COLUMNS)
A_DB = {64: 121.74, 16: 113.77}  # DW1000 UM 4.7.1/4.7.2
ATOL_DB = 1e-4  # levels are float32 in the contract


def levels(amps: tuple, cir: float, n: float, prf: int = 64) -> tuple[float, float]:
    """(RX, FP) dBm, UM 4.7.2 / 4.7.1 written out here, independently of the importer."""
    rx = 10 * math.log10(cir * 2**17 / n**2) - A_DB[prf]
    fp = 10 * math.log10(sum(a * a for a in amps) / n**2) - A_DB[prf]
    return rx, fp


def row(dist, label, *, amps=(2200, 2300, 2250), cir=330, n=122, swapped=True, prf=64, fp_col=None):
    """One line; ``swapped`` writes the levels as the published files do (RSS_CIR = FP level)."""
    rx, fp = levels(amps, cir, n, prf)
    rss_cir, rss_fp = (fp, rx) if swapped else (rx, fp)
    if fp_col is not None:
        rss_fp = fp_col
    return (
        f"{dist},47600,{amps[0]},{amps[1]},{amps[2]},{cir},12,300,{n},"
        f"{rss_cir!r},{rss_fp!r},{rss_fp - rss_cir!r},{label}"
    )


def write(path: Path, rows: list[str], header: str = HEADER) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    test = tmp_path / "uwb_raw_test_dataset_diff_scen"
    write(test / "balanced.txt", [row(5.36, 1), row(7.87, 2, amps=(1262, 1281, 748)), row(2.1, 3)])
    as_named_prf16 = row(3.5, 1, swapped=False, prf=16, n=1000)
    write(test / "imbalanced.txt", [as_named_prf16, as_named_prf16])
    (test / "ReadMe.txt").write_text("Labels are classified as follows:\nLOS ==1;\n")
    (tmp_path / "src.py").write_text("print()\n")  # not a .txt/.csv: not a candidate
    return tmp_path


def test_rows_levels_and_counts(dataset: Path) -> None:
    res = read_cliansang(dataset)
    df = res.frame
    validate_table(df, source="test")
    assert res.counts == {
        "files": 2,
        "lines": 5,
        "rows": 5,
        "duplicate_rows": 1,  # the second line of imbalanced.txt repeats the first
        "level_columns": {"balanced.txt": "swapped", "imbalanced.txt": "as_named"},
        "prf_mhz": {"balanced.txt": 64, "imbalanced.txt": 16},
        "skipped": {"not_txt_or_csv": 1, "not_a_data_file": 1},
        "files_ignored": {"not_txt_or_csv": ["src.py"], "not_a_data_file": ["uwb_raw_test_dataset_diff_scen/ReadMe.txt"]},
    }
    rx, fp = levels((2200, 2300, 2250), 330, 122)
    np.testing.assert_allclose(df.rx_power_dbm.iloc[0], rx, atol=ATOL_DB)
    np.testing.assert_allclose(df.fp_power_dbm.iloc[0], fp, atol=ATOL_DB)
    assert (df.fp_power_dbm <= df.rx_power_dbm + 1.0).all()
    rx16, fp16 = levels((2200, 2300, 2250), 330, 1000, prf=16)
    np.testing.assert_allclose(df.rx_power_dbm.iloc[4], rx16, atol=ATOL_DB)
    np.testing.assert_allclose(df.fp_power_dbm.iloc[4], fp16, atol=ATOL_DB)
    np.testing.assert_allclose(df.measured_distance_m, [5.36, 7.87, 2.1, 3.5, 3.5])
    np.testing.assert_allclose(df.fp_index, 47600 / 64)
    np.testing.assert_allclose(df.noise_std, 12)
    assert df.diag.iloc[0] == {
        "FP_AMPL1": 2200.0,
        "FP_AMPL2": 2300.0,
        "FP_AMPL3": 2250.0,
        "CIR_PWR": 330.0,
        "STD_NOISE": 12.0,
        "MAX_NOISE": 300.0,
        "RXPACC": 122.0,
        "FP_INDEX": 47600.0,
    }


def test_labels_sessions_and_range_only(dataset: Path) -> None:
    df = read_cliansang(dataset).frame
    assert df.condition.tolist() == ["los", "nlos", "multipath", "los", "los"]
    assert df.los.tolist()[:2] == [True, False] and df.los.isna().tolist()[2]  # MP: unknown
    assert df.session.unique().tolist() == [
        "uwb_raw_test_dataset_diff_scen/balanced",
        "uwb_raw_test_dataset_diff_scen/imbalanced",
    ]
    assert df.epoch.tolist() == [0, 1, 2, 0, 1]
    assert range_only_datasets(df) == {"cliansang"}
    assert df.time_s.isna().all() and "true_distance_m" not in df.columns


def test_fp_level_above_rx_level(tmp_path: Path) -> None:
    rx, _ = levels((2200, 2300, 2250), 330, 122)
    # levels that the registers reproduce, but an FP level far above RX: a row to refuse
    bad = row(4.0, 1, amps=(9000, 9000, 9000), cir=330, n=122, swapped=False)
    write(tmp_path / "d.txt", [row(5.36, 1, swapped=False), bad])
    with pytest.raises(
        DataValidationError,
        match=r"d\.txt, line 3: the first-path level \('RSS_FP', -7\d\.\d\d dBm\) exceeds the "
        r"received level \('RSS_CIR', -87\.\d\d dBm\) by more than 1 dB",
    ):
        read_cliansang(tmp_path)
    res = IMPORTERS["cliansang"](tmp_path)
    assert res.counts["skipped"] == {"fp_level_above_rx_level": 1} and res.counts["rows"] == 1
    assert read_cliansang(tmp_path, fp_excess_tol_db=30.0).counts["rows"] == 2
    np.testing.assert_allclose(res.frame.rx_power_dbm, rx, atol=ATOL_DB)


def test_levels_that_disagree_with_the_registers(tmp_path: Path) -> None:
    write(tmp_path / "d.txt", [row(5.36, 1), row(5.0, 1), row(6.0, 2, fp_col=-70.0)])
    with pytest.raises(
        DataValidationError,
        match=r"d\.txt, line 4: columns 'RSS_CIR' / 'RSS_FP' are -9\d\.\d{3} / -70\.000 dBm, "
        r"which the registers .* do not reproduce within 0\.01 dB; the file's other rows hold "
        r"RX in 'RSS_FP' and FP in 'RSS_CIR'",
    ):
        read_cliansang(tmp_path)
    res = read_cliansang(tmp_path, errors="skip")
    assert res.counts["skipped"] == {"level_disagrees_with_registers": 1}


@pytest.mark.parametrize(
    ("line", "reason", "match"),
    [
        (row(5.0, 4), "unknown_label", r"line 3: column 'Label' is 4; expected 1 \(LOS\)"),
        (row(-1.0, 1), "negative_distance", r"line 3: column 'Dist' is -1; a range cannot"),
        (
            row(5.0, 1).replace(",47600,", ",65100,"),
            "fp_index_outside_cir",
            r"line 3: column 'FP' is 65100; as Q10\.6 that is outside",
        ),
        (
            row(5.0, 1).replace(",12,300,", ",1a,300,"),
            "non_numeric_field",
            r"column 'stdN' is '1a'",
        ),
        (row(5.0, 1) + ",7", "wrong_field_count", r"line 3: 14 fields, the header has 13"),
    ],
)
def test_malformed_rows(tmp_path: Path, line: str, reason: str, match: str) -> None:
    write(tmp_path / "d.csv", [row(5.36, 1), line, row(2.0, 2)])
    with pytest.raises(DataValidationError, match=match):
        read_cliansang(tmp_path)
    res = read_cliansang(tmp_path, errors="skip")
    assert res.counts["skipped"] == {reason: 1}
    assert res.frame.epoch.tolist() == [0, 2]


def test_no_data_file(tmp_path: Path) -> None:
    write(tmp_path / "ReadMe.txt", ["LOS == 1"], header="Labels are classified as follows:")
    with pytest.raises(ConfigError, match="no .txt / .csv file with the header Dist,FP"):
        read_cliansang(tmp_path)
    with pytest.raises(ConfigError, match="fp_excess_tol_db must be >= 0 dB"):
        read_cliansang(tmp_path, fp_excess_tol_db=-1)


def test_a_contract_error_names_the_file_and_line(tmp_path: Path) -> None:
    path = write(tmp_path / "d.csv", [row(5.36, 1), "", row(-2.0, 2)])  # a negative Dist
    with pytest.raises(DataValidationError, match=rf"{path}, line 4: column 'Dist' is -2; a range cannot be negative"):
        read_cliansang(tmp_path)


def test_every_file_is_read_or_listed_with_a_reason(tmp_path: Path) -> None:
    write(tmp_path / "d.csv", [row(5.36, 1)])
    write(tmp_path / "e.CSV", [row(5.36, 1)])  # extension case differs: listed, not read
    write(tmp_path / ".git" / "f.csv", [row(5.36, 1)])
    res = read_cliansang(tmp_path)
    assert res.counts["files"] == 1
    assert res.counts["files_ignored"] == {"extension_case_differs": ["e.CSV"], "hidden": [".git/f.csv"]}
