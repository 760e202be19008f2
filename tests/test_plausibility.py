"""Plausibility checks (issue 16 item 4): unit mistakes that pass the contract are refused, named.

Each test plants one unit mistake in an otherwise valid table and checks that the finding names
the column and the likely unit; the unchanged table (and the measured datasets, where the data
root has them) gives no finding, so the rules do not refuse real recordings.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from conftest import require_data

from uwbml.cli import main
from uwbml.errors import DataValidationError, ImplausibleDataError
from uwbml.io import read_dataset, write_parquet
from uwbml.io.importers import DATA_FOLDERS, IMPORTERS, read_csv_mapped
from uwbml.io.plausibility import CHECKS, check_plausible, plausibility_findings
from uwbml.io.testing import make_frame


def _frame(n_epochs: int = 30) -> pd.DataFrame:
    return make_frame(n_epochs, devices=("dw1000",), cir=False, rng=3)


def _checks(df, **kw) -> dict[str, str]:
    return {f.check: f.message for f in plausibility_findings(df, **kw)}


def test_a_valid_frame_has_no_finding():
    assert plausibility_findings(_frame()) == []
    check_plausible(_frame(), source="x")  # does not raise


@pytest.mark.parametrize("factor, unit", [(1000.0, "millimetres"), (100.0, "centimetres"), (3.2808, "feet")])
def test_ranges_in_another_unit_are_named(factor, unit):
    df = _frame()
    df["measured_distance_m"] *= factor
    found = _checks(df)
    assert "distance_ratio" in found
    assert f"measured_distance_m looks like {unit}" in found["distance_ratio"]


def test_true_distance_in_millimetres_is_named():
    df = _frame()
    df["true_distance_m"] *= 1000
    msg = _checks(df)["distance_ratio"]
    assert "true_distance_m looks like millimetres" in msg


def test_ranges_in_millimetres_without_truth_break_the_geometry():
    df = _frame().drop(columns=["true_distance_m", "tag_x_m", "tag_y_m", "tag_z_m"])
    df["measured_distance_m"] *= 1000
    found = _checks(df)
    assert set(found) >= {"range_magnitude", "range_spread"}
    assert "ranges look like millimetres or centimetres" in found["range_spread"]
    assert "30 of 30 epochs" in found["range_spread"]


def test_anchor_positions_in_centimetres_break_the_triangle_inequality():
    df = _frame().drop(columns=["tag_x_m", "tag_y_m", "tag_z_m"])  # ranges and anchors only
    for c in ("anchor_x_m", "anchor_y_m", "anchor_z_m"):
        df[c] *= 100
    found = _checks(df)
    assert "anchor_spread" in found
    assert "anchor positions look like centimetres" in found["anchor_spread"]


def test_positions_in_centimetres_beside_true_distances():
    df = _frame()
    for c in df.columns:
        if c.startswith(("anchor_", "tag_")) and c.endswith("_m"):
            df[c] *= 100
    found = _checks(df)
    assert "position_ratio" in found
    assert "anchor or tag positions" in found["position_ratio"] and "centimetres" in found["position_ratio"]


def test_a_few_outlier_epochs_are_not_a_finding():
    # a late detection 30 m long in 10 of 30 epochs (a third) stays below the half of epochs a finding needs
    df = _frame()
    rows = df.index[df["epoch"] < 10]
    df.loc[rows[::4], "measured_distance_m"] += 30.0
    assert "range_spread" not in _checks(df)


def test_mw_values_read_as_dbm_are_named():
    df = _frame()
    df["rx_power_dbm"] = 10 ** (df["rx_power_dbm"] / 10)  # mW (about 1e-10) in a dBm column
    msg = _checks(df)["power"]
    assert "rx_power_dbm" in msg and "mW" in msg


def test_a_power_beyond_one_watt_is_named_with_its_row():
    df = _frame()
    df.loc[7, "fp_power_dbm"] = 45.0
    msg = _checks(df)["power"]
    assert "'fp_power_dbm', row 7" in msg


def test_skip_and_unknown_checks():
    df = _frame()
    df["measured_distance_m"] *= 1000
    assert "distance_ratio" not in _checks(df, skip=("distance_ratio",))
    assert _checks(df, skip=CHECKS) == {}
    with pytest.raises(ValueError, match="unknown plausibility checks"):
        plausibility_findings(df, skip=("nope",))


def test_check_plausible_raises_one_error_naming_the_source():
    df = _frame()
    df["measured_distance_m"] *= 1000
    with pytest.raises(ImplausibleDataError, match=r"run\.parquet: implausible values .*--allow-implausible"):
        check_plausible(df, source="run.parquet")
    assert issubclass(ImplausibleDataError, DataValidationError)


# ---- the CLI refuses before any command reads -----------------------------------------------
@pytest.mark.parametrize("command", ["label", "diagnose", "calibrate linear"])
def test_cli_refuses_millimetre_ranges(tmp_path, capsys, command):
    df = _frame()
    df["measured_distance_m"] *= 1000
    data = tmp_path / "mm.parquet"
    write_parquet(df, data)
    argv = [*command.split(), str(data), "--out", str(tmp_path / "out")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "implausible values" in err and "millimetres" in err
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()  # nothing written


def test_cli_allow_implausible_reads_as_told(tmp_path):
    import json

    g = np.random.default_rng(0)
    t = np.repeat(np.arange(1.0, 11.0), 20)  # LOS reference ranges at 1..10 m, 20 each
    n = t.size
    df = pd.DataFrame({"dataset": "t", "session": "s0", "epoch": np.arange(n), "time_s": np.arange(n) * 0.1,
                       "device": "dw1000", "anchor_id": "A0", "anchor_x_m": 0.0, "anchor_y_m": 0.0,
                       "anchor_z_m": 1.0, "true_distance_m": t, "los": True,
                       "measured_distance_m": 1000 * (1.02 * t + 0.08 + g.normal(0, 0.01, n))})  # millimetres
    data = tmp_path / "mm.parquet"
    write_parquet(df, data)
    assert main(["--allow-implausible", "calibrate", "linear", str(data), "--out", str(tmp_path / "cal")]) == 0
    # what the issue reported: without the check the linear fit takes the unit mistake as a slope of ~1000
    params = json.loads((tmp_path / "cal" / "calibration.json").read_text())["params"]
    assert all(900 < p["p0"] < 1100 for p in params.values())


def test_antenna_delay_calibration_reads_raw_ranges_and_checks_its_output(tmp_path):
    from uwbml.mitigation.calibration import SimulatedDelayNetwork

    net = SimulatedDelayNetwork.random(4, rng=0)
    ini, res = np.nonzero(~np.eye(4, dtype=bool))
    d = net.range_m(ini, res, 5.01, np.zeros(4), 40)  # raw: about 150 m at 5 m, the antenna delays
    n = d.size
    df = pd.DataFrame({"dataset": "t", "session": "s0", "epoch": np.arange(n), "time_s": np.arange(n) * 0.1,
                       "device": "dw1000", "tag_id": np.repeat(ini, 40).astype(str),
                       "anchor_id": np.repeat(res, 40).astype(str), "anchor_x_m": 0.0, "anchor_y_m": 0.0,
                       "anchor_z_m": 1.0, "measured_distance_m": d.ravel(), "true_distance_m": 5.01})
    msg = _checks(df)["distance_ratio"]
    assert "constant offset" in msg and "calibrate antenna-delay" in msg
    data = tmp_path / "raw.parquet"
    write_parquet(df, data)
    assert main(["calibrate", "antenna-delay", str(data), "--out", str(tmp_path / "cal")]) == 0
    assert main(["calibrate", "apply", str(tmp_path / "cal" / "calibration.json"), str(data),
                 "--out", str(tmp_path / "applied")]) == 0
    out = read_dataset(tmp_path / "applied")
    assert out["measured_distance_m"].median() == pytest.approx(5.01, abs=0.01)
    # the raw ranges a linear calibration would take as a slope of 30 are refused there
    assert main(["calibrate", "linear", str(data), "--out", str(tmp_path / "lin")]) == 2


def test_csv_map_refuses_dbm_values_mapped_as_mw(tmp_path):
    csv = tmp_path / "run.csv"
    csv.write_text("t,anchor,d,p\n0.0,a1,3.2,-81.5\n0.1,a1,3.3,-82.0\n")
    cmap = {"dataset": "x", "session": "s", "epoch": 0, "device": "dw1000",
            "time_s": {"column": "t", "unit": "s"}, "anchor_id": {"column": "anchor"},
            "measured_distance_m": {"column": "d", "unit": "m"}, "rx_power_dbm": {"column": "p", "unit": "mW"}}
    with pytest.raises(DataValidationError, match=r"column 'p', line 2: .*no power in mW.*2 of 2 values.*unit: dBm"):
        read_csv_mapped(csv, cmap)


# ---- measured recordings pass --------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["kolakowski2018", "hanyang2025", "hanyang2025_dynamic"])
def test_measured_datasets_are_plausible(fmt):
    src = require_data(DATA_FOLDERS.get(fmt, fmt))
    df = IMPORTERS[fmt](src, progress=False).frame
    assert plausibility_findings(df) == []
    df["measured_distance_m"] *= 1000
    assert "distance_ratio" in _checks(df)
