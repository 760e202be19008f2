"""The CIR-level loop (issue 13 item 5): session-fold two-sample test, estimators that recover a
known setting, the loop finding a changed setting on synthetic "measurements", and its fitted
setup reloaded as plain YAML."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import yaml

from uwbml.diagnosis.cir_effects import (
    CANDIDATES,
    TRACE_TABLE,
    FitContext,
    estimate_dc_offset,
    estimate_diffuse_tail,
    estimate_gain_compression,
    estimate_link_tail,
    estimate_noise_model,
    estimate_saturation_level,
    estimate_symbols_available,
    fit_gain_compression,
)
from uwbml.diagnosis.cir_level import split_sessions
from uwbml.diagnosis.cir_loop import _Evaluator, run_cir_loop, sampling_floor
from uwbml.diagnosis.cir_setup import CirSetup, simulate_matching
from uwbml.diagnosis.cir_twosample import classifier_test
from uwbml.features.cir_shape import CIR_ALL_FEATURES, cir_level_features, diag_values

DEV = "dw1000"


def _geometry(sessions: int = 12, rows: int = 40, seed: int = 0) -> pd.DataFrame:
    """Static geometries: ``sessions`` anchor-tag pairs (conditions in turn), ``rows`` frames each."""
    r = np.random.default_rng(seed)
    d = r.uniform(1.5, 7.0, sessions)
    cond = np.array(["los", "nlos", "ndp"])[np.arange(sessions) % 3]
    s = np.repeat(np.arange(sessions), rows)
    return pd.DataFrame({
        "device": DEV, "session": [f"s{i:02d}" for i in s], "anchor_x_m": 0.0, "anchor_y_m": 0.0,
        "anchor_z_m": 1.5, "tag_x_m": d[s], "tag_y_m": 0.0, "tag_z_m": 1.2, "condition": cond[s],
    })


def _features(sim: pd.DataFrame) -> pd.DataFrame:
    f = cir_level_features(sim)
    f["session"] = sim["session"].to_numpy()
    return f


# ---- the two-sample test -----------------------------------------------------------
def test_session_folds_remove_the_static_channel_artefact():
    # the *same* setup on both sides, one with a static channel per session (as measured rows
    # are), the other with a channel per row: random-row folds let the classifier learn the
    # sessions' clusters, session folds do not
    geo = _geometry(18, 30, seed=1)
    setup = CirSetup().with_overrides({"device.toa.first_path_per_frame": True}, DEV)
    static = _features(simulate_matching(geo, setup=setup, rng=2, static_sessions=True))
    per_row = _features(simulate_matching(geo, setup=CirSetup(), rng=3))
    assert len(static) == len(geo) and set(static["session"]) == set(geo["session"])
    t = classifier_test(static, per_row, CIR_ALL_FEATURES, seed=0, importance_repeats=1)
    assert t["folds"] == "session" and t["n_sessions"] == 18
    assert t["auc_rows"] > 0.9
    # the null AUC of session folds scatters by ~0.08 over draws of 11-18 sessions (0.39-0.71
    # measured on the Kolakowski geometries): 0.75 is three of those above 0.5
    assert t["auc"] < 0.75
    assert set(t["importance"]) == set(CIR_ALL_FEATURES)


# ---- estimators recover what the simulator was told ----------------------------------
TRUE_ACC = {"symbols_quantiles": [600.0, 1000.0], "saturation_level": 16384.0, "gain_db": -14.0,
            "noise_std": 80.0, "noise_ref_symbols": 600.0, "self_noise_db": -22.0,
            "dc_per_symbol": [0.12, -0.05], "dc_spread_per_symbol": 0.03}


@pytest.fixture(scope="module")
def accumulated():
    geo = _geometry(12, 40, seed=4)
    truth = CirSetup().with_overrides({"device.accumulator": TRUE_ACC}, DEV)
    return geo, truth, simulate_matching(geo, setup=truth, rng=5)


def test_estimators_recover_the_accumulator(accumulated):
    _, _, sim = accumulated
    n = diag_values(sim, "RXPACC")
    assert (n < 600).mean() > 0.2  # some links saturated before the symbols ran out
    level = estimate_saturation_level(sim)
    # the noisy stop puts the largest components in [level, level + one symbol): the minimum of
    # the spike is the level to within the noise (~0.5 %)
    assert level == pytest.approx(16384.0, rel=0.01)
    q = estimate_symbols_available(sim, saturation_level=level)
    assert q[0] >= 600 - 1 and q[-1] <= 1000 + 1 and np.median(q) == pytest.approx(800.0, rel=0.05)
    est = estimate_noise_model(sim)["accumulator"]
    # 480 rows, each std from ~700 taps: the thermal and self-noise parts are separable because
    # N and the peak vary independently enough; 10 % and 1.5 dB are several standard errors
    thermal_at_ref = est["noise_std"] * np.sqrt(600.0 / est["noise_ref_symbols"])
    assert thermal_at_ref == pytest.approx(80.0, rel=0.1)
    assert est["self_noise_db"] == pytest.approx(-22.0, abs=1.5)
    dc = estimate_dc_offset(sim)
    # per-row DC over N scatters by 0.03 (the spread) / sqrt(480) in the median: 0.005 is > 3 std
    np.testing.assert_allclose(dc["dc_per_symbol"], [0.12, -0.05], atol=0.005)
    assert dc["dc_spread_per_symbol"] == pytest.approx(0.03, rel=0.25)


def test_diffuse_tail_estimate_finds_the_missing_tail():
    geo = _geometry(12, 30, seed=6)
    tail = {"gain_db_per_ns": -72.0, "decay_ns": 15.0}
    truth = CirSetup().with_overrides({"channel.diffuse_tail": tail}, DEV)
    measured = simulate_matching(geo, setup=truth, rng=7)
    ev = _Evaluator(measured, CIR_ALL_FEATURES, 8, DEV, 3, 0)
    ctx = FitContext(frame=measured, features=ev.meas, setup=CirSetup(), seed=8, device_id=DEV,
                     simulate=ev.simulate, distance=ev.condition_distance, simulate_rows=ev.rows)
    est = estimate_diffuse_tail(ctx)["channel.diffuse_tail"]
    # the typical (median) profile difference is fitted where the tail is above the noise: the
    # 802.15.4a rays of the two simulations differ too, hence the generous bands
    assert est["decay_ns"] == pytest.approx(15.0, rel=0.3)
    assert est["gain_db_per_ns"] == pytest.approx(-72.0, abs=3.0)


def _context(measured: pd.DataFrame, setup: CirSetup) -> FitContext:
    ev = _Evaluator(measured, CIR_ALL_FEATURES, 8, DEV, 3, 0)
    return FitContext(frame=measured, features=ev.meas, setup=setup, seed=8, device_id=DEV,
                      simulate=ev.simulate, distance=ev.condition_distance, simulate_rows=ev.rows)


def test_fit_gain_compression_closed_form():
    x = np.linspace(-90.0, -55.0, 15)
    y = x - 17.0 - 10.0 * np.log10(1.0 + 10.0 ** ((x + 65.0) / 10.0))
    k, c, rms = fit_gain_compression(x, y + np.random.default_rng(0).normal(0.0, 0.1, x.size))
    # 15 points with 0.1 dB noise: knee to a few tenths of a dB (the grid is 0.25 dB)
    assert k == pytest.approx(-65.0, abs=0.5) and c == pytest.approx(-17.0, abs=0.2) and rms < 0.2
    k, c, _ = fit_gain_compression(x, x - 17.0)  # linear: no knee inside the data
    assert k is None and c == pytest.approx(-17.0)
    with pytest.raises(ValueError, match=">= 3 finite"):
        fit_gain_compression([1.0, np.nan], [1.0, 2.0])


def test_gain_compression_estimate_finds_the_knee():
    geo = _geometry(12, 30, seed=6)
    acc = {**TRUE_ACC, "agc_knee_dbm": -72.0}
    measured = simulate_matching(geo, setup=CirSetup().with_overrides({"device.accumulator": acc}, DEV), rng=7)
    start = CirSetup().with_overrides({"device.accumulator": TRUE_ACC}, DEV)
    est = estimate_gain_compression(_context(measured, start))["device.accumulator"]
    # one point per session (12), each a median of 30 rows whose shadowing and multipath scatter
    # the RX level by a few dB: the knee to 2 dB (-73.1 and -71.8 on two geometries)
    assert est["agc_knee_dbm"] == pytest.approx(-72.0, abs=2.0)
    # no compression in the measurement: no knee
    plain = simulate_matching(geo, setup=start, rng=7)
    assert estimate_gain_compression(_context(plain, start)) is None


def test_link_tail_estimate_recovers_level_decay_and_spread():
    # static sessions (one channel each, as measured), a tail that follows the direct path with a
    # link-to-link spread; fitted from a setup without any tail
    geo = _geometry(24, 20, seed=6)
    tail = {"gain_db_per_ns": -62.0, "decay_ns": 15.0, "distance_exponent": 2.0, "gain_spread_db": 4.0,
            "decay_spread": 0.2, "extent_decays": 12.0}
    truth = CirSetup().with_overrides({"channel.diffuse_tail": tail, "device.toa.first_path_per_frame": True}, DEV)
    measured = simulate_matching(geo, setup=truth, rng=7, static_sessions=True)
    est = estimate_link_tail(_context(measured, CirSetup()), distance_exponent=2.0)["channel.diffuse_tail"]
    # the median profiles of the two simulations differ by their 802.15.4a rays too: level to
    # 3 dB, decay to 20 % (-59.8 dB, 15.9 ns here)
    assert est["gain_db_per_ns"] == pytest.approx(-62.0, abs=3.0)
    assert est["decay_ns"] == pytest.approx(15.0, rel=0.2)
    assert est["distance_exponent"] == 2.0 and est["extent_decays"] == 12.0
    # the per-session fits scatter by their own noise as well as by the spread: the spread's
    # estimate is an upper one (4.5 dB for 4; 0.39 for 0.2 here), within a factor of 2.5
    assert 2.0 < est["gain_spread_db"] < 10.0
    assert 0.1 < est["decay_spread"] < 0.5
    assert -1.0 <= est["spread_correlation"] <= 1.0


# ---- the loop on synthetic measurements ----------------------------------------------
@pytest.fixture(scope="module")
def synthetic_loop():
    # the "measured" CIRs: the default simulator plus a DC offset and coloured noise, drawn here
    # (not planted in the loop), against a start from the defaults
    r = np.random.default_rng(2026)
    dev_sd = None
    from uwbml.devices import get_device
    from uwbml.sim.accumulator import per_symbol_scale
    from uwbml.sim.cir import noise_power_mw

    dev = get_device(DEV)
    dev_sd = np.sqrt(noise_power_mw(dev) / 2.0) * per_symbol_scale(dev.power_formula, CirSetup().with_overrides(
        {"device.accumulator": {}}, DEV).device.accumulator)  # thermal noise per symbol, native
    dc = (r.uniform(0.3, 0.6) * dev_sd * np.exp(1j * r.uniform(0, 2 * np.pi)))
    a = r.uniform(0.5, 1.0)
    truth_acc = {"dc_per_symbol": [float(dc.real), float(dc.imag)], "noise_filter_re": [1.0, a],
                 "noise_filter_im": [0.0, 0.0]}
    geo = _geometry(12, 40, seed=9)
    measured = simulate_matching(geo, setup=CirSetup().with_overrides({"device.accumulator": truth_acc}, DEV), rng=10)
    measured["session"] = geo["session"].to_numpy()[measured["epoch"].to_numpy()]
    fit_m, test_m = split_sessions(measured)
    res = run_cir_loop(measured, fit_mask=fit_m, test_mask=test_m, setup=CirSetup(), max_steps=3, top_features=2,
                       importance_repeats=2, folds=4, fallback=False, rng=11, progress=False)
    return {"truth": truth_acc, "lag1": a / (1 + a**2), "res": res, "geo": geo}


def test_loop_finds_the_changed_setting_and_lowers_the_auc(synthetic_loop):
    res = synthetic_loop["res"]
    steps = res["steps"]
    assert steps[0]["step"] == 0 and steps[0]["added"] == "start"
    # the DC offset is 4-10 dB above the noise floor's mean (-28 dB for white noise) and the
    # colour a lag-1 correlation of 0.4-0.5: a classifier separates the start perfectly
    assert steps[0]["auc"] > 0.95
    added = {s["added"]: s for s in steps[1:]}
    assert {"accumulator_dc", "noise_colour"} <= set(added)
    assert added["accumulator_dc"]["traced_from"] == "dc_offset_db"
    assert added["noise_colour"]["traced_from"] == "noise_lag1_corr"
    # fitted: the DC per symbol to the estimator's precision (480 rows: ~2 %), the colour's lag 1
    acc = res["setup"].device.accumulator
    np.testing.assert_allclose(acc.dc_per_symbol, synthetic_loop["truth"]["dc_per_symbol"], rtol=0.1, atol=0.02)
    # with both added the sets are the same simulator: the held-out session-fold AUC is at its
    # null (~0.5, std ~0.1 over 6 held-out sessions)
    last = steps[-1]
    assert last["auc"] < 0.75 and last["auc_fit"] < 0.75
    assert last["w_iqr"]["dc_offset_db"] < 0.3 and last["w_iqr"]["noise_lag1_corr"] < 0.3
    assert all(set(s) >= {"step", "added", "traced_from", "parameters", "auc", "auc_fit", "w_iqr", "max_w_iqr",
                          "top_features"} for s in steps)
    assert res["goal"]["auc_max"] == 0.75 and res["goal"]["w_iqr_max"] == 0.3


def test_loop_setup_reloads_from_plain_yaml(synthetic_loop, tmp_path):
    from uwbml.diagnosis.model import cir_setup

    res = synthetic_loop["res"]
    path = tmp_path / "fitted.yaml"
    body = {"device": DEV, "condition_map": dict(CirSetup().condition_map), "overrides": res["overrides"]}
    path.write_text(yaml.safe_dump(body, sort_keys=False))
    reloaded, _ = cir_setup(path)
    geo = synthetic_loop["geo"].iloc[:60]
    a = simulate_matching(geo, setup=res["setup"], rng=12)
    b = simulate_matching(geo, setup=reloaded, rng=12)
    np.testing.assert_array_equal(np.stack(a["cir_re"].to_numpy()), np.stack(b["cir_re"].to_numpy()))
    np.testing.assert_array_equal(a["measured_distance_m"], b["measured_distance_m"])


def test_sampling_floor_of_a_perfect_simulator():
    geo = _geometry(12, 30, seed=13)
    fl = sampling_floor(geo, CirSetup(), rng=14)
    assert set(fl["w_iqr"]) == set(CIR_ALL_FEATURES) and fl["n_sessions"] == 12
    assert fl["auc_rows"] > 0.9 and fl["auc"] < 0.8  # see test_session_folds_...
    assert fl["max_w_iqr"] > 0  # a sample of 12 channels is not the ensemble


def test_loop_input_errors():
    geo = _geometry(6, 5)
    m = np.ones(len(geo), bool)
    half = np.arange(len(geo)) < 10
    with pytest.raises(ValueError, match="overlap"):
        run_cir_loop(geo, fit_mask=m, test_mask=half, rng=0)
    with pytest.raises(ValueError, match="unknown candidate"):
        run_cir_loop(geo, fit_mask=half, test_mask=~half, trace={"energy": ("no_such_effect",)}, rng=0)
    assert set(c for v in TRACE_TABLE.values() for c in v) <= set(CANDIDATES)
