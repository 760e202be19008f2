"""Z-score correction (seed 002 eq. (3)-(4)), regression baselines, P2 linear frame layer."""

from __future__ import annotations

import functools
import importlib.util
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import require_data

from uwbml.errors import ConfigError, DataValidationError, SchemaError
from uwbml.mitigation.calibration.linear import LinearRangeCalibration
from uwbml.mitigation.calibration.linear_frame import LinearFrameCalibration
from uwbml.mitigation.calibration.regression import (
    REGRESSION_MODELS,
    RegressionCalibration,
    fit_regression,
    natural_neighbour_1d,
    predict_regression,
)
from uwbml.mitigation.calibration.zscore import (
    ZScoreCalibration,
    load_zscore_options,
    reference_distributions,
    zscore_error_estimate,
)

ROOT = Path(__file__).resolve().parents[1]
EXACT = 1e-12  # pure arithmetic: only float rounding
FIT_TOL = 1e-6  # noiseless least-squares / curve_fit recoveries


DEFAULT_DISTANCES = np.arange(1.0, 11.0)


def _ref_frame(distances=DEFAULT_DISTANCES, n=20, bias=lambda t: 0.1 + 0.01 * t, spread=0.02, device="dw1000"):
    """Reference campaign with a symmetric, deterministic spread (mean exactly t + bias(t))."""
    t = np.repeat(distances, n)
    jitter = np.tile(np.linspace(-spread, spread, n), len(distances))
    return pd.DataFrame({"device": device, "anchor_id": "A0", "true_distance_m": t,
                         "measured_distance_m": t + bias(t) + jitter, "los": True})


# ---- Z score kernel -----------------------------------------------------------------
def test_zscore_hand_example():
    # obs 5.4 m; references 4.1 / 5.2 / 6.3 m, sigma 0.1 / 0.1 / 0.2 m, errors 0.1 / 0.2 / 0.3 m
    # Z = 13, 2, 4.5 -> i = 1 (|Z| 2), j = 2 (|Z| 4.5); error = (0.2 * 4.5 + 0.3 * 2) / 6.5
    r = zscore_error_estimate([5.4], [4.1, 5.2, 6.3], [0.1, 0.1, 0.2], [0.1, 0.2, 0.3])
    assert (r["i"][0], r["j"][0]) == (1, 2)
    np.testing.assert_allclose([r["z_i"][0], r["z_j"][0]], [2.0, -4.5], rtol=EXACT)
    np.testing.assert_allclose(r["error_m"][0], (0.2 * 4.5 + 0.3 * 2.0) / 6.5, rtol=EXACT)


def test_zscore_weighting_limits():
    mu, sd, e = [1.0, 2.0, 3.0], [0.1, 0.1, 0.1], [0.05, 0.15, 0.25]
    r = zscore_error_estimate([1.0, 1.5, 2.5, 2.0], mu, sd, e)
    # on a reference mean: its error exactly; midway (|Z| equal): the average
    np.testing.assert_allclose(r["error_m"], [0.05, 0.10, 0.20, 0.15], rtol=1e-12)


def test_zscore_matches_per_row_loop():
    rng = np.random.default_rng(0)
    mu = np.sort(rng.uniform(0, 50, 30))
    sd, e = rng.uniform(0.02, 0.2, 30), rng.normal(0, 0.1, 30)
    x = rng.uniform(0, 50, 200)
    r = zscore_error_estimate(x, mu, sd, e)
    for k in range(0, 200, 17):
        az = np.abs((x[k] - mu) / sd)
        i, j = np.argsort(az)[:2]
        np.testing.assert_allclose(r["error_m"][k], (e[i] * az[j] + e[j] * az[i]) / (az[i] + az[j]), rtol=1e-12)


def test_zscore_calibration_recovers_bias_between_references():
    cal = ZScoreCalibration.calibrate_from_frame(_ref_frame(bias=lambda t: 0.1 + 0 * t))
    # constant bias 0.1 m, equal spreads: any set between two references gets exactly 0.1 m removed
    test = pd.DataFrame({"device": "dw1000", "session": np.repeat(["a", "b"], 3),
                         "measured_distance_m": [4.6, 4.65, 4.55, 7.3, 7.3, 7.3]})
    out = cal.apply(test, group_by=("session",))
    np.testing.assert_allclose(out["measured_distance_m"], test["measured_distance_m"] - 0.1, rtol=1e-12)
    np.testing.assert_allclose(out["uncalibrated_distance_m"], test["measured_distance_m"], rtol=0)
    assert (out["calibration_status"] == "ok").all()


def test_zscore_robust_reference_ignores_outlier():
    ref = _ref_frame()
    ref.loc[ref.index[5 * 20], "measured_distance_m"] += 20.0  # one fading-null outlier at 6 m
    mean_ref = reference_distributions(ref.true_distance_m, ref.measured_distance_m)
    rob_ref = reference_distributions(ref.true_distance_m, ref.measured_distance_m, robust=True)
    assert mean_ref["std_measured_m"][5] > 4.0
    assert rob_ref["std_measured_m"][5] < 0.05


def test_reference_distributions_values():
    r = reference_distributions([1, 1, 2, 2], [1.1, 1.3, 2.0, 2.4], min_measurements_per_distance=2)
    np.testing.assert_allclose(r["mean_error_m"], [0.2, 0.2], rtol=1e-12)
    np.testing.assert_allclose(r["std_measured_m"], [np.sqrt(0.02), np.sqrt(0.08)], rtol=1e-12)


# ---- baselines ------------------------------------------------------------------------
@pytest.mark.parametrize("model,true_of_measured", [
    ("poly1", lambda x: 0.98 * x - 0.05),
    ("poly2", lambda x: 1e-3 * x**2 + 0.97 * x - 0.05),
    ("poly3", lambda x: -2e-5 * x**3 + 1e-3 * x**2 + 0.97 * x - 0.05),
    ("pow", lambda x: 0.95 * x**1.02 - 0.1),
])
def test_baseline_recovers_known_curve(model, true_of_measured):
    x = np.repeat(np.linspace(1.0, 50.0, 25), 3)
    p = fit_regression(x, true_of_measured(x), model)
    xq = np.linspace(1.5, 49.5, 11)
    np.testing.assert_allclose(predict_regression(p, model, xq), true_of_measured(xq), rtol=FIT_TOL, atol=FIT_TOL)
    if model == "pow":
        np.testing.assert_allclose([p["a"], p["b"], p["c"]], [0.95, 1.02, -0.1], rtol=1e-5, atol=1e-6)


def test_nni_exact_at_knots_and_linear_between():
    kx = np.array([1.2, 2.1, 3.3, 4.0])
    ky = np.array([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(natural_neighbour_1d(kx, kx, ky), ky, rtol=EXACT)
    # Sibson weights in 1-D: (x_{i+1} - x) / (x_{i+1} - x_i) on y_i
    x = 2.5
    w = (3.3 - x) / (3.3 - 2.1)
    np.testing.assert_allclose(natural_neighbour_1d([x], kx, ky), [w * 2.0 + (1 - w) * 3.0], rtol=EXACT)
    # one natural neighbour outside the hull: the end value
    np.testing.assert_allclose(natural_neighbour_1d([0.0, 9.0], kx, ky), [1.0, 4.0], rtol=EXACT)


def test_nni_calibration_exact_at_reference_means():
    ref = _ref_frame()
    cal = RegressionCalibration.calibrate_from_frame(ref, model="nni")
    means = ref.groupby("true_distance_m")["measured_distance_m"].mean()
    out = cal.apply(pd.DataFrame({"device": "dw1000", "measured_distance_m": means.to_numpy()}))
    np.testing.assert_allclose(out["measured_distance_m"], means.index.to_numpy(), rtol=1e-12)


# ---- serialisation round trips ------------------------------------------------------------
def _roundtrip(cal):
    d = json.loads(json.dumps(cal.to_dict()))
    assert d["schema_version"] == 1 and "kind" in d
    return type(cal).from_dict(d)


@pytest.mark.parametrize("make", [
    lambda ref: ZScoreCalibration.calibrate_from_frame(ref, per_anchor=True, group_by=("true_distance_m",)),
    lambda ref: ZScoreCalibration.calibrate_from_frame(ref, robust=True),
    *[functools.partial(RegressionCalibration.calibrate_from_frame, model=m) for m in REGRESSION_MODELS],
    lambda ref: LinearFrameCalibration.calibrate_from_frame(ref, per_anchor=True),
])
def test_apply_and_json_roundtrip(make):
    ref = pd.concat([_ref_frame(), _ref_frame(device="dw3000", bias=lambda t: -0.05 + 0.002 * t)], ignore_index=True)
    cal = make(ref)
    test = ref.sample(50, random_state=1).reset_index(drop=True)
    a, b = cal.apply(test), _roundtrip(cal).apply(test)
    pd.testing.assert_frame_equal(a, b)
    assert np.abs(a["measured_distance_m"] - a["true_distance_m"]).mean() < 0.03  # spread 0.02 m


def test_linear_frame_matches_linear_range_calibration():
    ref = _ref_frame(distances=np.array([2.0, 5.0, 10.0]))
    cal = LinearFrameCalibration.calibrate_from_frame(ref)
    lin = LinearRangeCalibration().fit(ref.true_distance_m, ref.measured_distance_m)
    np.testing.assert_allclose(cal.apply(ref)["measured_distance_m"], lin.transform(ref.measured_distance_m), rtol=1e-12)
    np.testing.assert_allclose([cal.params["dw1000"]["p0"], cal.params["dw1000"]["p1_m"]], [1.01, 0.1], rtol=1e-9)


def test_config_file_loads():
    opt = load_zscore_options(ROOT / "configs" / "calibration" / "zscore.yaml")
    assert opt.min_measurements_per_distance >= 2 and opt.allow_nlos is False


# ---- bad input -----------------------------------------------------------------------------
@pytest.mark.parametrize("cls,kw", [(ZScoreCalibration, {}), (RegressionCalibration, {"model": "poly1"}),
                                    (LinearFrameCalibration, {})])
def test_too_few_reference_distances(cls, kw):
    with pytest.raises(DataValidationError, match="distinct reference distance"):
        cls.calibrate_from_frame(_ref_frame(distances=np.array([3.0])), **kw)


def test_too_few_distances_for_poly3():
    with pytest.raises(DataValidationError, match="at least 4"):
        RegressionCalibration.calibrate_from_frame(_ref_frame(distances=np.array([1.0, 2.0, 3.0])), model="poly3")


def test_too_few_measurements_per_distance():
    ref = _ref_frame(n=3)
    with pytest.raises(DataValidationError, match="min_measurements_per_distance=5"):
        ZScoreCalibration.calibrate_from_frame(ref)


def test_nan_and_missing_columns_in_reference():
    ref = _ref_frame()
    ref.loc[3, "measured_distance_m"] = np.nan
    with pytest.raises(DataValidationError, match="non-finite measured_distance_m"):
        ZScoreCalibration.calibrate_from_frame(ref)
    with pytest.raises(SchemaError, match="true_distance_m"):
        RegressionCalibration.calibrate_from_frame(ref.drop(columns="true_distance_m"))


def test_nlos_reference_rejected_or_warned():
    ref = _ref_frame()
    ref.loc[:4, "los"] = False
    with pytest.raises(DataValidationError, match="NLOS"):
        ZScoreCalibration.calibrate_from_frame(ref)
    with pytest.warns(UserWarning, match="NLOS"):
        ZScoreCalibration.calibrate_from_frame(ref, allow_nlos=True)


def test_apply_unknown_device_nan_and_extrapolation():
    cal = ZScoreCalibration.calibrate_from_frame(_ref_frame())
    with pytest.raises(DataValidationError, match="no calibration for \\['tdsr'\\]"):
        cal.apply(pd.DataFrame({"device": ["tdsr"], "measured_distance_m": [3.0]}))
    with pytest.warns(UserWarning, match="extrapolated"):
        out = cal.apply(pd.DataFrame({"device": "dw1000", "measured_distance_m": [np.nan, 5.2, 40.0]}))
    assert out["calibration_status"].tolist() == ["nan_measurement", "ok", "extrapolated"]
    assert np.isnan(out["measured_distance_m"][0])
    reg = RegressionCalibration.calibrate_from_frame(_ref_frame(), model="nni")
    with pytest.warns(UserWarning, match="extrapolated"):
        out = reg.apply(pd.DataFrame({"device": "dw1000", "measured_distance_m": [0.2, 40.0]}))
    assert (out["calibration_status"] == "extrapolated").all()


def test_bad_options_and_dicts():
    with pytest.raises(ConfigError, match="unknown regression model"):
        RegressionCalibration.calibrate_from_frame(_ref_frame(), model="spline")
    with pytest.raises(ConfigError, match="kind='zscore'"):
        ZScoreCalibration.from_dict({"kind": "regression", "schema_version": 1})
    with pytest.raises(ConfigError, match="schema_version"):
        LinearFrameCalibration.from_dict({"kind": "linear", "schema_version": 7})
    with pytest.raises(ValueError, match="extra|per_ancor"):
        ZScoreCalibration.calibrate_from_frame(_ref_frame(), per_ancor=True)
    with pytest.raises(SchemaError, match="anchor_id"):
        ZScoreCalibration.calibrate_from_frame(_ref_frame().drop(columns="anchor_id"), per_anchor=True)


# ---- quick experiments ------------------------------------------------------------------------
def _load(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "experiments" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_quick_smaoui_experiment(tmp_path):
    _load("calib_smaoui").main(["--out", str(tmp_path), "--quick", "--data-root", str(tmp_path / "absent")])
    rep = json.loads((tmp_path / "report.json").read_text())
    rows = rep["smaoui_tables"]
    assert {r["method"] for r in rows} >= {"ZS", "POW", "POLY1", "POLY2", "POLY3", "NNI"}
    zs = next(r for r in rows if r["method"] == "ZS")
    assert {"ours_min_m", "ours_mean_m", "ours_max_m", "paper_radino32_mean_m", "paper_trek1000_mean_m"} <= set(zs)
    assert "not found" in rep["hanyang_skipped"]
    assert (tmp_path / "report.md").is_file()


def test_quick_p2_experiment(tmp_path):
    _load("calib_p2").main(["--out", str(tmp_path), "--quick"])
    rows = json.loads((tmp_path / "report.json").read_text())["p2_table8"]
    dw_after = next(r for r in rows if r["device"] == "dw1000" and r["case"] == "after calibration")
    dw_before = next(r for r in rows if r["device"] == "dw1000" and r["case"] != "after calibration")
    assert abs(dw_after["ours_mean_cm"]) < 1e-6  # in-sample LS line: zero mean residual by construction
    # computed, not copied: the line removes the mean offset and cannot raise the spread around it
    assert abs(dw_before["ours_mean_cm"]) > 1.0 and dw_after["ours_std_cm"] <= dw_before["ours_std_cm"] + 1e-9
    # and it holds on the held-out ranges (measured -8.7 -> +0.1 cm): within 1 cm, a tenth of the offset
    assert abs(dw_after["ours_heldout_mean_cm"]) < 1.0 < abs(dw_before["ours_heldout_mean_cm"])


def test_bracket_neighbours_ignore_a_wide_reference():
    # a wide reference (sigma 5 m, a fading null) has the smallest |Z| for an observation midway
    # between two narrow ones; Algorithm 1 picks it, the bracketing rule does not
    mu, sd, e = [1.1, 2.1, 30.0], [0.02, 0.02, 5.0], [0.1, 0.1, 10.0]
    closest = zscore_error_estimate([1.6], mu, sd, e)
    bracket = zscore_error_estimate([1.6], mu, sd, e, neighbours="bracket")
    assert 2 in (closest["i"][0], closest["j"][0])
    np.testing.assert_allclose(bracket["error_m"], [0.1], rtol=1e-12)
    with pytest.raises(ValueError, match="neighbours"):
        zscore_error_estimate([1.6], mu, sd, e, neighbours="nearest")


def test_hanyang_train_test_heights():
    from uwbml.experiments.calib_smaoui import run_hanyang

    require_data("hanyang2025", what="Hanyang 2025 data")
    rows, skipped = run_hanyang(None, True, lambda msg: None)
    assert skipped is None
    by = {r["method"]: r for r in rows if r["environment"] == "hanyang2025_static"}
    # seed 002 Tables IV/V (park): ZS mean 0.02 m; raw Hanyang bias ~0.2 m.  0.05 m leaves room
    # for the quick subsample (40 ranges per location)
    assert by["ZS"]["ours_mean_m"] < 0.05 < by["RAW"]["ours_mean_m"]
    # between the reference distances (references every 4 m, tests midway, other heights): no test
    # distance outside the references, and every correction still removes >= 3/4 of the raw error
    # (measured, quick: RAW 0.219, ZS 0.030, POW 0.024, NNI 0.026 m)
    between = {r["method"]: r for r in rows if r["environment"] == "hanyang2025_between"}
    b = between["ZS"]
    assert set(b["test_horizontal_m"]).isdisjoint(b["train_horizontal_m"]) and b["n_extrapolated"] == 0
    assert min(b["test_horizontal_m"]) > min(b["train_horizontal_m"]) and max(b["test_horizontal_m"]) < max(b["train_horizontal_m"])
    for m in ("ZS", "ZS-B", "POW", "POLY2", "NNI"):
        assert between[m]["ours_mean_m"] < 0.25 * between["RAW"]["ours_mean_m"], m
