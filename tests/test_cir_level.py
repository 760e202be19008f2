"""CIR-level diagnosis: features, two-sample distances, sensitivity, fit, report."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from conftest import require_data

from uwbml.diagnosis.cir_level import (
    CIR_ALL_FEATURES,
    CIR_LEVEL_FEATURES,
    CirParameter,
    CirSetup,
    cir_level_features,
    cir_level_report,
    cir_sensitivity,
    compare_cir_features,
    simulate_matching,
    split_sessions,
)

TAPS = 1024
PERIOD_NS = 1.0
NOISE_STD = 1.0  # per quadrature: noise power per tap 2 * NOISE_STD**2
FP = 700.0  # ~680 noise taps before it: the median noise estimate is good to ~5 % (0.2 dB)


def _pulse(centre: float, amp: float, width: float = 2.0) -> np.ndarray:
    t = np.arange(TAPS, dtype=float)
    return amp * np.exp(-0.5 * ((t - centre) / width) ** 2)


def _cir_frame(clean: np.ndarray, seed: int = 0, *, rxpacc: float | None = None, noise=None) -> pd.DataFrame:
    """Data-contract CIR rows: a (real or complex) clean CIR plus complex Gaussian noise
    (``noise``: a complex noise array instead)."""
    r = np.random.default_rng(seed)
    n = len(clean)
    if noise is None:
        noise = NOISE_STD * (r.standard_normal(clean.shape) + 1j * r.standard_normal(clean.shape))
    h = clean + noise
    out = pd.DataFrame({
        "cir_re": list(h.real.astype(np.float32)),
        "cir_im": list(h.imag.astype(np.float32)),
        "cir_period_ns": np.full(n, PERIOD_NS),
        "fp_index": np.full(n, FP),
        "condition": "los",
    })
    if rxpacc is not None:
        out["diag"] = [{"RXPACC": float(rxpacc)}] * n
    return out


# ---- (a) features on hand-made CIRs ---------------------------------------------
def test_two_pulse_geometry():
    # the chip's first path is a leading edge: a pulse peaking 3 ns after FP, and a path twice
    # as strong 10 ns later, 40 dB above the noise
    clean = np.tile(_pulse(FP + 3, 100.0) + _pulse(FP + 13, 200.0), (8, 1))
    f = cir_level_features(_cir_frame(clean))
    np.testing.assert_allclose(f["fp_to_peak_ns"], 13.0, atol=1e-9)  # strongest tap is exact
    np.testing.assert_array_equal(f["peak_count"], 2.0)
    # noise-subtracted energy over the noise power of one tap: sum(clean^2) / (2 sigma^2) from
    # floor(FP) on.  The median noise estimate over ~680 taps has ~5 % (0.2 dB) std: each row
    # within 4 std, the mean of 8 rows within ~3 std of its own (0.08 dB)
    expected_db = 10 * np.log10((clean[0, int(FP):] ** 2).sum() / (2 * NOISE_STD**2))
    np.testing.assert_allclose(f["energy"], expected_db, atol=0.8)
    np.testing.assert_allclose(f["energy"].mean(), expected_db, atol=0.25)
    # power-weighted mean excess delay from FP: (1 * 3 + 4 * 13) / 5 = 11 ns (equal widths)
    np.testing.assert_allclose(f["med_ns"], 11.0, atol=0.1)
    # the rise is that of the strongest path: from the last up-crossing of 10 % of the
    # maximum before its first 90 % point (the waveform dips below 10 % between the paths),
    # found here on a 1-ps grid of the noiseless waveform; 0.4 ns covers the linear
    # interpolation between 1-ns taps on the curved flank near the valley (up to ~0.3 ns
    # for a 2-ns-wide pulse) and the noise (1e-3 of the peak)
    t = np.arange(FP - 20, FP + 40, 1e-3)
    a = 100.0 * np.exp(-0.5 * ((t - FP - 3) / 2.0) ** 2) + 200.0 * np.exp(-0.5 * ((t - FP - 13) / 2.0) ** 2)
    t90 = t[np.argmax(a >= 0.9 * a.max())]
    t10 = t[np.flatnonzero((a < 0.1 * a.max()) & (t < t90))[-1]]
    np.testing.assert_allclose(f["rise_time_ns"], t90 - t10, atol=0.4)


def test_single_pulse_rise_time():
    clean = np.tile(_pulse(FP + 4, 300.0), (4, 1))
    f = cir_level_features(_cir_frame(clean, seed=1))
    rise = 2.0 * (np.sqrt(2 * np.log(10)) - np.sqrt(2 * np.log(1 / 0.9)))  # Gaussian 10 -> 90 %
    np.testing.assert_allclose(f["rise_time_ns"], rise, atol=0.2)
    np.testing.assert_allclose(f["fp_to_peak_ns"], 4.0, atol=1e-9)
    np.testing.assert_array_equal(f["peak_count"], 1.0)
    np.testing.assert_allclose(f["rms_delay_spread_ns"], 2.0 / np.sqrt(2), atol=0.1)  # |g|^2 std


def test_too_little_noise_window_gives_nan():
    frame = _cir_frame(np.tile(_pulse(FP, 100.0), (2, 1))).assign(fp_index=10.0)
    f = cir_level_features(frame)
    assert f[list(CIR_LEVEL_FEATURES)].isna().all().all()
    # the receiver features that need a noise floor too; the position, the count and the
    # saturated taps do not
    assert f[["peak_to_noise_db", "dc_offset_db", "noise_lag1_corr", "tail_level_db"]].isna().all().all()
    np.testing.assert_array_equal(f["fp_index"], 10.0)
    assert f["rxpacc"].isna().all()  # no RXPACC reported: NaN, not invented


# ---- (a') the receiver-level features -------------------------------------------
# Noise power per tap: 2 NOISE_STD^2 = 2; the median-based floor estimate from ~680 noise taps
# is good to ~5.5 % (0.24 dB, one std) per row, which sets most of the tolerances below.
def test_peak_position_amplitude_and_width():
    clean = np.tile(_pulse(FP + 3, 100.0) + _pulse(FP + 13, 200.0), (8, 1))
    f = cir_level_features(_cir_frame(clean, seed=2, rxpacc=400.0))
    np.testing.assert_array_equal(f["fp_index"], FP)
    # peak 200 (+ noise of std 1 per quadrature: < 0.05 dB) over the noise power 2: 43 dB.
    # The median of ~680 exponential noise powers has a relative std of 1 / (ln 2 sqrt(680))
    # = 5.5 % (0.24 dB): each row within 4 std, the mean of 8 rows within ~3.5 std
    expected = 10 * np.log10(200.0**2 / 2.0)
    np.testing.assert_allclose(f["peak_to_noise_db"], expected, atol=1.0)
    np.testing.assert_allclose(f["peak_to_noise_db"].mean(), expected, atol=0.3)
    # FP_AMPL1..3 = taps FP+1..FP+3: the first pulse's peak (100) against the 200 peak; noise of
    # std 1 per quadrature moves 20 log10 |100 + n| by 0.09 dB (one std), the peak by half that
    np.testing.assert_allclose(f["fp_to_peak_db"], 20 * np.log10(0.5), atol=0.4)
    # FWHM of the first pulse, 2 sqrt(2 ln 2) * 2 taps = 4.71 ns, as linear interpolation between
    # its 1-ns taps finds it (half maximum between the taps 2 and 3 off the peak: 2.379 instead of
    # 2.355 taps); the flank's slope (29 per tap) turns the noise into 0.05 ns of std
    a2, a3 = np.exp(-0.5 * 4 / 4.0), np.exp(-0.5 * 9 / 4.0)
    np.testing.assert_allclose(f["fp_width_ns"], 2 * (2 + (a2 - 0.5) / (a2 - a3)), atol=0.2)
    assert abs(f["fp_width_ns"].mean() - 2 * np.sqrt(2 * np.log(2)) * 2.0) < 0.15
    # per symbol: amplitude 200 / 400 symbols, noise std 1 per quadrature / sqrt(400)
    np.testing.assert_allclose(f["peak_per_rxpacc_db"], 20 * np.log10(200.0 / 400.0), atol=0.2)
    np.testing.assert_allclose(f["noise_per_sqrt_rxpacc"], NOISE_STD / 20.0, rtol=0.12)
    np.testing.assert_allclose(f["noise_per_sqrt_rxpacc"].mean(), NOISE_STD / 20.0, rtol=0.05)
    np.testing.assert_array_equal(f["rxpacc"], 400.0)
    np.testing.assert_array_equal(f["saturated_taps"], 0.0)  # nothing near 2^14


def test_saturated_taps_count_components_at_the_level():
    clean = np.tile(_pulse(FP + 3, 100.0), (3, 1)).astype(complex)
    clean[:, int(FP) + 20] = 17000.0  # one tap over 2^14 in re
    clean[:, int(FP) + 30] = 16500j  # one in im
    clean[:, int(FP) + 40] = 16000 + 16000j  # magnitude over 2^14, neither component
    f = cir_level_features(_cir_frame(clean, seed=3))
    np.testing.assert_array_equal(f["saturated_taps"], 2.0)
    g = cir_level_features(_cir_frame(clean, seed=3), saturation_level=15000.0)
    np.testing.assert_array_equal(g["saturated_taps"], 3.0)


def test_pre_first_path_and_tail_levels():
    k = np.arange(TAPS)
    lead = (k >= FP - 16) & (k <= FP - 3)  # the pre_fp_db window
    late = (k >= FP + 50) & (k < FP + 150)  # the tail_level_db window
    # the pulse 11 taps after the lead window, so its flank adds < 1e-4 there
    clean = _pulse(FP + 8, 300.0) + np.where(lead, 2.0, 0.0) + np.where(late, 3.0, 0.0)
    f = cir_level_features(_cir_frame(np.tile(clean, (16, 1)), seed=4))
    # a constant 2 on 14 taps over noise power 2: (4 + 2) / 2 -> 4.77 dB; the mean of 14
    # noisy taps has ~20 % std (0.8 dB) per row, ~0.2 dB over 16 rows, plus the 0.2 dB floor
    np.testing.assert_allclose(f["pre_fp_db"].mean(), 10 * np.log10(6.0 / 2.0), atol=0.4)
    # 3 on the 100 late taps: (9 + 2) / 2 -> 7.40 dB (100 taps: 0.3 dB per row)
    np.testing.assert_allclose(f["tail_level_db"].mean(), 10 * np.log10(11.0 / 2.0), atol=0.3)
    noise_only = cir_level_features(_cir_frame(np.tile(_pulse(FP + 8, 300.0), (16, 1)), seed=5))
    np.testing.assert_allclose(noise_only["pre_fp_db"].mean(), 0.0, atol=0.4)


def test_tail_slope_of_an_exponential_tail():
    # deterministic power exp(-t / 20 ns) from the peak on, 60 dB over the noise at the peak:
    # 10 log10 of it falls by 10 / (20 ln 10) = 0.217 dB/ns; at the last block (84 ns) it is
    # still 23 dB over the noise, whose addition flattens the slope by < 0.002 dB/ns
    k = np.arange(TAPS, dtype=float)
    t = k - (FP + 2)
    clean = np.where(t >= 0, np.sqrt(2e6 * np.exp(-np.maximum(t, 0) / 20.0)), 0.0)
    f = cir_level_features(_cir_frame(np.tile(clean, (4, 1)), seed=6))
    np.testing.assert_allclose(f["tail_slope_db_per_ns"], -10 / (20 * np.log(10)), atol=0.005)


def test_noise_colour_and_dc_offset():
    r = np.random.default_rng(7)
    n, pad = 12, 1
    w = r.standard_normal((n, TAPS + pad)) + 1j * r.standard_normal((n, TAPS + pad))
    clean = np.tile(_pulse(FP + 3, 300.0), (n, 1))
    white = cir_level_features(_cir_frame(clean, noise=w[:, pad:]))
    # two-tap moving sum: lag-1 correlation 1/2 exactly; the estimate from ~680 taps has std
    # ~0.03 per row, so the mean of 12 rows is good to ~0.01
    coloured = cir_level_features(_cir_frame(clean, noise=(w[:, pad:] + w[:, :-pad]) / np.sqrt(2)))
    np.testing.assert_allclose(coloured["noise_lag1_corr"].mean(), 0.5, atol=0.03)
    np.testing.assert_allclose(white["noise_lag1_corr"].mean(), 0.0, atol=0.03)
    # a DC offset d: |d|^2 over the median-based noise floor, whose median is that of a
    # non-central chi-square (2 dof, non-centrality |d|^2 / sigma^2)
    from scipy.stats import ncx2

    d = 0.6 + 0.3j  # sigma = 1 per quadrature: |d|^2 = 0.45, -6.5 dB re the noise power 2
    dcf = cir_level_features(_cir_frame(clean, noise=w[:, pad:] + d))
    floor = ncx2.median(2, abs(d) ** 2) / np.log(2)  # sigma2 / sigma^2 the features estimate
    expected = 10 * np.log10(abs(d) ** 2 / floor)
    # the noise-tap mean has std 1 / sqrt(680) per quadrature: |d + e|^2 is within ~0.5 dB per row
    np.testing.assert_allclose(dcf["dc_offset_db"].mean(), expected, atol=0.25)
    assert white["dc_offset_db"].max() < -15.0  # white noise: |mean|^2 ~ 2 / 680, -25 dB


def test_all_features_are_columns_and_bad_diag_raises():
    f = cir_level_features(_cir_frame(np.tile(_pulse(FP + 3, 100.0), (2, 1)), rxpacc=100.0))
    assert list(CIR_ALL_FEATURES) == [c for c in f.columns if c not in ("condition", "session")]
    frame = _cir_frame(np.tile(_pulse(FP + 3, 100.0), (2, 1))).assign(diag=["RXPACC", "x"])
    with pytest.raises(ValueError, match="diag is not a map"):
        cir_level_features(frame)


# ---- (d) errors -----------------------------------------------------------------
def test_no_cir_columns_raises():
    frame = pd.DataFrame({"fp_index": [1.0], "cir_period_ns": [1.0]})
    with pytest.raises(ValueError, match="no CIRs.*cir_re"):
        cir_level_features(frame)
    with pytest.raises(ValueError, match="no CIRs"):
        cir_level_report(frame)


def test_unknown_override_key_raises():
    with pytest.raises(ValueError, match="unknown override key"):
        CirSetup().with_overrides({"antenna.gain": 3.0})
    with pytest.raises(ValueError, match="has no field"):
        CirSetup().with_overrides({"channel.k_factor": 3.0})


# ---- simulated sets --------------------------------------------------------------
def _geometry(n: int = 300, seed: int = 0) -> pd.DataFrame:
    r = np.random.default_rng(seed)
    return pd.DataFrame({
        "device": "dw1000",
        "session": np.array(["s0", "s1", "s2", "s3"])[r.integers(0, 4, n)],
        "anchor_x_m": 0.0, "anchor_y_m": 0.0, "anchor_z_m": 1.5,
        "tag_x_m": r.uniform(1.5, 8.0, n), "tag_y_m": 0.0, "tag_z_m": 1.2,
        "condition": np.array(["los", "nlos", "ndp"])[r.integers(0, 3, n)],
    })


STRONG = {"device.link.processing_gain_db": 53.0}  # +12 dB of CIR SNR over the profile's 41


@pytest.fixture(scope="module")
def sim_sets():
    g = _geometry()
    base = CirSetup()
    return {
        "a": cir_level_features(simulate_matching(g, setup=base, rng=1)),
        "b": cir_level_features(simulate_matching(g, setup=base, rng=2)),
        "strong": cir_level_features(simulate_matching(g, setup=base.with_overrides(STRONG), rng=2)),
    }


def test_simulate_matching_keeps_measured_labels():
    g = _geometry(60)
    sim = simulate_matching(g, rng=0)
    assert set(sim["condition"]) <= {"los", "nlos", "ndp"}  # labels, not the materials
    np.testing.assert_array_equal(sim["condition"], g["condition"].to_numpy()[sim["epoch"]])


# ---- (b) self-comparison vs a clearly different configuration -------------------
def test_same_config_small_distance_auc_half(sim_sets):
    c = compare_cir_features(sim_sets["a"], sim_sets["b"], rng=0)
    # 300 vs 300 rows of one distribution: the normalised Wasserstein distance of two
    # samples is O(1/sqrt(n)) of an IQR (~0.1 measured over seeds 1..6); the null AUC of a
    # 5-fold CV classifier has std ~ sqrt((n1 + n2 + 1) / (12 n1 n2)) ~ 0.024, so +-0.1 is
    # four standard deviations
    assert c["distance"] < 0.2
    assert 0.4 < c["auc"] < 0.6
    assert set(c["per_condition"]) == {"los", "nlos", "ndp"}
    d = compare_cir_features(sim_sets["a"], sim_sets["strong"], rng=0)
    # +12 dB of SNR shifts energy by ~12 dB (several IQRs) and sharpens everything else
    assert d["distance"] > 0.3 and d["distance"] > 3 * c["distance"]
    assert d["auc"] > 0.8
    assert d["wasserstein"]["energy"] > 5.0  # dB


# ---- (c) sensitivity finds the perturbed parameter -------------------------------
def test_sensitivity_ranks_perturbed_parameter_first():
    g = _geometry(240, seed=3)
    measured = simulate_matching(g, setup=CirSetup().with_overrides(STRONG), rng=7)
    params = [
        CirParameter("channel.k0_db", step=6.0),
        CirParameter("device.link.processing_gain_db", step=12.0),
        CirParameter("material.@nlos.excess_delay_m", step=0.3),
        CirParameter("height_m", step=0.6),
    ]
    ranking = cir_sensitivity(measured, parameters=params, rng=0, progress=False)
    assert ranking[0]["parameter"] == "device.link.processing_gain_db"
    assert ranking[0]["best_value"] == pytest.approx(53.0)
    assert ranking[0]["improvement"] > 0.2
    # height_m only acts where the data have no heights; these rows have them
    assert next(r for r in ranking if r["parameter"] == "height_m")["effect"] == 0.0


def test_split_sessions_disjoint_per_condition():
    g = _geometry(200).assign(session=lambda d: d["condition"] + "_" + d["session"])
    fit, test = split_sessions(g)
    assert not set(g["session"][fit]) & set(g["session"][test])
    assert set(g["condition"][fit]) == set(g["condition"][test]) == {"los", "nlos", "ndp"}


# ---- (e) the measured Kolakowski 2018 CIRs ---------------------------------------
def _kolakowski() -> pd.DataFrame:
    require_data("kolakowski2018", "results", what="kolakowski2018")
    from uwbml.io.importers import read_kolakowski2018

    return read_kolakowski2018(require_data("kolakowski2018")).frame


def test_kolakowski_quick_report():
    df = _kolakowski()
    rep = cir_level_report(df, quick=True, max_rows=600, rng=0, progress=False)
    json.dumps(rep, allow_nan=False)  # JSON-able, no NaN
    for part in ("before", "after"):
        assert np.isfinite(rep[part]["distance"]) and 0.5 <= rep[part]["auc"] <= 1.0
        assert all(np.isfinite(v) for v in rep[part]["wasserstein"].values())
    # the fit minimises condition_distance on the fit sessions; it must not get worse on the
    # held-out ones, pooled or per condition
    assert rep["after"]["condition_distance"] <= rep["before"]["condition_distance"]
    assert rep["after"]["distance"] <= rep["before"]["distance"]
    assert not set(rep["fit_sessions"]) & set(rep["heldout_sessions"])
    assert rep["device"] == "dw1000" and rep["sensitivity"]
    # the CIR-level loop: step 0 is the start, every step's numbers are on the held-out sessions
    loop = rep["loop"]
    assert loop["features"] == list(CIR_ALL_FEATURES) == rep["features"]
    assert loop["steps"][0]["step"] == 0 and loop["steps"][0]["added"] == "start"
    assert set(loop["goal"]) == {"auc_max", "w_iqr_max", "met"}
    for s in loop["steps"]:
        assert 0.0 <= s["auc"] <= 1.0 and np.isfinite(s["max_w_iqr"]) and s["top_features"]
        assert s["max_w_iqr"] == pytest.approx(max(s["w_iqr"].values()))
    # the measured rows separate from the starting simulation; the loop adds at least one
    # effect that lowers the fit-half AUC (quick: from ~1.0 to ~0.9 on 600 rows)
    assert len(loop["steps"]) >= 2 and loop["steps"][-1]["auc_fit"] < loop["steps"][0]["auc_fit"]
    # the final setup is reproduced by the fitted overrides (what the experiment writes)
    from uwbml.diagnosis.model import cir_setup

    cir_setup({"device": rep["device"], "condition_map": rep["condition_map"], "overrides": rep["overrides"]})
