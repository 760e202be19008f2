"""Tests of the Hanyang 2025 static importer on synthetic excerpts in the file format."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import require_data

from uwbml.errors import ConfigError, DataValidationError
from uwbml.io import validate_table
from uwbml.io.importers.hanyang2025 import (
    STATIC_COLUMNS,
    read_hanyang2025_dynamic,
    read_hanyang2025_static,
)

HEADER = ",".join(STATIC_COLUMNS)
SUMMARY = [
    "Distance Mean,10.07",
    "Distance Std,0.02",
    "RSSI(dBm) Mean,-79.5",
    "RSSI(dBm) Std,0.3",
    "RSSI_fp(dBm) Mean,-80.7",
    "RSSI_fp(dBm) Std,0.2",
]


def _row(t: float, dist: float, anchor: str = "12.0") -> str:
    # timestamp .. Distance, Channel, FP amps, growth, RXPACC, noise, RSSI, RSSI_fp, rtds, ts, id
    return (
        f"{t},6642,6640,1236.0,{dist},5.0,14808.0,14198.0,9559.0,6759,230.0,48.0,"
        f"-79.5,-81.03,72110257.0,72105904.0,-1482294179.0,-1554404436.0,-1156469637.0,"
        f"-1228575541.0,{anchor}"
    )


def _write(root: Path, cond: str, height: str, name: str, lines: list[str]) -> Path:
    path = root / "Static_measurements" / cond / f"height_{height}cm" / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    _write(
        tmp_path, "LOS", "150.0", "10m.csv", [HEADER, _row(1.0, 10.05), _row(1.1, 10.02)] + SUMMARY
    )
    _write(
        tmp_path, "NLOS", "50.0", "4m.csv", [HEADER, _row(2.0, 4.5), "", _row(2.1, 4.4)] + SUMMARY
    )
    _write(tmp_path, "NLOS", "50.0", "60m.csv", [HEADER])  # header only
    return tmp_path


def test_rows_geometry_and_counts(dataset: Path) -> None:
    res = read_hanyang2025_static(dataset, progress=True)
    df = res.frame
    validate_table(df, source="test")
    assert res.counts == {
        "files_ignored": {},
        "files": 3,
        "header_only_files": 1,
        "rows": 4,
        "summary_lines_dropped": 12,
        "skipped": {"blank_line": 1},
    }
    los = df[df.condition == "los"]
    assert los.session.unique().tolist() == ["static/LOS/height_150.0cm/10m"]
    assert los.los.all() and not df[df.condition == "nlos"].los.any()
    # CARD.md: true = sqrt(D**2 + ((H - 100) / 100)**2)
    np.testing.assert_allclose(los.true_distance_m, math.sqrt(10**2 + 0.5**2), rtol=1e-12)
    nlos = df[df.condition == "nlos"]
    np.testing.assert_allclose(nlos.true_distance_m, math.sqrt(4**2 + 0.5**2), rtol=1e-12)
    # the stored positions give the same distance
    d = np.sqrt(
        (df.tag_x_m - df.anchor_x_m) ** 2
        + (df.tag_y_m - df.anchor_y_m) ** 2
        + (df.tag_z_m - df.anchor_z_m) ** 2
    )
    np.testing.assert_allclose(d, df.true_distance_m, rtol=1e-12)
    np.testing.assert_allclose(los.anchor_z_m, 1.5)
    np.testing.assert_allclose(df.tag_z_m, 1.0)
    assert df.epoch.tolist() == [0, 1, 0, 1]
    assert df.anchor_id.unique().tolist() == ["12"]
    assert (df.device == "dw1000").all() and (df.dataset == "hanyang2025").all()
    np.testing.assert_allclose(df.measured_distance_m, [10.05, 10.02, 4.5, 4.4])
    np.testing.assert_allclose(df.rx_power_dbm, -79.5, rtol=1e-6)
    np.testing.assert_allclose(df.fp_power_dbm, -81.03, rtol=1e-6)
    np.testing.assert_allclose(df.noise_std, 48.0)
    diag = df.diag.iloc[0]
    assert diag["FirstPathAmp1"] == 14808.0 and diag["FirstPathAmp3"] == 9559.0
    assert diag["Rx Preamble Count"] == 230.0
    assert diag["rtd_init"] == 72110257.0 and diag["rtd_resp"] == 72105904.0
    assert "cir_re" not in df.columns


def test_accepts_static_folder_as_root(dataset: Path) -> None:
    assert len(read_hanyang2025_static(dataset / "Static_measurements").frame) == 4


def test_non_numeric_field_raises_with_file_and_line(tmp_path: Path) -> None:
    _write(
        tmp_path,
        "LOS",
        "100.0",
        "2m.csv",
        [HEADER, _row(1.0, 2.0), _row(1.1, 2.0, "anchor_id: 12")],
    )
    with pytest.raises(DataValidationError, match=r"2m\.csv, line 3: field 'anchor_id'"):
        read_hanyang2025_static(tmp_path)


def test_wrong_field_count_raises(tmp_path: Path) -> None:
    _write(tmp_path, "LOS", "100.0", "2m.csv", [HEADER, _row(1.0, 2.0), "\x00\x00"])
    with pytest.raises(DataValidationError, match=r"2m\.csv, line 3: 1 fields, the header has 21"):
        read_hanyang2025_static(tmp_path)


def test_skip_mode_counts_corrupted_lines(tmp_path: Path) -> None:
    lines = [HEADER, _row(1.0, 2.0), _row(1.1, 2.0, "anchor_id: 12"), "\x00\x00", _row(1.2, 2.1)]
    _write(tmp_path, "LOS", "100.0", "2m.csv", lines + SUMMARY)
    res = read_hanyang2025_static(tmp_path, errors="skip")
    assert res.counts["rows"] == 2
    assert res.counts["skipped"] == {"non_numeric_field": 1, "wrong_field_count": 1}
    assert res.counts["summary_lines_dropped"] == 6


def test_missing_column_raises(tmp_path: Path) -> None:
    header = HEADER.replace(",RSSI_fp(dBm)", "")
    _write(tmp_path, "LOS", "100.0", "2m.csv", [header])
    with pytest.raises(
        DataValidationError, match=r"2m\.csv, line 1: header lacks column 'RSSI_fp\(dBm\)'"
    ):
        read_hanyang2025_static(tmp_path)


def test_bad_path_and_root_and_mode(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no Static_measurements/LOS"):
        read_hanyang2025_static(tmp_path)
    with pytest.raises(ConfigError, match="errors must be 'raise' or 'skip'"):
        read_hanyang2025_static(tmp_path, errors="ignore")  # type: ignore[arg-type]
    (tmp_path / "Static_measurements" / "LOS").mkdir(parents=True)
    with pytest.raises(ConfigError, match="no height_<H>cm/<D>m.csv files"):
        read_hanyang2025_static(tmp_path)
    _write(tmp_path, "LOS", "100.0", "2m.csv", [HEADER])
    with pytest.raises(DataValidationError, match="every file holds only a header"):
        read_hanyang2025_static(tmp_path)


def test_real_static_data() -> None:
    require_data("hanyang2025", "Static_measurements", what="hanyang2025 static data")
    folder = require_data("hanyang2025")
    # the shared copy holds a few corrupted serial-log lines: skip and count them
    res = read_hanyang2025_static(folder, errors="skip")
    df = res.frame
    assert len(df) > 0 and res.counts["rows"] == len(df)
    validate_table(df, source=str(folder))
    assert res.counts["summary_lines_dropped"] > 0
    # CARD.md: six summary lines per complete file (a truncated file has none)
    n_data_files = res.counts["files"] - res.counts["header_only_files"]
    assert res.counts["summary_lines_dropped"] % 6 == 0
    assert 0.9 * 6 * n_data_files <= res.counts["summary_lines_dropped"] <= 6 * n_data_files
    err = (df.measured_distance_m - df.true_distance_m).abs()
    # CARD.md reports LOS RMSE about 0.24 m; a broken geometry rule gives metres
    assert err[df.los].median() < 0.3
    assert set(df.condition) == {"los", "nlos"}


# ---- dynamic runs ----------------------------------------------------------------
ANCHORS = {
    "3": (2.5775, 0.87, 1.97),
    "5": (2.5775, -0.87, 1.97),
    "9": (2.5775, -0.87, 0.5),
    "12": (0.69, 0.87, 0.5),
}
RANGE_HEADER = "%time,field.stamp,field.id,field.x,field.y,field.z,field.distanceFromTag,field.rssi,field.rssi_fp"
T0_NS = 1_734_501_485_000_000_000
YAW, SHIFT = 0.03, np.array([0.2, -0.1, 1.0])  # the RTK -> anchor frame the fit must find


def _tag_in_anchor_frame(t_s: np.ndarray) -> np.ndarray:
    return np.column_stack(
        [-3.0 + 0.5 * t_s, -4.0 + 2.0 * np.sin(0.3 * t_s), np.full_like(t_s, 1.0)]
    )


def _write_case(root: Path, cond: str = "LOS", mirror: bool = False) -> Path:
    case = root / "Dynamic_measurements" / cond / "Trajectory_A" / "Case_1"
    case.mkdir(parents=True)
    tt = np.arange(0.0, 20.0, 0.125)
    tag = _tag_in_anchor_frame(tt) - SHIFT
    c, s = np.cos(-YAW), np.sin(-YAW)
    traj = np.column_stack(
        [c * tag[:, 0] - s * tag[:, 1], s * tag[:, 0] + c * tag[:, 1], tag[:, 2]]
    )
    if mirror:
        traj[:, 1] *= -1
    lines = ["timestamp,x,y,z,heading_degrees"] + [
        f"{T0_NS + t * 1e9:.16e},{x:.17g},{y:.17g},{z:.17g},0.0"
        for t, (x, y, z) in zip(tt, traj, strict=True)
    ]
    (case / "trajectory.csv").write_text("\n".join(lines) + "\n")
    rng = np.random.default_rng(0)
    for k, (aid, pos) in enumerate(ANCHORS.items()):
        tr = np.arange(0.1, 19.9, 0.1) + 0.001 * k
        tr = np.append(tr, 25.0)  # one range after the trajectory ends
        d = np.linalg.norm(_tag_in_anchor_frame(tr) - np.array(pos), axis=1)
        d += rng.normal(0.0, 0.02, d.size)  # 2 cm noise: the fit must still find the frame
        rows = [
            f"{T0_NS + int(t * 1e9) + 5000},{T0_NS + int(t * 1e9)},{aid},{pos[0]},{pos[1]},{pos[2]},{r:.17g},-80.0,-81.5"
            for t, r in zip(tr, d, strict=True)
        ]
        (case / f"A{aid}.csv").write_text("\n".join([RANGE_HEADER, *rows]) + "\n")
    return case


@pytest.mark.parametrize("mirror", [False, True])
def test_dynamic_fits_frame_and_joins_trajectory(tmp_path: Path, mirror: bool) -> None:
    _write_case(tmp_path, mirror=mirror)
    res = read_hanyang2025_dynamic(tmp_path)
    df = res.frame
    validate_table(df, source="test")
    assert res.counts["skipped"] == {"outside_trajectory": 4}
    assert res.counts["ranges"] == 4 * 199 and res.counts["rows"] == len(df) == 4 * 198
    fit = res.counts["frames"]["LOS/Trajectory_A/Case_1"]
    assert fit["mirror_y"] is mirror
    # 2 cm range noise over ~800 ranges: parameters within a few mm / mrad
    assert abs(fit["yaw_rad"] - YAW) < 5e-3
    np.testing.assert_allclose([fit["tx_m"], fit["ty_m"], fit["tz_m"]], SHIFT, atol=0.02)
    truth = _tag_in_anchor_frame(df.time_s.to_numpy() - T0_NS / 1e9)
    np.testing.assert_allclose(df[["tag_x_m", "tag_y_m", "tag_z_m"]], truth, atol=0.03)
    err = df.measured_distance_m - df.true_distance_m
    assert err.abs().median() < 0.03
    assert df.session.unique().tolist() == ["dynamic/LOS/Trajectory_A/Case_1"]
    # four anchors per cycle, 1 ms apart, share an epoch
    assert df.groupby("epoch").size().eq(4).all() and df.epoch.nunique() == 198
    assert set(df.anchor_id) == set(ANCHORS) and df.los.all()


def test_dynamic_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"no Dynamic_measurements/\{LOS,NLOS\}"):
        read_hanyang2025_dynamic(tmp_path)
    case = _write_case(tmp_path, cond="NLOS")
    a3 = case / "A3.csv"
    lines = a3.read_text().splitlines()
    lines[4] = lines[4].replace(",-80.0,", ",-8O.0,")
    a3.write_text("\n".join(lines) + "\n")
    with pytest.raises(
        DataValidationError, match=r"A3\.csv: column 'field.rssi', line 5: value '-8O.0'"
    ):
        read_hanyang2025_dynamic(tmp_path)
    a3.write_text(RANGE_HEADER.replace(",field.rssi_fp", "") + "\n")
    with pytest.raises(
        DataValidationError, match=r"A3\.csv, line 1: header lacks column 'field.rssi_fp'"
    ):
        read_hanyang2025_dynamic(tmp_path)
    (case / "trajectory.csv").unlink()
    with pytest.raises(DataValidationError, match="no trajectory.csv"):
        read_hanyang2025_dynamic(tmp_path)


def test_dynamic_contract_error_names_the_range_file_and_line(tmp_path: Path) -> None:
    case = _write_case(tmp_path)
    a5 = case / "A5.csv"
    lines = a5.read_text().splitlines()
    f = lines[7].split(",")
    f[6] = "-" + f[6]  # a negative distanceFromTag: a number, but no range
    lines[7] = ",".join(f)
    a5.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataValidationError, match=rf"{a5}, line 8: column 'measured_distance_m': distance -"):
        read_hanyang2025_dynamic(tmp_path)


def test_dynamic_lists_every_file_it_does_not_read(tmp_path: Path) -> None:
    case = _write_case(tmp_path)
    (case / "A5 (1).csv").write_text((case / "A5.csv").read_text())  # a copy: listed, not read twice
    (case / "notes.txt").write_text("x")
    (tmp_path / "Dynamic_measurements" / "nlos" / "Trajectory_B" / "Case_1").mkdir(parents=True)
    (tmp_path / "Dynamic_measurements" / "nlos" / "Trajectory_B" / "Case_1" / "A3.csv").write_text("x")
    res = read_hanyang2025_dynamic(tmp_path)
    assert res.counts["files_ignored"] == {
        "not_trajectory.csv_or_A<id>.csv": ["LOS/Trajectory_A/Case_1/A5 (1).csv", "LOS/Trajectory_A/Case_1/notes.txt"],
        "condition_folder_case_differs": ["nlos/Trajectory_B/Case_1/A3.csv"],
    }
    assert res.counts["ranges"] == 4 * 199


def test_real_dynamic_data() -> None:
    require_data("hanyang2025", "Dynamic_measurements", what="hanyang2025 dynamic data")
    folder = require_data("hanyang2025")
    res = read_hanyang2025_dynamic(folder)
    df = res.frame
    assert len(df) > 0
    validate_table(df, source=str(folder))
    for session, fit in res.counts["frames"].items():
        # CARD.md: verify the frame by fitting; a wrong frame leaves metre-level residuals
        assert fit["median_abs_residual_m"] < 0.3, session
    los = df[df.los]
    assert (los.measured_distance_m - los.true_distance_m).abs().median() < 0.3


def test_every_file_is_read_or_ignored_with_a_reason(dataset: Path) -> None:
    """Issue 16: names off the pattern used to vanish without a count."""
    _write(dataset, "LOS", "150.0", "4m.CSV", [HEADER])
    _write(dataset, "LOS", "150.0", "6m (1).csv", [HEADER])
    (dataset / "Static_measurements" / "nlos" / "height_50.0cm").mkdir(parents=True)
    (dataset / "Static_measurements" / "nlos" / "height_50.0cm" / "8m.csv").write_text(HEADER + "\n")
    (dataset / "Static_measurements" / "LOS" / "Height_75cm").mkdir()
    (dataset / "Static_measurements" / "LOS" / "Height_75cm" / "2m.csv").write_text(HEADER + "\n")
    res = read_hanyang2025_static(dataset)
    ign = res.counts["files_ignored"]
    assert ign["name_not_<D>m.csv"] == ["LOS/height_150.0cm/4m.CSV", "LOS/height_150.0cm/6m (1).csv"]
    assert ign["condition_folder_case_differs"] == ["nlos/height_50.0cm/8m.csv"]
    assert ign["folder_not_height_<H>cm"] == ["LOS/Height_75cm/2m.csv"]
    assert res.counts["files"] == 3  # the three well-named files, as before


def test_a_value_the_contract_refuses_names_the_csv_not_the_folder(tmp_path: Path) -> None:
    """Issue 16: a negative Distance used to be reported against the Static_measurements folder."""
    _write(tmp_path, "LOS", "100.0", "4m.csv", [HEADER, _row(1.0, 4.0)])
    _write(tmp_path, "LOS", "100.0", "6m.csv", [HEADER, _row(1.0, 6.0), _row(1.1, -6.0)])
    with pytest.raises(DataValidationError, match=r"height_100.0cm/6m\.csv"):
        read_hanyang2025_static(tmp_path)
