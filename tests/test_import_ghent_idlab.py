"""Tests of the IDLab (Ghent) importer on small files in the dataset's three layouts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uwbml.errors import ConfigError, DataValidationError
from uwbml.io import UNKNOWN_ANCHOR_ID, range_only_datasets, validate_table
from uwbml.io.importers import IMPORTERS
from uwbml.io.importers.ghent_idlab import read_ghent_idlab

ATOL_M = 1e-9  # distances are scaled copies of the file's numbers

IIOT_HEADER = (
    "fp_ampl1,fp_ampl2,fp_ampl3,std_noise,CIRpower,RXPACC,fpindex,RX_power,FP_power,Pd,Pr,"
    "estimated_range,distance_GT,error,label"
)
UNI_HEADER = (
    "fp_ampl1;fp_ampl2;fp_ampl3;std_noise;CIRpower;RXPACC;fpindex;RX_power;FP_power;Pd;Pr;"
    "estimated_range;real_rng;label;location_from;location_to;msid;bias;rng_wo_bias;error;"
    "error_nobias;env;"
)


def iiot_row(est_mm: float, gt_mm: float, label: int, *, fpindex: float, sign: int) -> str:
    """One IIoT line; ``sign`` +1 writes error = est - gt, -1 writes gt - est."""
    err = sign * (est_mm - gt_mm)
    return (
        f"2000,3300,3300,88,17640,1518,{fpindex},-91.3,-111.7,20.4,1.22,"
        f"{est_mm},{gt_mm},{err},{label}"
    )


def uni_row(est: str, real: str, label: int, msid: int, bias: str, err_nobias: str) -> str:
    """One University line (semicolons, decimal commas, trailing semicolon)."""
    return (
        f"1404;1657;1179;36;1125,98;101;743;-80,136;-93,968;13,832;1,17;{est};{real};{label};"
        f"hw;esl;{msid};{bias};0;0;{err_nobias};hwesl;"
    )


def write(folder: Path, name: str, header: str, rows: list[str]) -> Path:
    path = folder / name
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    write(
        tmp_path,
        "features_IIoT_19.csv",
        IIOT_HEADER,
        [
            iiot_row(4485, 4704.247761, 1, fpindex=46350, sign=-1),
            iiot_row(13014, 13186.76537, 0, fpindex=47905, sign=-1),
        ],
    )
    write(
        tmp_path,
        "features_IIoT_20.csv",
        IIOT_HEADER,
        [iiot_row(10786, 10969.411425, 0, fpindex=747.704, sign=+1)],
    )
    write(
        tmp_path,
        "features_university_hw_processed.csv",
        UNI_HEADER,
        [
            uni_row("8,045", "6,269", 1, 0, "0,012", "1,776"),
            uni_row("5,976", "5,987", 0, 19, "-0,0118", "-0,011"),
        ],
    )
    (tmp_path / "meta_IIoT_19.csv").write_text(",channel\n0,1\n")
    (tmp_path / "README.md").write_text("# readme\n")
    return tmp_path


def test_rows_units_and_counts(dataset: Path) -> None:
    res = read_ghent_idlab(dataset)
    df = res.frame
    validate_table(df, source="test")
    assert res.counts == {
        "files": 3,
        "lines": 5,
        "rows": 5,
        "error_sign": {
            "features_IIoT_19.csv": "true_minus_measured",
            "features_IIoT_20.csv": "measured_minus_true",
            "features_university_hw_processed.csv": "measured_minus_true",
        },
        "error_sign_flipped_rows": 2,
        "fp_index_format": {
            "features_IIoT_19.csv": "q10.6",
            "features_IIoT_20.csv": "taps",
            "features_university_hw_processed.csv": "taps",
        },
        "distance_unit": {
            "features_IIoT_19.csv": "mm",
            "features_IIoT_20.csv": "mm",
            "features_university_hw_processed.csv": "m",
        },
        "skipped": {"meta_file": 1, "other_file": 1},
        "files_ignored": {"meta_file": ["meta_IIoT_19.csv"], "other_file": ["README.md"]},
    }
    # mm -> m for IIoT, metres with a decimal comma for University
    np.testing.assert_allclose(
        df.measured_distance_m, [4.485, 13.014, 10.786, 8.045, 5.976], atol=ATOL_M
    )
    np.testing.assert_allclose(
        df.true_distance_m, [4.704247761, 13.18676537, 10.969411425, 6.269, 5.987], atol=ATOL_M
    )
    assert df.los.tolist() == [False, True, True, False, True]
    assert df.condition.tolist() == ["nlos", "los", "los", "nlos", "los"]
    # Q10.6 register / 64 in IIoT_19, taps as given elsewhere
    np.testing.assert_allclose(df.fp_index, [46350 / 64, 47905 / 64, 747.704, 743, 743], rtol=1e-6)
    np.testing.assert_allclose(df.rx_power_dbm, [-91.3, -91.3, -91.3, -80.136, -80.136], rtol=1e-6)
    np.testing.assert_allclose(df.fp_power_dbm.iloc[3], -93.968, rtol=1e-6)
    np.testing.assert_allclose(df.noise_std, [88, 88, 88, 36, 36])
    assert df.diag.iloc[0] == {
        "FP_AMPL1": 2000.0,
        "FP_AMPL2": 3300.0,
        "FP_AMPL3": 3300.0,
        "STD_NOISE": 88.0,
        "CIR_PWR": 17640.0,
        "RXPACC": 1518.0,
    }
    assert (
        df.diag.iloc[4]["bias"] == pytest.approx(-0.0118) and df.diag.iloc[4]["CIR_PWR"] == 1125.98
    )


def test_sessions_and_range_only(dataset: Path) -> None:
    df = read_ghent_idlab(dataset).frame
    assert df.session.tolist() == [
        "IIoT_19",
        "IIoT_19",
        "IIoT_20",
        "university_hw_processed/hw-esl/ms0",
        "university_hw_processed/hw-esl/ms19",
    ]
    assert df.epoch.tolist() == [0, 1, 0, 0, 1]
    assert range_only_datasets(df) == {"ghent_idlab"}
    assert df.time_s.isna().all() and (df.anchor_id == UNKNOWN_ANCHOR_ID).all()
    assert not {"Pd", "Pr", "error"} & set(df.columns)


def test_error_that_fits_neither_sign(dataset: Path) -> None:
    path = dataset / "features_IIoT_20.csv"
    rows = [
        iiot_row(10786, 10969.411425, 0, fpindex=747.704, sign=+1),
        iiot_row(10801, 10969.411425, 0, fpindex=745.584, sign=+1).replace("-168.411425", "-100.0"),
    ]
    write(dataset, path.name, IIOT_HEADER, rows)
    with pytest.raises(
        DataValidationError,
        match=r"features_IIoT_20\.csv, line 3: column 'error' is -100 but "
        r"estimated_range - distance_GT is -168\.411.*use measured_minus_true",
    ):
        read_ghent_idlab(dataset)
    res = IMPORTERS["ghent_idlab"](dataset)
    assert res.counts["skipped"]["error_disagrees"] == 1 and res.counts["rows"] == 5


def test_mixed_fp_index_format_and_bad_label(tmp_path: Path) -> None:
    rows = [
        iiot_row(4485, 4704.25, 1, fpindex=46350, sign=-1),
        iiot_row(4490, 4704.25, 1, fpindex=46442, sign=-1),
        iiot_row(4504, 4704.25, 1, fpindex=727.1, sign=-1),
    ]
    write(tmp_path, "features_IIoT_19.csv", IIOT_HEADER, rows)
    with pytest.raises(
        DataValidationError,
        match=r"line 4: column 'fpindex' is 727\.1, but the file's other rows hold Q10\.6",
    ):
        read_ghent_idlab(tmp_path)
    res = read_ghent_idlab(tmp_path, errors="skip")
    assert res.counts["skipped"] == {"fp_index_format": 1} and res.counts["rows"] == 2
    write(tmp_path, "features_IIoT_19.csv", IIOT_HEADER, [rows[0], rows[1][:-1] + "2"])
    with pytest.raises(DataValidationError, match=r"line 3: column 'label' is 2; expected 0"):
        read_ghent_idlab(tmp_path)


def test_malformed_files(tmp_path: Path) -> None:
    write(tmp_path, "features_x.csv", "a,b,c", ["1,2,3"])
    with pytest.raises(DataValidationError, match=r"features_x\.csv, line 1: unknown layout"):
        read_ghent_idlab(tmp_path)
    write(tmp_path, "features_x.csv", UNI_HEADER, [uni_row("8;045", "6,269", 1, 0, "0", "1,776")])
    with pytest.raises(DataValidationError, match=r"line 2: 24 fields, the header has 23"):
        read_ghent_idlab(tmp_path)
    write(tmp_path, "features_x.csv", UNI_HEADER, [uni_row("8,0x5", "6,269", 1, 0, "0", "1,776")])
    with pytest.raises(
        DataValidationError, match=r"line 2: column 'estimated_range' is '8,0x5', not a finite"
    ):
        read_ghent_idlab(tmp_path)
    (tmp_path / "features_x.csv").unlink()
    with pytest.raises(ConfigError, match=r"no features_\*\.csv files"):
        read_ghent_idlab(tmp_path)


def test_a_contract_error_names_the_features_file_and_line(tmp_path: Path) -> None:
    path = write(tmp_path, "features_x.csv", UNI_HEADER,
                 [uni_row("8,045", "6,269", 1, 0, "0", "1,776"), "", uni_row("-1,5", "6,269", 1, 0, "0", "1,776")])
    with pytest.raises(DataValidationError, match=rf"{path}, line 4: column 'estimated_range' / 'real_rng' is -1.5"):
        read_ghent_idlab(tmp_path)


def test_every_file_is_read_or_listed_with_a_reason(dataset: Path) -> None:
    write(dataset, "Features_IIoT_21.csv", IIOT_HEADER, [])  # case differs: listed, not read
    (dataset / "plots").mkdir()
    res = read_ghent_idlab(dataset)
    assert res.counts["files"] == 3
    assert res.counts["files_ignored"] == {"meta_file": ["meta_IIoT_19.csv"], "other_file": ["README.md"],
                                           "name_case_differs": ["Features_IIoT_21.csv"], "folder": ["plots"]}
