"""Seed 001 (De Preter et al.): sparse range-bias model, LM positioning, autocalibration."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbml.errors import DataValidationError, SchemaError
from uwbml.mitigation.calibration.autocalibration import (
    AnchorCalibration,
    autocalibrate,
    classical_mds,
    frame_transform,
)
from uwbml.mitigation.calibration.bias_model import (
    CalibrationError,
    CalibrationWarning,
    RangeBiasModel,
    basis_matrix,
    fit_sparse_bias,
    locate_lm,
)

ROOT = Path(__file__).resolve().parents[1]
FIELD = np.array([[0.0, 0.0], [0.0, 20.0], [30.0, 20.0], [30.0, 0.0]])  # A1..A4, A4 on x axis
B_TRUE = np.array([0.12, 0.05, 0.20, 0.09])
IDS = ["A1", "A2", "A3", "A4"]


def _path(n):
    t = np.linspace(0, 2 * np.pi, n)
    return np.c_[15 + 12.6 * np.sin(3 * t) * np.cos(t), 10 + 8.4 * np.sin(2 * t + 0.3)]


def _ranges(T, A=FIELD, b=B_TRUE, dz=0.5, noise=0.0, rng=None):
    d = np.sqrt(((T[:, None] - A[None]) ** 2).sum(-1) + dz**2)
    w = 0.0 if noise == 0 else np.random.default_rng(rng).normal(0, noise, d.shape)
    return d + b[None] + w, d


def _bias_frame(n=3000, noise=0.01, seed=0):
    rng = np.random.default_rng(seed)
    R = rng.uniform(1, 40, n)
    S = -60 - 0.8 * R + rng.normal(0, 1.0, n)
    a = rng.integers(0, 3, n)
    true_terms, true_p = ["sqrt(r)", "s^2"], np.array([0.08, -0.03])
    b = np.array([0.1, 0.05, 0.2])
    rb = b[a] + basis_matrix(R, S, true_terms) @ true_p + rng.normal(0, noise, n)
    df = pd.DataFrame({"device": "dw1000", "anchor_id": np.array(["a", "b", "c"])[a],
                       "measured_distance_m": R, "true_distance_m": R - rb, "rx_power_dbm": S})
    return df, true_terms, true_p, b


# ---- bias model ----------------------------------------------------------------------------
def test_sparse_bias_model_recovers_terms_and_coefficients():
    df, terms, p, b = _bias_frame()
    m = RangeBiasModel.calibrate_from_frame(df)
    assert m.terms == terms
    # 3000 rows, 1 cm noise: OLS standard errors are ~1e-3 (collinear dictionary), so 10 %
    # of the coefficients and 1 cm on b_j are > 5 sigma bands
    np.testing.assert_allclose(m.coefficients_m, p, rtol=0.1)
    np.testing.assert_allclose([m.anchor_bias_m[k] for k in "abc"], b, atol=0.01)
    assert m.train_rmse_m == pytest.approx(0.01, rel=0.1)
    assert len(m.sweep) > 10 and any(row["n_terms"] > 2 for row in m.sweep)


def test_refit_removes_lasso_shrinkage():
    df, terms, p, _ = _bias_frame(noise=0.0)
    codes = pd.factorize(df.anchor_id)[0]
    rb = df.measured_distance_m - df.true_distance_m
    fit = fit_sparse_bias(df.measured_distance_m, df.rx_power_dbm, rb, codes, terms=terms,
                          lambda_=1e-3)
    np.testing.assert_allclose(fit["coef"], p, rtol=1e-8)  # eq. (2) on noiseless data is exact


def test_apply_and_round_trip():
    df, *_ = _bias_frame()
    m = RangeBiasModel.calibrate_from_frame(df)
    m2 = RangeBiasModel.from_dict(json.loads(json.dumps(m.to_dict())))
    out = m2.apply(df)
    np.testing.assert_allclose(out.measured_distance_m, m.apply(df).measured_distance_m)
    np.testing.assert_array_equal(out.uncalibrated_distance_m, df.measured_distance_m)
    assert (out.calibration_status == "bias_model").all()
    assert np.sqrt(np.mean((out.measured_distance_m - df.true_distance_m) ** 2)) < 0.012
    assert m.to_dict()["kind"] == "range_bias_depreter" and m.to_dict()["schema_version"] == 1


def test_bias_model_bad_input():
    df, *_ = _bias_frame()
    m = RangeBiasModel.calibrate_from_frame(df)
    with pytest.raises(SchemaError, match="rx_power_dbm"):
        m.apply(df.drop(columns="rx_power_dbm"))
    bad = df.copy()
    bad.loc[3, "rx_power_dbm"] = np.nan
    with pytest.raises(DataValidationError, match="NaN"):
        m.apply(bad)
    with pytest.raises(KeyError, match="no b_j"):
        m.apply(df.assign(anchor_id="zz"))
    with pytest.raises(DataValidationError, match="fitted on device"):
        m.apply(df.assign(device="dw3000"))
    with pytest.raises(DataValidationError, match="several devices"):
        RangeBiasModel.calibrate_from_frame(df.assign(device=["dw1000", "dw3000"] * 1500))
    with pytest.raises(CalibrationError, match="too few calibration rows"):
        RangeBiasModel.calibrate_from_frame(df.head(20))
    with pytest.raises(SchemaError, match="true_distance_m"):
        RangeBiasModel.calibrate_from_frame(df.drop(columns="true_distance_m"))
    with pytest.raises(ValueError, match="kind"):
        RangeBiasModel.from_dict({"kind": "other"})
    nl = df.assign(los=np.arange(len(df)) % 10 != 0)
    with pytest.warns(CalibrationWarning, match="NLOS"):
        RangeBiasModel.calibrate_from_frame(nl)
    with pytest.raises(DataValidationError, match="LOS rows only"):
        RangeBiasModel.calibrate_from_frame(nl, nlos="raise")


def test_nlos_residuals_warn():
    df, *_ = _bias_frame()
    df.loc[::10, "true_distance_m"] -= 1.0  # 10 % of rows 1 m too long, as behind an obstacle
    with pytest.warns(CalibrationWarning, match="NLOS"):
        RangeBiasModel.calibrate_from_frame(df)


def test_range_only_model_needs_no_rssi():
    df, *_ = _bias_frame()
    m = RangeBiasModel.calibrate_from_frame(df, terms=["r", "sqrt(r)", "log(r)"])
    assert not m.needs_rssi
    m.apply(df.drop(columns="rx_power_dbm"))


# ---- positioning, eq. (4) -------------------------------------------------------------------
def test_lm_positioning_noiseless_exact():
    T = np.random.default_rng(1).uniform([0, 0], [30, 20], (500, 2))
    R, _ = _ranges(T, b=np.zeros(4))
    X, ok = locate_lm(FIELD, R, dz_m=0.5)
    assert ok.all()
    np.testing.assert_allclose(X, T, atol=1e-8)
    R3 = R.copy()
    R3[:5, 0] = np.nan  # three anchors still determine a 2-D position
    X3, ok3 = locate_lm(FIELD, R3, dz_m=0.5)
    np.testing.assert_allclose(X3, T, atol=1e-8)
    R1 = R.copy()
    R1[0, :3] = np.nan
    X1, ok1 = locate_lm(FIELD, R1, dz_m=0.5)
    assert np.isnan(X1[0]).all() and not ok1[0]


# ---- autocalibration, eqs. (5)-(6) -----------------------------------------------------------
def test_mds_and_frame():
    D = np.linalg.norm(FIELD[:, None] - FIELD[None], axis=-1)
    X = classical_mds(D)
    M, t = frame_transform(X, 0, 3, 1)
    np.testing.assert_allclose((X - t) @ M.T, FIELD, atol=1e-9)
    with pytest.raises(ValueError, match="square"):
        classical_mds(D[:2, :2])


def test_autocalibration_noiseless_exact():
    T = _path(300)
    R, _ = _ranges(T)
    init = FIELD + np.random.default_rng(2).normal(0, 0.5, FIELD.shape)
    res = autocalibrate(R, anchor_init_m=init, anchor_z_m=np.ones(4), tag_z_m=0.5, axis=3,
                        positive=1)
    np.testing.assert_allclose(res.anchors_m, FIELD, atol=1e-5)
    np.testing.assert_allclose(res.anchor_bias_m, B_TRUE, atol=1e-5)
    np.testing.assert_allclose(res.tags_m, T, atol=1e-5)


def test_autocalibration_noisy_within_gauss_newton_bounds():
    T = _path(400)
    R, _ = _ranges(T, noise=0.02, rng=3)
    init = FIELD + np.random.default_rng(4).normal(0, 0.5, FIELD.shape)
    res = autocalibrate(R, anchor_init_m=init, anchor_z_m=np.ones(4), tag_z_m=0.5, axis=3,
                        positive=1)
    # errors are bounded by the Gauss-Newton covariance sigma^2 (J^T J)^-1: 4 sigma two-sided
    # (the bias / scale trade-off of a tag inside the anchors' hull makes sigma ~ 5 cm, which is
    # why Table I of the paper shows errors of 0.1-0.2 m)
    assert np.all(np.abs(res.anchors_m - FIELD) <= 4 * res.anchor_std_m + 1e-9)
    assert np.all(np.abs(res.anchor_bias_m - B_TRUE) <= 4 * res.bias_std_m)
    assert res.anchor_std_m[0].tolist() == [0.0, 0.0] and res.anchor_std_m[3, 1] == 0.0
    # residual RMS of a least-squares fit: sigma * sqrt((n_obs - n_par) / n_obs), here
    # 1600 ranges and 5 + 4 + 800 unknowns; 10 % band (chi-square with ~800 dof: sd ~2.5 %)
    n_obs, n_par = R.size, 5 + 4 + 2 * len(T)
    expected = 0.02 * np.sqrt((n_obs - n_par) / n_obs)
    assert np.sqrt(np.nanmean(res.residual_m**2)) == pytest.approx(expected, rel=0.1)


def _auto_frame(T, R, ids=IDS):
    n_e, n_a = R.shape
    return pd.DataFrame({
        "session": "s", "epoch": np.repeat(np.arange(n_e), n_a), "device": "dw1000",
        "anchor_id": np.tile(ids, n_e), "measured_distance_m": R.ravel(),
        "anchor_x_m": np.tile(FIELD[:, 0], n_e), "anchor_y_m": np.tile(FIELD[:, 1], n_e),
        "anchor_z_m": 1.0, "tag_z_m": 0.5,
    })


def test_anchor_calibration_from_frame_mds_apply_round_trip():
    T = _path(200)
    R, _ = _ranges(T)
    D = np.linalg.norm(FIELD[:, None] - FIELD[None], axis=-1) + 0.1  # biased anchor ranges
    df = _auto_frame(T, R)
    cal = AnchorCalibration.calibrate_from_frame(
        df, anchor_ranges_m=pd.DataFrame(D, index=IDS, columns=IDS))
    assert cal.frame["origin_anchor"] == "A1" and cal.frame["axis_anchor"] == "A4"
    np.testing.assert_allclose(np.c_[cal.anchor_x_m, cal.anchor_y_m], FIELD, atol=1e-5)
    cal2 = AnchorCalibration.from_dict(json.loads(json.dumps(cal.to_dict())))
    moved = df.assign(anchor_x_m=df.anchor_x_m + 0.3)
    out = cal2.apply(moved)
    np.testing.assert_allclose(out.anchor_x_m, df.anchor_x_m, atol=1e-5)
    np.testing.assert_array_equal(out.uncalibrated_anchor_x_m, moved.anchor_x_m)
    np.testing.assert_allclose(out.measured_distance_m,
                               df.measured_distance_m - np.tile(B_TRUE, len(T)), atol=1e-5)
    with pytest.raises(KeyError, match="no anchors"):
        cal2.apply(df.assign(anchor_id="X9"))


def test_anchor_calibration_bad_input():
    T = _path(200)
    R, _ = _ranges(T)
    df = _auto_frame(T, R)
    with pytest.raises(CalibrationError, match=">= 3 anchors"):
        AnchorCalibration.calibrate_from_frame(df[df.anchor_id.isin(["A1", "A2"])])
    with pytest.raises(CalibrationError, match="too few epochs"):
        AnchorCalibration.calibrate_from_frame(df[df.epoch < 5])
    with pytest.raises(CalibrationError, match="did not converge"):
        AnchorCalibration.calibrate_from_frame(df, max_nfev=2)
    with pytest.raises(DataValidationError, match="several devices"):
        AnchorCalibration.calibrate_from_frame(df.assign(device=np.where(df.epoch % 2, "a", "b")))
    with pytest.raises(SchemaError, match="epoch"):
        AnchorCalibration.calibrate_from_frame(df.drop(columns="epoch"))
    nl = df.copy()
    hit = (nl.anchor_id == "A2") & (nl.epoch % 5 == 0)
    nl.loc[hit, "measured_distance_m"] += 1.5  # obstructed links
    with pytest.warns(CalibrationWarning, match="NLOS"):
        AnchorCalibration.calibrate_from_frame(nl)


# ---- experiment ---------------------------------------------------------------------------
def test_quick_experiment_runs(tmp_path):
    subprocess.run([sys.executable, str(ROOT / "experiments" / "calib_depreter.py"),
                    "--out", str(tmp_path), "--quick"], check=True, cwd=ROOT,
                   capture_output=True, timeout=120)
    rep = json.loads((tmp_path / "report.json").read_text())
    for key in ("depreter_positioning", "depreter_table1", "depreter_hanyang"):
        assert key in rep and isinstance(rep[key], list)
    pos = {r["case"]: r for r in rep["depreter_positioning"]}
    no_model, exact, auto = (pos[c]["ours_mean_error_m"] for c in ("no_bias_model", "bias_model_exact", "autocalibrated"))
    # computed, not copied: the replica's uncorrected positioning error is decimetres (its range bias,
    # ~0.1-0.2 m here), the exact bias model removes most of it (>= 3x; measured 0.120 -> 0.019 m), and
    # autocalibrated anchors (estimated, not surveyed) land between the two (measured 0.039 m)
    assert 0.05 < no_model < 0.3
    assert exact < no_model / 3
    assert exact <= auto < no_model
    if rep["depreter_hanyang"]:  # the real data: every bias model beats the raw ranges and the constant offset
        for split in {r["split"] for r in rep["depreter_hanyang"]}:
            los = {r["method"]: r["ours_mae_m"] for r in rep["depreter_hanyang"]
                   if r["split"] == split and r["test_condition"] == "los"}
            best = min(v for k, v in los.items() if k.startswith("bias model"))
            assert best < los["constant offset"] < los["raw"], (split, los)
    assert {r["parameter"] for r in rep["depreter_table1"]} >= {"b_1", "A_2x", "A_4x", "b_4"}
    assert (tmp_path / "report.md").exists()
