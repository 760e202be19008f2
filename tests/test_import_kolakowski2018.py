"""Tests of the Kolakowski 2018 DecaRanging importer.

The synthetic logs below copy the line shapes of the published files (CRLF
line ends, the ``RX E\\0`` error header) with made-up values; no third-party
data is stored in the repository.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import require_data

from uwbml.errors import DataValidationError
from uwbml.io import validate_table
from uwbml.io.importers import IMPORTERS, read_kolakowski2018
from uwbml.io.importers.kolakowski2018 import CIR_PERIOD_NS, RX_TIME_WRAP_S

N_TAPS = 1016
ATOL_M = 1e-9  # distances are copied from text, only float rounding may differ


def cir_lines(seed: int) -> list[str]:
    re_im = np.arange(N_TAPS * 2).reshape(N_TAPS, 2) - 700 + seed * 10
    return [f"{a}, {b}" for a, b in re_im]


def frame(code: str, seq: str, rx_time: float, hlp: float, psc: int, rsl: str, seed: int):
    return [
        f"{code} {seq} Rx time = {rx_time:.15e} 953B8FDBD7",
        "",
        f"{code} {seq} Rx time(un) = {rx_time:.15e} 953B901800",
        "",
        "txdly 4045 rxdly 4045",
        "RX DATA: 41cc4bcade35fa375e20320610c2fa375e2037061021dc2e",
        "",
        f"RX OK WInd(0735), HLP({hlp:09.4f}), PSC({psc:04d}), SLP(0000.0000), "
        "RC(0095 3B8FDBD7), DCR(0), DCI(0), NTH(077A), T(83BD), "
        f"RSL({rsl}), FSL(-081.7507), RSMPL(31)",
        f"Accum Len {N_TAPS}",
        *cir_lines(seed),
        "",
    ]


def tx():
    return [
        "TX Frame TimeStamp Raw  = 97 76DA1A45",
        "   Adding Antenna Delay = 0097 76DA1A45",
        "05 Tx time = 1.018088420781062e+001",
        "",
    ]


def tof(dist_raw: float, bias: float = -0.09):
    return [
        f"Anchor ToF: 8.986 ns Dist: {dist_raw - bias:.6f} m DistRaw: {dist_raw:.6f} m "
        f"DistScal: {dist_raw:.6f} m Bias: {bias:.3f} m ClockOffset: 1.814 ppm",
        "",
        "Ra  000000023b4a86af Db 000000023b4a3e6e",
        "",
        "Ra1  539.597731 Db1 250.118940  ns",
        "",
        "Rb  00000002f9b76319 Da 00000002f9b7b951",
        "",
        "Rb1  49999371.384841 Da1 49999716.812525  ns",
        "",
    ]


HEADER = [
    "File:20180108-115817_DecaWaveAllAccum.log, created by DecaRanging MP Version 3.05",
    "Mode: 2, Chan 2, Code 9, PRF 64, Plength 1024, DataRate 1, PAC 2, ic:1000fa35, antdl:808A",
    "",
]


def synthetic_log() -> list[str]:
    """Two exchanges; the second crosses the 40-bit clock wrap and has an RX error frame."""
    return [
        *HEADER,
        # a range whose exchange began before the log did: no frame, skipped
        *tof(9.0),
        *frame("21", "4B", 10.0, 745.3125, 274, "-078.9641", seed=1),
        *tx(),
        *frame("29", "4C", 10.35, 751.2969, 288, "-078.7609", seed=2),
        *tof(2.603148),
        "RX E\x00 WInd(0735), PSC(0264), CE(0000), RSE(0000), HE(0000), STO(0001), FFE(0000), "
        "T(82BE), RSL(-078.4136), FSL(-081.8368), RSMPL(34)",
        f"Accum Len {N_TAPS}",
        *cir_lines(3),
        "",
        *frame("21", "4E", 17.0, 748.9688, 287, "-001.#INF", seed=4),
        *tx(),
        *frame("29", "4F", 0.5, 747.2188, 287, "-078.9308", seed=5),  # clock wrapped
        *tof(2.7),
        *frame("21", "51", 1.5, 746.0, 280, "-079.0", seed=6),  # no range follows
    ]


def write_dataset(root: Path, log: list[str], *, pairs: str = "1,1,1\n", stem: str = "1") -> Path:
    results = root / "results"
    results.mkdir(parents=True, exist_ok=True)
    (results / "pairs.csv").write_text("file_number,anchor_location,tag_location\n" + pairs)
    (results / "anchors.csv").write_text("location,x,y\n1,7.76,8.1\n2,7.76,6.79\n")
    (results / "tags.csv").write_text("location,x,y\n1,7.87,5.61\n")
    (results / "labels.csv").write_text("file_id,label\n1,LOS\n2,NDP NLOS\n")
    path = results / f"{stem}.log"
    path.write_bytes("\r\n".join(log).encode("latin-1") + b"\r\n")
    return path


def line_of(log: list[str], prefix: str, nth: int = 0) -> int:
    """1-based line number of the nth line starting with prefix."""
    hits = [k + 1 for k, text in enumerate(log) if text.startswith(prefix)]
    return hits[nth]


# ---- synthetic round trip ------------------------------------------------------
def test_round_trip_values_units_and_pairing(tmp_path):
    log = synthetic_log()
    write_dataset(tmp_path, log)
    result = read_kolakowski2018(tmp_path)
    df = result.frame
    validate_table(df, source="synthetic")
    assert len(df) == 2
    np.testing.assert_allclose(df["measured_distance_m"], [2.603148, 2.7], atol=ATOL_M)
    true_d = math.hypot(7.76 - 7.87, 8.1 - 5.61)  # 2-D geometry, no heights published
    np.testing.assert_allclose(df["true_distance_m"], true_d, atol=ATOL_M)
    assert df["anchor_z_m"].isna().all() and df["tag_z_m"].isna().all()
    assert list(df["session"]) == ["1", "1"] and list(df["epoch"]) == [0, 1]
    assert set(df["dataset"]) == {"kolakowski2018"} and set(df["device"]) == {"dw1000"}
    assert list(df["condition"]) == ["los", "los"] and df["los"].all()
    assert list(df["anchor_id"]) == ["A1", "A1"] and list(df["tag_id"]) == ["T1", "T1"]

    # pairing rule: each range carries its exchange's response (0x21) frame
    np.testing.assert_allclose(df["fp_index"], [745.3125, 748.9688], rtol=1e-6)
    for row, seed in ((0, 1), (1, 4)):
        expected = np.array([s.split(", ") for s in cir_lines(seed)], dtype=np.float32)
        assert df["cir_re"][row].dtype == np.float32 and df["cir_re"][row].shape == (N_TAPS,)
        np.testing.assert_array_equal(df["cir_re"][row], expected[:, 0])
        np.testing.assert_array_equal(df["cir_im"][row], expected[:, 1])
    np.testing.assert_allclose(df["cir_period_ns"], CIR_PERIOD_NS, rtol=1e-6)
    # time from the response frame's Rx time, unwrapped over the 40-bit clock
    np.testing.assert_allclose(df["time_s"], [0.0, 7.0], atol=1e-9)
    # -1.#INF level is unknown (null), not a number
    assert df["rx_power_dbm"][0] == pytest.approx(-78.9641, abs=1e-4)
    assert np.isnan(df["rx_power_dbm"][1])
    assert df["fp_power_dbm"][0] == pytest.approx(-81.7507, abs=1e-4)

    diag = df["diag"][0]
    assert diag["RXPACC"] == 274 and diag["NTH"] == 0x77A and diag["RSMPL"] == 0x31
    assert diag["Dist"] == pytest.approx(2.693148) and diag["Bias"] == pytest.approx(-0.09)
    assert diag["ClockOffset"] == pytest.approx(1.814) and diag["ToF"] == pytest.approx(8.986)
    assert diag["Ra1"] == pytest.approx(539.597731) and diag["Da1"] == pytest.approx(
        49999716.812525
    )
    assert diag["Chan"] == 2 and diag["PRF"] == 64
    assert "DistRaw" not in diag  # it is measured_distance_m, not stored twice


def test_counts_of_skipped_items(tmp_path):
    write_dataset(tmp_path, synthetic_log())
    counts = read_kolakowski2018(tmp_path).counts
    assert counts["files"] == 1 and counts["rows"] == 2 and counts["rows_with_cir"] == 2
    assert counts["ranges"] == 3 and counts["cir_blocks"] == 6
    assert counts["level_not_finite"] == 1
    assert counts["skipped"] == {
        "range_before_first_frame": 1,
        "report_frame_cir": 2,
        "rx_error_frame_cir": 1,
        "trailing_frame_cir": 1,
    }


def test_report_frame_option_and_superseded_response(tmp_path):
    log = [
        *HEADER,
        *frame("21", "01", 1.0, 700.0, 200, "-080.0", seed=1),
        *frame("21", "02", 1.2, 701.0, 200, "-080.0", seed=2),  # a retry: supersedes 01
        *frame("29", "03", 1.3, 702.0, 200, "-080.0", seed=3),
        *tof(3.0),
    ]
    write_dataset(tmp_path, log)
    result = read_kolakowski2018(tmp_path)
    assert result.frame["fp_index"][0] == 701.0
    assert result.counts["skipped"] == {"superseded_response_cir": 1, "report_frame_cir": 1}
    report = read_kolakowski2018(tmp_path, cir_frame="report")
    assert report.frame["fp_index"][0] == 702.0
    assert report.counts["skipped"] == {"response_frame_cir": 2}
    with pytest.raises(ValueError, match="cir_frame must be"):
        read_kolakowski2018(tmp_path, cir_frame="both")


def test_registry_and_results_folder_as_root(tmp_path):
    write_dataset(tmp_path, synthetic_log())
    assert IMPORTERS["kolakowski2018"] is read_kolakowski2018
    assert len(read_kolakowski2018(tmp_path / "results").frame) == 2


# ---- malformed input -------------------------------------------------------------
def test_truncated_cir_block_names_file_and_line(tmp_path):
    log = [*HEADER, *frame("21", "01", 1.0, 700.0, 200, "-080.0", seed=1)]
    start = line_of(log, "Accum Len")
    log = log[: start + 500] + ["", *tx(), *tof(3.0)]
    path = write_dataset(tmp_path, log)
    with pytest.raises(
        DataValidationError,
        match=rf"{path}, line {start + 501}: truncated CIR block.*announces 1016 taps but only 500",
    ):
        read_kolakowski2018(tmp_path)


def test_cir_block_cut_by_end_of_file(tmp_path):
    log = [*HEADER, *frame("21", "01", 1.0, 700.0, 200, "-080.0", seed=1)]
    start = line_of(log, "Accum Len")
    path = write_dataset(tmp_path, log[: start + 10])
    with pytest.raises(DataValidationError, match=rf"{path}, line .*file ends after 10"):
        read_kolakowski2018(tmp_path)


def test_non_numeric_cir_sample(tmp_path):
    log = [*HEADER, *frame("21", "01", 1.0, 700.0, 200, "-080.0", seed=1), *tof(3.0)]
    start = line_of(log, "Accum Len")
    log[start + 3] = "12, x7"
    path = write_dataset(tmp_path, log)
    with pytest.raises(
        DataValidationError, match=rf"{path}, line {start + 4}: CIR sample 3 '12, x7'"
    ):
        read_kolakowski2018(tmp_path)


def test_non_numeric_range_field(tmp_path):
    log = [*HEADER, *frame("21", "01", 1.0, 700.0, 200, "-080.0", seed=1), *tof(3.0)]
    at = line_of(log, "Anchor ToF")
    log[at - 1] = log[at - 1].replace("DistRaw: 3.000000", "DistRaw: 3.0O0")
    path = write_dataset(tmp_path, log)
    with pytest.raises(
        DataValidationError, match=rf"{path}, line {at}: field DistRaw = '3.0O0' is not a number"
    ):
        read_kolakowski2018(tmp_path)


def test_non_numeric_header_field(tmp_path):
    log = [*HEADER, *frame("21", "01", 1.0, 700.0, 200, "-080.0", seed=1), *tof(3.0)]
    at = line_of(log, "RX OK")
    log[at - 1] = log[at - 1].replace("NTH(077A)", "NTH(07ZA)")
    path = write_dataset(tmp_path, log)
    with pytest.raises(DataValidationError, match=rf"{path}, line {at}: field NTH = '07ZA'"):
        read_kolakowski2018(tmp_path)


def test_unreadable_range_line(tmp_path):
    log = [*HEADER, "Anchor ToF: 8.9 ns Dist: 2.6 m"]
    path = write_dataset(tmp_path, log)
    with pytest.raises(DataValidationError, match=rf"{path}, line 4: cannot read the 'Anchor ToF'"):
        read_kolakowski2018(tmp_path)


def test_missing_pair_row(tmp_path):
    path = write_dataset(tmp_path, synthetic_log(), stem="7")
    with pytest.raises(
        DataValidationError, match=rf"{path}, line 1: .*pairs.csv has no row for file_number '7'"
    ):
        read_kolakowski2018(tmp_path)


def test_missing_anchor_coordinates(tmp_path):
    write_dataset(tmp_path, synthetic_log(), pairs="1,9,1\n")
    with pytest.raises(
        DataValidationError, match=r"pairs.csv, line 2: anchor location 9 of file 1.log"
    ):
        read_kolakowski2018(tmp_path)


def test_unknown_label(tmp_path):
    write_dataset(tmp_path, synthetic_log())
    (tmp_path / "results" / "labels.csv").write_text("file_id,label\n1,MAYBE\n")
    with pytest.raises(DataValidationError, match=r"labels.csv, line 2: unknown label 'MAYBE'"):
        read_kolakowski2018(tmp_path)


def test_rx_time_wrap_period():
    # 2**40 ticks of 1 / (128 * 499.2 MHz): the DW1000 system-time period
    assert RX_TIME_WRAP_S == pytest.approx(17.2074, abs=1e-4)


# ---- the published files (shared data root) --------------------------------------
def _real_root() -> Path:
    return require_data("kolakowski2018", "results", what="the Kolakowski 2018 logs").parent


def test_real_data():
    result = read_kolakowski2018(_real_root())
    df, counts = result.frame, result.counts
    assert counts["rows"] == len(df) > 0 and counts["cir_blocks"] > 0
    validate_table(df, source="kolakowski2018")
    assert set(df["condition"]) == {"los", "nlos", "ndp"}
    err = (df["measured_distance_m"] - df["true_distance_m"]).abs()
    median = err.groupby(df["condition"]).median()
    assert median["los"] < 0.5
    assert median["nlos"] > median["los"] and median["ndp"] > median["los"]
    # every CIR block is either used or counted as skipped
    frames_skipped = sum(v for k, v in counts["skipped"].items() if k.endswith("_cir"))
    assert counts["rows_with_cir"] + frames_skipped == counts["cir_blocks"]


def test_every_file_is_accounted_for_and_a_geometry_is_never_read_twice(tmp_path):
    """Issue 16: 01.log beside 1.log was imported twice; an empty log and other files went uncounted."""
    results = write_dataset(tmp_path, synthetic_log(), pairs="1,1,1\n2,1,1\n").parent
    (results / "2.log").write_text("")  # an empty log
    (results / "3.LOG").write_text("x")
    (results / "notes.txt").write_text("x")
    res = read_kolakowski2018(tmp_path)
    assert res.counts["files_without_ranges"] == ["2.log"]
    assert res.counts["files_ignored"] == {"log_extension_case_differs": ["3.LOG"],
                                           "not_a_log_or_geometry_file": ["notes.txt"]}
    (results / "01.log").write_text("\n".join(synthetic_log()) + "\n")
    with pytest.raises(DataValidationError, match=r"geometry 1 has a second log \(01.log\)|geometry 1 has a second log \(1.log\)"):
        read_kolakowski2018(tmp_path)


@pytest.mark.parametrize("bad", ["-3.000000", "nan"])
def test_a_negative_or_nan_range_names_the_log_and_line(tmp_path, bad):
    """Issue 16: these were reported against the output shard's row 0."""
    log = [*HEADER, *frame("21", "01", 1.0, 700.0, 200, "-080.0", seed=1), *tof(3.0)]
    at = line_of(log, "Anchor ToF")
    log[at - 1] = log[at - 1].replace("DistRaw: 3.000000", f"DistRaw: {bad}")
    path = write_dataset(tmp_path, log)
    with pytest.raises(DataValidationError, match=rf"{path}, line {at}: DistRaw .* is not a positive finite range"):
        read_kolakowski2018(tmp_path)


def test_a_missing_anchor_coordinate_names_the_csv_and_line(tmp_path):
    write_dataset(tmp_path, synthetic_log())
    (tmp_path / "results" / "anchors.csv").write_text("location,x,y\n1,7.76,8.1\n2,,6.79\n")
    with pytest.raises(DataValidationError, match=r"anchors.csv, line 3: location 2 has no finite x, y"):
        read_kolakowski2018(tmp_path)
