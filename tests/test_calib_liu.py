"""Antenna-delay calibration (seed 000 Liu et al. TWS-IFE, Decawave APS014 baseline)."""

from __future__ import annotations

import json
import runpy
import sys

import numpy as np
import pandas as pd
import pytest

from uwbml.errors import ConfigError, DataValidationError, SchemaError
from uwbml.mitigation.calibration.antenna_delay import (
    METRES_PER_DW_UNIT,
    AntennaDelayCalibration,
    CalibrationWarning,
    SimulatedDelayNetwork,
    calibrate_aps014,
    calibrate_from_frame,
    calibrate_tws_ife,
    direction_score,
    distance_sampling,
    extend_calibration,
    ife_errors,
    ife_step_set,
    load_antenna_delay_options,
    median_filter,
    slow_down_factor,
    tws_initial_bounds,
    tws_update,
)
from uwbml.paths import repo_root

TRUE_UNITS = [32860.25, 32860.25, 32884.75]  # mean of seed 000 Table II IFE values per device


# ---- algorithm units -----------------------------------------------------------
def test_metres_per_unit_matches_seed():
    # seed 000 Sec. III-B: one DW time unit "corresponds to a distance of approximately 0.0047 m"
    assert METRES_PER_DW_UNIT == pytest.approx(0.0047, abs=5e-5)


def test_median_filter_bounds():
    med, keep = median_filter([[5.0, 5.04, 5.05, 5.051, 4.9, 5.0]], 0.05)
    assert med[0] == pytest.approx(5.02)
    assert keep[0].tolist() == [True, True, True, True, False, True]  # |d - 5.02| <= 0.05


def test_distance_sampling_rejects_outliers_and_counts_draws():
    rng = np.random.default_rng(0)
    calls = []

    def measure(idx, n):
        calls.append((idx.copy(), n))
        x = 5.0 + 0.01 * rng.standard_normal((idx.size, n))
        if len(calls) == 1:
            x[:, 0] += 3.0  # one gross outlier per pair in the first batch
        return x

    d, used = distance_sampling(measure, 2, n_effective=10, bound_m=0.05, max_draws=100)
    np.testing.assert_allclose(
        d, 5.0, atol=0.02
    )  # 10 in-bound samples of std 1 cm: median within 2 cm
    assert np.all(used > 10)  # the rejected first-batch outlier forced extra draws
    # a pair that never gives in-bound samples yields NaN after max_draws, not a silent value
    d2, used2 = distance_sampling(lambda idx, n: rng.uniform(0, 10, (idx.size, n)), 1, max_draws=30)
    assert np.isnan(d2[0]) and used2[0] >= 30


def test_eq6_initial_bounds():
    # zero delays, equal combined delay T: every error is c*LSB*T -> centre T, width 2*delta_t
    t = 32870.0
    lo, hi = tws_initial_bounds([t * METRES_PER_DW_UNIT] * 6, delta_t_units=500)
    assert (lo, hi) == pytest.approx((t - 500, t + 500))
    lo, hi = tws_initial_bounds([1.0, 2.0], 500)  # eq. (6) uses the maximum error
    assert (lo + hi) / 2 == pytest.approx(2.0 / METRES_PER_DW_UNIT)
    with pytest.raises(DataValidationError, match="finite"):
        tws_initial_bounds([np.nan], 500)


def test_eq7_direction_and_algorithm2_update():
    assert direction_score([4.9] * 6, 5.0) == 6  # all short: delays set too large
    assert direction_score([5.1] * 6, 5.0) == -6
    assert direction_score([4.9, 5.1, 4.9, 5.1, 4.9, 5.1], 5.0) == 0
    assert tws_update(0.0, 100.0, 50.0, 2) == (0.0, 50.0)  # delta > 0 -> T_up = T
    assert tws_update(0.0, 100.0, 50.0, -2) == (50.0, 100.0)  # delta < 0 -> T_down = T
    # delta = 0 -> both bounds move in by eq. (8) with alpha = 0.2
    assert slow_down_factor(100.0, 0.0, 0.2) == pytest.approx(20.0)
    assert tws_update(0.0, 100.0, 50.0, 0, 0.2) == pytest.approx((20.0, 80.0))


def test_ife_steps_and_errors():
    odd = ife_step_set(32871)
    even = ife_step_set(32870)
    assert odd.tolist() == [2, 4, 6, 8, 10, 12] * 2  # Algorithm 3 line 2
    assert even.tolist() == [1, 3, 5, 7, 9, 11] * 2  # line 4
    s1, s2 = ife_errors([5.0, 5.1, 4.9, 5.0, 5.0, 5.0], 5.0)
    assert s1 == pytest.approx(0.2) and s2 == pytest.approx(0.2)
    s1, s2 = ife_errors([5.1] * 6, 5.0)
    assert s1 == pytest.approx(0.6) and s2 == pytest.approx(0.0)


def test_options_yaml_and_bad_options():
    opt = load_antenna_delay_options()
    assert (opt.ds_n_effective, opt.ds_bound_m, opt.tws_delta_t_units, opt.tws_alpha) == (
        10,
        0.05,
        500,
        0.2,
    )
    with pytest.raises(ConfigError, match="unknown antenna-delay options"):
        load_antenna_delay_options(bogus=1)
    with pytest.raises(ConfigError, match="tws_alpha"):
        opt.replace(tws_alpha=0.7)


# ---- simulation and recovery ------------------------------------------------------
def test_simulated_offset_matches_seed_fig2():
    # seed 000 Fig. 2(b): with zero delay settings two devices at 0.5 m read ~153.98 + 0.5 m
    net = SimulatedDelayNetwork.from_combined_units([32870.0, 32870.0], rng=0, outlier_rate=0.0)
    d = net.range_m([0], [1], 0.5, np.zeros(2), 400)
    assert np.median(d) - 0.5 == pytest.approx(
        32870 * METRES_PER_DW_UNIT, abs=0.12
    )  # + level bias (<12 cm)
    assert net.exchanges == 400


def test_tws_ife_recovers_known_delays():
    errs_tws, errs_ife = [], []
    for seed in range(3):
        net = SimulatedDelayNetwork.from_combined_units(TRUE_UNITS, rng=seed)
        cal = calibrate_tws_ife(net, distance_m=5.01)
        errs_ife.append(np.asarray(cal.combined_delay_units) - TRUE_UNITS)
        errs_tws.append(cal.info["coarse_units"] - np.asarray(TRUE_UNITS))
        assert cal.info["exchanges"] > 60 * (cal.info["tws_iterations"] + 72)  # >= N*6 per DS call
    e = np.abs(np.concatenate(errs_ife))
    # TWS gives one common value: the median pair delay 32872.5 (+-noise), i.e. ~12 units off per device.
    # IFE must resolve the per-device spread: each device within 16 units (7.5 cm of range, twice the
    # Monte Carlo max of experiments/calib_liu.py), and on average better than TWS by a factor of 2.
    assert e.max() < 16
    assert e.mean() < 0.5 * np.abs(np.concatenate(errs_tws)).mean()


def test_aps014_and_extension_recover_delays():
    net = SimulatedDelayNetwork.random(5, rng=3)
    true = net.true_combined_units
    dw = calibrate_aps014(net, distance_m=5.01, rng=0)
    # 200 averaged exchanges per ordered pair: mean error <~ 0.6 cm per pair -> delays within 5 units
    np.testing.assert_allclose(dw.combined_delay_units, true[:3], atol=5)
    ext = extend_calibration(net, dw, [3, 4], distance_m=5.01)
    assert ext.device_ids == ["0", "1", "2", "3", "4"]
    # 6 DS medians per new device (std ~0.8 cm each, *2/c/LSB) -> within 8 units
    np.testing.assert_allclose(ext.combined_delay_units[3:], true[3:], atol=8)
    with pytest.raises(ValueError, match="already calibrated"):
        extend_calibration(net, dw, [1])
    with pytest.raises(ValueError, match="three distinct devices"):
        calibrate_tws_ife(net, devices=(0, 1))


# ---- calibration object ------------------------------------------------------------
def _cal():
    return AntennaDelayCalibration(
        ["a", "b", "c"],
        [32870.0, 32860.0, 32880.0],
        method="tws_ife",
        info={"exchanges": np.int64(5)},
    )


def test_apply_round_trip_and_missing():
    cal = _cal()
    df = pd.DataFrame(
        {
            "tag_id": ["a", "b", "x"],
            "anchor_id": ["b", "c", "a"],
            "measured_distance_m": [160.0, 160.0, 1.0],
        }
    )
    with pytest.raises(DataValidationError, match="uncalibrated nodes \\['x'\\]"):
        cal.apply(df)
    out = cal.apply(df, on_missing="flag")
    expect = 160.0 - 0.5 * METRES_PER_DW_UNIT * (32870 + 32860)
    assert out["measured_distance_m"].iloc[0] == pytest.approx(expect)
    assert out["calibration_status"].tolist() == ["calibrated", "calibrated", "unknown_device"]
    assert (
        out["measured_distance_m"].iloc[2] == 1.0
        and out["uncalibrated_distance_m"].iloc[0] == 160.0
    )
    # round trip: ranges simulated with known delays are corrected to the truth
    net = SimulatedDelayNetwork.from_combined_units(
        TRUE_UNITS, rng=5, outlier_rate=0.0, rsl_jitter_db=0.0
    )
    raw = net.range_m([0, 1, 2], [1, 2, 0], 5.01, np.zeros(3), 500)  # level bias is 0 at 5.01 m
    truth = AntennaDelayCalibration(["0", "1", "2"], net.true_combined_units)
    df = pd.DataFrame(
        {
            "tag_id": np.repeat([0, 1, 2], 500),
            "anchor_id": np.repeat([1, 2, 0], 500),
            "measured_distance_m": raw.ravel(),
        }
    )
    fixed = truth.apply(df)
    # residual = timestamp noise (std ~2 cm) + quantisation: mean of 1500 within 3 mm of 5.01 m
    assert fixed["measured_distance_m"].mean() == pytest.approx(5.01, abs=0.003)
    with pytest.raises(SchemaError, match="tag_id"):
        cal.apply(pd.DataFrame({"measured_distance_m": [1.0]}))


def test_to_dict_json_round_trip():
    cal = _cal()
    d = json.loads(json.dumps(cal.to_dict()))
    assert d["kind"] == "antenna_delay" and d["schema_version"] == 1
    assert d["devices"][0]["combined_delay_s"] == pytest.approx(32870 * 15.65e-12, rel=1e-3)
    back = AntennaDelayCalibration.from_dict(d)
    assert (
        back.device_ids == cal.device_ids and back.combined_delay_units == cal.combined_delay_units
    )
    assert back.info == {"exchanges": 5}
    with pytest.raises(ConfigError, match="kind"):
        AntennaDelayCalibration.from_dict({"kind": "bias"})
    with pytest.raises(DataValidationError, match="unique"):
        AntennaDelayCalibration(["a", "a"], [1.0, 2.0])


# ---- calibrate_from_frame ------------------------------------------------------------
def _frame(n_dev=4, n=40, rng=0, nlos_pair=None, **net_kw):
    net = SimulatedDelayNetwork.random(n_dev, rng=rng, **net_kw)
    ini, res = np.nonzero(~np.eye(n_dev, dtype=bool))
    d = net.range_m(ini, res, 5.01, np.zeros(n_dev), n)
    if nlos_pair is not None:
        d[nlos_pair] += 0.15  # a blocked pair: all its ranges long by 15 cm
    df = pd.DataFrame(
        {
            "tag_id": np.repeat(ini, n),
            "anchor_id": np.repeat(res, n),
            "measured_distance_m": d.ravel(),
            "true_distance_m": 5.01,
            "device": "dw1000",
        }
    )
    return net, df


def test_calibrate_from_frame_recovers_and_corrects():
    net, df = _frame()
    cal = calibrate_from_frame(df)
    # 12 pair medians of ~40 samples (std ~0.4 cm each): least squares over 4 nodes within 3 units
    np.testing.assert_allclose(cal.combined_delay_units, net.true_combined_units, atol=3)
    fixed = cal.apply(df)
    assert fixed["measured_distance_m"].median() == pytest.approx(5.01, abs=0.01)
    assert json.loads(json.dumps(cal.to_dict()))["method"] == "frame_lstsq"


def test_calibrate_from_frame_failure_cases():
    _, df = _frame()
    with pytest.raises(SchemaError, match="true_distance_m"):
        calibrate_from_frame(df.drop(columns="true_distance_m"))
    with pytest.raises(DataValidationError, match=">= 3 nodes"):
        calibrate_from_frame(df[df["tag_id"].isin([0, 1]) & df["anchor_id"].isin([0, 1])])
    with pytest.raises(DataValidationError, match="frame_min_samples"):
        calibrate_from_frame(df.groupby(["tag_id", "anchor_id"]).head(5))
    # tag-anchor ranges only (0,1 ranging 2,3): bipartite -> not identifiable
    bip = df[df["tag_id"].isin([0, 1]) & df["anchor_id"].isin([2, 3])]
    with pytest.raises(DataValidationError, match="bipartite"):
        calibrate_from_frame(bip)
    # heterogeneous devices -> warning
    het = df.assign(device=np.where(df["tag_id"] == 0, "dw3000", "dw1000"))
    with pytest.warns(CalibrationWarning, match="heterogeneous"):
        calibrate_from_frame(het)
    # NLOS on one pair (+15 cm) -> residual warning; +60 cm -> error
    _, nlos = _frame(nlos_pair=1)
    with pytest.warns(CalibrationWarning, match="residual"):
        calibrate_from_frame(nlos)
    bad = nlos.copy()
    sel = (bad["tag_id"] == 0) & (bad["anchor_id"] == 2)
    bad.loc[sel, "measured_distance_m"] += 0.6
    with pytest.raises(DataValidationError, match="NLOS or inconsistent"):
        calibrate_from_frame(bad)
    # three nodes: no redundancy -> warned that inconsistency is undetectable
    tri = df[df["tag_id"].isin([0, 1, 2]) & df["anchor_id"].isin([0, 1, 2])]
    with pytest.warns(CalibrationWarning, match="no redundant"):
        calibrate_from_frame(tri)


# ---- experiment --------------------------------------------------------------------
def test_quick_experiment_runs(tmp_path, monkeypatch):
    # the script wrapper end to end (uwbml.experiments.calib_liu through cli_main)
    monkeypatch.setattr(sys, "argv", ["calib_liu.py", "--out", str(tmp_path / "o"), "--quick"])
    with pytest.raises(SystemExit) as exc:
        runpy.run_path(str(repo_root() / "experiments" / "calib_liu.py"), run_name="__main__")
    assert exc.value.code == 0
    r = json.loads((tmp_path / "o" / "report.json").read_text())
    assert {"liu_table2", "liu_table3", "exchanges_and_time"} <= set(r)
    assert len(r["liu_table2"]) == 4 * 3 * 2 + 3
    row = r["liu_table3"][0]
    assert {"ours_mean_m", "paper_mean_m", "method", "distance_m"} <= set(row)
    assert (tmp_path / "o" / "report.md").exists()
    # the Table II truth is drawn around Decawave's default, not from the paper's IFE results, and
    # the estimates recover it: IFE's mean abs error within 6 units (2.8 expected from the Monte
    # Carlo rms of ~3.5 units), APS014's within 5 (its 200 averaged exchanges per pair, as above)
    from uwbml.experiments.calib_liu import PAPER_TABLE2, TRUE_UNITS

    paper_ife_means = np.mean([PAPER_TABLE2[t]["IFE"] for t in ("Test-1", "Test-2", "Test-3", "Test-4")], axis=0)
    assert np.abs(TRUE_UNITS - paper_ife_means).max() > 5  # not planted (the old truth was these means)
    assert r["true_delays"]["units"] == pytest.approx(list(TRUE_UNITS))
    rec = {x["method"]: x for x in r["table2_recovery"]}
    assert rec["IFE"]["n_estimates"] == 12 and rec["IFE"]["mean_abs_error_units"] < 6
    assert rec["APS014"]["mean_abs_error_units"] < 5
    assert rec["IFE"]["mean_abs_error_units"] < rec["TWS"]["mean_abs_error_units"]  # fine-tuning helps
    # the paper's own Tables II and III: with its IFE delays as the truth, its Decawave delays move
    # the 3-9 m ranges by the delay gap x 4.69 mm (the same noise draws for both settings, so to
    # well under 5 mm), which exceeds what its Table III means allow (|0.07| + |0.02| m)
    pc = r["paper_consistency"]
    for x in pc["pairs"]:
        assert x["implied_gap_m"] == pytest.approx(-x["delay_gap_units"] * METRES_PER_DW_UNIT, abs=0.005)
    assert pc["min_implied_gap_m"] > 2 * pc["paper_table3_gap_bound_m"] and pc["consistent"] is False
    # APS014 averages: its delays absorb the late-path tail, rate x 0.2 m (the exponential's mean) in
    # range = rate x 42.6 units; 12 devices per rate, rms 1.4-8 units, so +-3 units is > 2.5 standard
    # errors at the widest.  TWS-IFE's medians do not move with the tail (measured -1.1 to +1.7 units)
    for x in r["tail_sensitivity"]:
        expect = x["outlier_rate"] * 0.2 / METRES_PER_DW_UNIT
        assert x["APS014_delay_mean_error_units"] == pytest.approx(expect, abs=3.0)
        assert abs(x["TWS-IFE_delay_mean_error_units"]) < 4.5
    assert r["tail_sensitivity"][-1]["APS014_delay_mean_error_units"] > 10.0


@pytest.mark.parametrize("spread", [15.0, 30.0])
def test_tws_ife_recovers_delays_drawn_independently_of_the_paper(spread):
    # truths drawn around Decawave's default at the assumed spread and at twice it (the spread is an
    # assumption: the estimator must not depend on it), 4 device sets of 3
    from uwbml.experiments.calib_liu import true_units

    errs = []
    for seed in range(4):
        t = true_units(seed=500 + seed, spread_units=spread)
        cal = calibrate_tws_ife(SimulatedDelayNetwork.from_combined_units(t, rng=seed), distance_m=5.01)
        errs.append(np.asarray(cal.combined_delay_units) - t)
    e = np.abs(np.concatenate(errs))
    assert e.max() < 16  # the bound of test_tws_ife_recovers_known_delays (7.5 cm of range)
    assert e.mean() < 6  # measured 2.3 / 3.8 units
