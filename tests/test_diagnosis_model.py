"""The range model of ``diagnose``: fitted effects, --model input, model.yaml written back and run."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import yaml
from test_diagnose import ANCHORS, NOISE, frame, inject

from uwbml.cli import main
from uwbml.devices import get_device
from uwbml.diagnosis import diagnose, write_diagnosis_report
from uwbml.diagnosis.model import RangeModel, load_range_model, predict_offsets
from uwbml.errors import ConfigError, InvalidValueError, SimulationError
from uwbml.sim.effects import apply_effects, build_effects
from uwbml.sim.links import LinkBatch

DW = get_device("dw1000")


def links(n=6, **kw):
    a = np.array([[0.0, 0.0, 2.0]] * n)
    t = np.stack([np.linspace(1, 10, n), np.linspace(0, 3, n), np.full(n, 1.0)], 1)
    return LinkBatch.from_positions(a, t, **kw)


def offsets(spec, lb):
    off, truth = apply_effects(build_effects([spec]), lb, DW, rng=0)
    return off, truth


def test_level_bias_curve_interpolates_and_is_flat_beyond_the_knots():
    lb = links(4).with_(rx_power_dbm=np.array([-110.0, -90.0, -80.0, np.nan]))
    off, _ = offsets({"name": "level_bias", "params": {"knots_dbm": [-100, -80], "values_m": [0.2, 0.0]}}, lb)
    np.testing.assert_allclose(off, [0.2, 0.1, 0.0, 0.0])
    with pytest.raises(ConfigError, match="strictly increasing"):
        build_effects([{"name": "level_bias", "params": {"knots_dbm": [-80, -100], "values_m": [0, 0]}}])


def test_condition_bias_time_drift_and_tabulated():
    lb = links(4, condition=np.array(["los", "nlos", "ndp", "los"]), session=np.array(["a", "a", "b", "b"]),
               time_s=np.array([10.0, 20.0, 5.0, 7.0]))
    off, _ = offsets({"name": "condition_bias", "params": {"per_condition_m": {"nlos": 0.3}, "default_m": 0.01}}, lb)
    np.testing.assert_allclose(off, [0.01, 0.3, 0.01, 0.01])
    off, _ = offsets({"name": "time_drift", "params": {"a_m": 0.1, "b_m_per_s": 0.01, "session_start_s": {"a": 0.0}}}, lb)
    np.testing.assert_allclose(off, [0.2, 0.3, 0.1, 0.12])  # session b starts at its first link (5 s)
    spec = {"name": "tabulated_bias", "params": {"covariate": "true_distance_m", "kind": "numeric", "cuts": [5.0],
                                                   "means_m": [-0.1, 0.1, 0.0]}}
    off, _ = offsets(spec, lb)
    np.testing.assert_allclose(off, np.where(lb.true_distance_m < 5.0, -0.1, 0.1))
    with pytest.raises(SimulationError, match="covariate 'humidity' is not available"):
        offsets({"name": "tabulated_bias", "params": {"covariate": "humidity", "kind": "categorical"}}, lb)


def test_anchor_position_error_is_exact():
    lb = links(5)
    delta = np.array([0.3, -0.2, 0.1])
    off, _ = offsets({"name": "anchor_position_error", "params": {"per_anchor_m": {str(i): list(delta) for i in ["A0", "A1", "A2", "A3", "A4"]}}}, lb)
    exact = np.linalg.norm(lb.anchor_pos_m + delta - lb.tag_pos_m, axis=1) - lb.true_distance_m
    np.testing.assert_allclose(off, exact, atol=1e-12)


def test_labels_allow_one_effect_twice():
    lb = links(3, anchor_id=np.array(["A0", "A1", "A0"]))
    spec = [{"name": "constant_offset", "params": {"offset_m": 0.1}},
            {"name": "constant_offset", "label": "constant_offset_2", "params": {"per_anchor_m": {"A1": 0.05}}}]
    off, truth = apply_effects(build_effects(spec), lb, DW, rng=0)
    np.testing.assert_allclose(off, [0.1, 0.15, 0.1])
    assert "truth_constant_offset_2_m" in truth
    with pytest.raises(ConfigError, match="listed twice"):
        build_effects([spec[0], spec[0]])


def two_effects(seed=0) -> pd.DataFrame:
    df = frame(seed)
    per_anchor = df.anchor_id.map({"A0": 0.10, "A1": -0.05, "A2": 0.20, "A3": 0.0}).to_numpy()
    level = 0.25 * np.clip((df.rx_power_dbm.to_numpy() + 85.0) / 15.0, 0, 1) ** 2
    return inject(df, per_anchor + level)


def test_loop_residual_comes_from_the_written_config_and_converges(tmp_path):
    df = two_effects()
    rep = diagnose(df)
    # two effects at once: two steps, each the right mechanism and scope (not one per-anchor level curve)
    got = [(s["mechanism"], s["scope"], s["explained"]) for s in rep["steps"]][:2]
    assert sorted(got) == [("level", "global", "library"), ("offset", "anchor_id", "library")], got
    assert all(s["config_vs_fit_max_abs_m"] < 1e-9 for s in rep["steps"])
    write_diagnosis_report(rep, tmp_path)
    model = load_range_model(tmp_path / "model.yaml")
    assert [e["name"] for e in model.effects] == [s["model_effect"]["name"] for s in rep["steps"]]
    # the written model predicts the measured ranges to the noise floor (in sample)
    off, _ = predict_offsets(model, df)
    resid = df.measured_distance_m - df.true_distance_m - off
    assert np.sqrt(np.mean(resid**2)) <= 1.1 * NOISE
    # starting from it, nothing is left to add
    again = diagnose(df, model=model)
    assert again["steps"] == [] and again["baseline"]["rmse_m"] <= 1.1 * NOISE
    assert again["geometry_only"]["rmse_m"] > 3 * NOISE


def test_model_option_declares_part_of_the_truth(tmp_path):
    df = two_effects(1)
    cfg = tmp_path / "declared.yaml"
    cfg.write_text(yaml.safe_dump({"effects": [
        {"name": "constant_offset", "params": {"per_anchor_m": {"A0": 0.10, "A1": -0.05, "A2": 0.20, "A3": 0.0}}}]}))
    rep = diagnose(df, model=load_range_model(cfg))
    assert rep["baseline"]["rmse_m"] < rep["geometry_only"]["rmse_m"]
    assert (rep["steps"][0]["mechanism"], rep["steps"][0]["scope"]) == ("level", "global")
    assert rep["final"]["rmse_m"] <= 1.2 * NOISE
    assert rep["model_effects"][0]["name"] == "constant_offset" and len(rep["model_effects"]) == len(rep["steps"]) + 1

    from uwbml.io import write_parquet

    data = df.drop(columns=["humidity_pct"]).assign(dataset="synthetic", epoch=np.arange(len(df)) // len(ANCHORS))
    write_parquet(data, tmp_path / "d.parquet")
    assert main(["diagnose", str(tmp_path / "d.parquet"), "--out", str(tmp_path / "rep"), "--model", str(cfg)]) == 0
    out = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert out["steps"][0]["effect"] == "level(rx_power_dbm)@global"
    bad = tmp_path / "bad.yaml"
    bad.write_text("effects:\n  - {name: constnt_offset}\n")
    assert main(["diagnose", str(tmp_path / "d.parquet"), "--out", str(tmp_path / "r2"), "--model", str(bad)]) == 2


def test_written_model_runs_in_the_simulator(tmp_path):
    from uwbml.sim.config import load_simulation_config
    from uwbml.sim.simulator import simulate_links

    rep = diagnose(two_effects())
    write_diagnosis_report(rep, tmp_path)
    cfg = load_simulation_config(tmp_path / "model.yaml")
    lb = links(8, anchor_id=np.array(["A0", "A1", "A2", "A3"] * 2))
    res = simulate_links(lb.with_(condition=np.full(8, "los")), "dw1000", rng=1, config=cfg)
    table = res.table.to_pandas()
    model = load_range_model(tmp_path / "model.yaml")
    # every fitted effect ran in the simulator; the per-anchor offsets exactly as written
    # (the level curve sees the simulator's own per-direction received power, so it is not compared)
    for e in model.effects:
        assert f"truth_{e.get('label') or e['name']}_m" in table.columns
    sb = next(e for e in model.effects if e["name"] == "scoped_bias" and e["params"]["mechanism"] == "offset")
    co = sb["params"]
    expect = table["anchor_id"].map({k: v[0] for k, v in co["coefficients"].items()}).fillna(co["default"][0])
    col = f"truth_{sb.get('label') or sb['name']}_m"
    np.testing.assert_allclose(table[col].to_numpy(float), expect.to_numpy(float), atol=1e-12)


def test_range_model_rejects_bad_effects(tmp_path):
    with pytest.raises(ConfigError, match="unknown parameter"):
        RangeModel([{"name": "constant_offset", "params": {"offst_m": 1}}])
    p = tmp_path / "m.yaml"
    p.write_text("effects: 3\n")
    with pytest.raises(ConfigError, match="must be a list"):
        load_range_model(p)


def test_simulator_as_the_model_leaves_only_the_undeclared_effect():
    """Measured = one simulated draw per row (DW1000, LOS and concrete, 802.15.4a office) plus an
    undeclared per-anchor offset.  With ``simulate:`` the model predicts each geometry's median
    simulated error, so the concrete NLOS bias is predicted and the offset is what is left."""
    from uwbml.diagnosis.cir_level import simulate_matching

    g = np.random.default_rng(3)
    rows = []
    for s in range(4):
        for k in range(12):
            tx, ty = g.uniform(2, 10), g.uniform(2, 10)
            cond = "concrete" if k % 3 == 0 else "los"
            for a, (ax, ay, az) in ANCHORS.items():
                rows.append(dict(session=f"s{s}", anchor_id=a, tag_id=f"T{k}", device="dw1000", condition=cond,
                                 anchor_x_m=ax, anchor_y_m=ay, anchor_z_m=az, tag_x_m=tx, tag_y_m=ty, tag_z_m=1.0,
                                 time_s=float(k)))
    geo = pd.DataFrame(rows)
    meas = simulate_matching(geo.loc[np.repeat(geo.index, 3)].reset_index(drop=True), rng=11)
    src = geo.loc[np.repeat(geo.index, 3)].reset_index(drop=True).iloc[meas["epoch"].to_numpy()].reset_index(drop=True)
    df = src.assign(true_distance_m=meas["true_distance_m"].to_numpy(), rx_power_dbm=meas["rx_power_dbm"].to_numpy(),
                    measured_distance_m=meas["measured_distance_m"].to_numpy())
    inj = {"A0": 0.15, "A1": -0.10, "A2": 0.0, "A3": 0.25}
    df["measured_distance_m"] += df.anchor_id.map(inj)
    model = RangeModel(simulate={"draws": 16, "seed": 0})
    rep = diagnose(df, model=model, max_steps=2)
    geo_only = diagnose(df, max_steps=0)
    assert rep["baseline"]["rmse_m"] < geo_only["baseline"]["rmse_m"]  # the NLOS bias is in the model
    first = rep["steps"][0]
    assert (first["mechanism"], first["scope"], first["covariates"]) == ("offset", "anchor_id", ["anchor_id"])
    p = first["model_effect"]["params"]
    got = {a: p["coefficients"][a][0] for a in inj}
    # 3 draws x 48 geometries per anchor; the sim's own per-geometry spread (a few cm) bounds this
    assert all(abs(got[a] - inj[a]) < 0.05 for a in inj), got


def test_wall_clock_time_effects_are_refused_on_relative_times():
    # an effect fitted on a recording's Unix time_s (Hanyang's are ~1.72e9 s) is that recording's
    # calendar: on simulated links (time from 0) a drift would add decades of drift and a step would
    # never come, so applying one to the other time base is an error naming both ranges (issue 19)
    t0 = 1.7237e9
    drift = {"name": "scoped_bias", "params": {"mechanism": "drift", "covariate": "time_s", "t_ref_s": t0,
                                                "default": [0.1, 0.001]}}
    on_clock = links(4, time_s=t0 + np.array([0.0, 10.0, 20.0, 30.0]))
    off, _ = offsets(drift, on_clock)
    np.testing.assert_allclose(off, [0.1, 0.11, 0.12, 0.13])  # same time base: the fitted drift
    relative = links(4, time_s=np.array([0.0, 10.0, 20.0, 30.0]))
    with pytest.raises(InvalidValueError, match=r"wall-clock \(Unix\) times .* time_in_session_s"):
        offsets(drift, relative)
    step = {"name": "scoped_bias", "params": {"mechanism": "step", "covariate": "time_s", "default": [0.0, 0.2],
                                               "default_change": 15.0}}
    np.testing.assert_allclose(offsets(step, relative)[0], [0.0, 0.0, 0.2, 0.2])
    with pytest.raises(InvalidValueError, match="fitted on relative times"):
        offsets(step, on_clock)
    lookup = {"name": "tabulated_bias", "params": {"covariate": "time_s", "kind": "numeric", "cuts": [t0 + 15.0],
                                                   "means_m": [0.0, 0.3, 0.0]}}
    np.testing.assert_allclose(offsets(lookup, on_clock)[0], [0.0, 0.0, 0.3, 0.3])
    with pytest.raises(InvalidValueError, match="tabulated_bias of 'time_s' was fitted on wall-clock"):
        offsets(lookup, relative)
    # time in session is relative on both sides: never refused
    rel = {"name": "scoped_bias", "params": {"mechanism": "drift", "covariate": "time_in_session_s", "t_ref_s": 0.0,
                                              "default": [0.0, 0.01]}}
    np.testing.assert_allclose(offsets(rel, links(4, session=np.array(["a"] * 4), time_s=on_clock.time_s))[0],
                               [0.0, 0.1, 0.2, 0.3])
    # and a model file that holds one says so in its header
    m = RangeModel([{**drift, "label": "calendar_drift"}, rel])
    assert m.wall_clock_effects() == ["calendar_drift"]
    assert m.with_effect(lookup).wall_clock_effects() == ["calendar_drift", "tabulated_bias"]


def test_model_file_header_names_wall_clock_effects(tmp_path):
    drift = {"name": "scoped_bias", "label": "calendar_drift",
             "params": {"mechanism": "drift", "covariate": "time_s", "t_ref_s": 1.7237e9, "default": [0.1, 0.001]}}
    text = RangeModel([drift]).write(tmp_path / "m.yaml", header="# fitted").read_text()
    assert text.startswith("# fitted\n# calendar_drift: functions of this recording's wall-clock time_s")
    assert "refuses" not in RangeModel([]).write(tmp_path / "n.yaml", header="# fitted").read_text()
