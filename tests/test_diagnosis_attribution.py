"""fit_best_effect: the hypothesis (mechanism x scope) behind an injected residual structure.

Synthetic frames: 4 anchors (heights 1.5-2.5 m), 5 sessions x 40 tag positions
x 4 anchors = 800 rows, Gaussian noise sigma = 2 cm, fixed seeds.  Tolerances:
a per-anchor offset estimated from 200 rows has a standard error of
2 cm / sqrt(200) = 1.4 mm, so 1 cm is > 7 standard errors; an anchor delta from
200 rows with varied directions has an error of a few mm plus the linearisation
error 0.3^2 / (2 d) < 2 cm at d >= 3 m, inside 5 cm.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from uwbml.diagnosis import EffectFit, fit_best_effect

NOISE = 0.02
ANCHORS = {"A0": (0.0, 0.0, 2.0), "A1": (12.0, 0.0, 1.5), "A2": (12.0, 12.0, 2.5), "A3": (0.0, 12.0, 1.8)}


def frame(seed: int = 0, n_sessions: int = 5, n_tags: int = 40) -> pd.DataFrame:
    g = np.random.default_rng(seed)
    rows = []
    for s in range(n_sessions):
        for k in range(n_tags):
            tx, ty, tz = g.uniform(2, 10), g.uniform(2, 10), g.uniform(0.5, 1.5)
            t = k * 5.0 + g.uniform(0, 1)
            cond = "nlos" if g.random() < 0.3 else "los"
            for a, (ax, ay, az) in ANCHORS.items():
                rows.append(
                    dict(session=f"s{s}", time_s=1000.0 * s + t, anchor_id=a, tag_id=f"T{k % 3}",
                         device="dw1000", condition=cond, anchor_x_m=ax, anchor_y_m=ay, anchor_z_m=az,
                         tag_x_m=tx, tag_y_m=ty, tag_z_m=tz, rx_power_dbm=g.uniform(-100, -70))
                )
    df = pd.DataFrame(rows)
    d = np.sqrt((df.tag_x_m - df.anchor_x_m) ** 2 + (df.tag_y_m - df.anchor_y_m) ** 2 + (df.tag_z_m - df.anchor_z_m) ** 2)
    df["true_distance_m"] = d
    df["measured_distance_m"] = d + g.normal(0, NOISE, len(df))
    return df


def with_effect(df: pd.DataFrame, offset: np.ndarray) -> pd.DataFrame:
    df = df.copy()
    df["measured_distance_m"] = df["measured_distance_m"] + offset
    return df


def test_per_anchor_offset_recovered():
    df = frame(0)
    inj = {"A0": 0.10, "A1": -0.05, "A2": 0.20, "A3": 0.0}
    fit = fit_best_effect(with_effect(df, df.anchor_id.map(inj).to_numpy()), top_covariates=["anchor_id"])
    assert isinstance(fit, EffectFit)
    assert (fit.mechanism, fit.scope, fit.covariates, fit.explained) == ("offset", "anchor_id", ["anchor_id"], "library")
    for a, v in inj.items():
        assert abs(fit.params["levels"][a][0] - v) < 0.01
    json.dumps(fit.params)
    assert fit.cv_rmse_m < 1.2 * NOISE < fit.baseline_cv_rmse_m


def test_level_bias_chosen():
    df = frame(1)
    bias = 0.25 * np.clip((df.rx_power_dbm.to_numpy() + 85.0) / 15.0, 0, 1) ** 2
    fit = fit_best_effect(with_effect(df, bias), top_covariates=["rx_power_dbm"])
    assert (fit.mechanism, fit.scope, fit.explained) == ("level", "global", "library")
    assert fit.cv_rmse_m < 1.3 * NOISE


def test_time_drift_chosen():
    df = frame(2)
    t = df.time_s.to_numpy() % 1000.0
    fit = fit_best_effect(with_effect(df, 0.05 + 0.001 * t), top_covariates=["time_s"])
    assert (fit.mechanism, fit.explained) == ("drift", "library")
    assert fit.params["default"][1] == pytest.approx(0.001, abs=1e-4)


def test_mislocated_anchor_chosen():
    df = frame(3)
    true = df.copy()
    delta = np.array([0.3, 0.0, 0.0])  # A2's real position is 0.3 m off in x
    m = true.anchor_id == "A2"
    ax = true.loc[m, ["anchor_x_m", "anchor_y_m", "anchor_z_m"]].to_numpy() + delta
    tg = true.loc[m, ["tag_x_m", "tag_y_m", "tag_z_m"]].to_numpy()
    off = np.zeros(len(df))
    off[m.to_numpy()] = np.linalg.norm(tg - ax, axis=1) - df.loc[m, "true_distance_m"].to_numpy()
    fit = fit_best_effect(with_effect(df, off), top_covariates=["azimuth_deg"])
    assert (fit.mechanism, fit.explained) == ("anchor_position", "library")
    assert np.allclose(fit.params["deltas_m"]["A2"], delta, atol=0.05)


def test_nlos_bias_chosen():
    df = frame(4)
    fit = fit_best_effect(with_effect(df, np.where(df.condition == "nlos", 0.3, 0.0)), top_covariates=["condition"])
    assert (fit.mechanism, fit.scope, fit.explained) == ("offset", "condition", "library")
    lv = fit.params["levels"]
    assert lv["nlos"][0] - lv["los"][0] == pytest.approx(0.3, abs=0.01)


def test_effect_of_a_measured_only_column_is_unexplained_and_predict_helps():
    df = frame(5, n_sessions=6)
    df["humidity_pct"] = np.random.default_rng(1).uniform(20, 80, len(df))
    df = with_effect(df, 0.15 * np.sin(df.humidity_pct.to_numpy() / 4.0))
    train, test = df[df.session != "s5"], df[df.session == "s5"]
    fit = fit_best_effect(train, rng=0)  # candidate curves from the structure search
    # a curve in a column the simulator cannot produce reproduces the data but names no mechanism
    assert (fit.mechanism, fit.covariates, fit.explained) == ("smooth", ["humidity_pct"], "unexplained")
    assert fit.cv_rmse_m < 0.6 * fit.baseline_cv_rmse_m
    err = (test.measured_distance_m - test.true_distance_m).to_numpy()
    after = err - fit.predict(test)
    assert np.sqrt(np.mean(after**2)) < 0.6 * np.sqrt(np.mean(err**2))


def test_ripple_over_the_tag_position_is_a_position_curve():
    df = frame(5, n_sessions=6)
    # a ripple in the tag's x position, common to all anchors: a curve of the tag position
    # (a function the simulator can evaluate for any link), 1-D or over the floor
    df = with_effect(df, 0.15 * np.sin(2 * np.pi * df.tag_x_m.to_numpy() / 4.0))
    fit = fit_best_effect(df, rng=0)
    assert fit.explained == "library" and fit.mechanism in ("smooth", "spatial")
    assert "tag_x_m" in fit.covariates
    assert fit.cv_rmse_m < 0.6 * fit.baseline_cv_rmse_m


def test_library_predict_on_held_out_rows():
    df = frame(6)
    df = with_effect(df, df.anchor_id.map({"A0": 0.1, "A1": 0.0, "A2": -0.1, "A3": 0.05}).to_numpy())
    train, test = df[df.session != "s4"], df[df.session == "s4"]
    fit = fit_best_effect(train, top_covariates=["anchor_id"])
    err = (test.measured_distance_m - test.true_distance_m).to_numpy()
    assert np.sqrt(np.mean((err - fit.predict(test)) ** 2)) < 1.3 * NOISE < np.sqrt(np.mean(err**2))


def test_bad_input():
    df = frame(7, n_sessions=2, n_tags=5)
    with pytest.raises(ValueError, match="not in the frame"):
        fit_best_effect(df.drop(columns="measured_distance_m"), "range_error_m")
    with pytest.raises(ValueError, match="rows"):
        fit_best_effect(df, np.zeros(3))
    one = df[(df.session == "s0") & (df.tag_id == "T0")].assign(tag_x_m=5.0, tag_y_m=5.0, tag_z_m=1.0)
    one = one.drop(columns="true_distance_m")
    with pytest.raises(ValueError, match="2 cross-validation groups"):
        fit_best_effect(one)
