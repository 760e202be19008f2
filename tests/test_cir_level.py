"""CIR-level diagnosis: features, two-sample distances, sensitivity, fit, report."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from uwbml.diagnosis.cir_level import (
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
from uwbml.paths import data_root

TAPS = 1024
PERIOD_NS = 1.0
NOISE_STD = 1.0  # per quadrature: noise power per tap 2 * NOISE_STD**2
FP = 700.0  # ~680 noise taps before it: the median noise estimate is good to ~5 % (0.2 dB)


def _pulse(centre: float, amp: float, width: float = 2.0) -> np.ndarray:
    t = np.arange(TAPS, dtype=float)
    return amp * np.exp(-0.5 * ((t - centre) / width) ** 2)


def _cir_frame(clean: np.ndarray, seed: int = 0) -> pd.DataFrame:
    """Data-contract CIR rows: a real clean CIR plus complex Gaussian noise."""
    r = np.random.default_rng(seed)
    n = len(clean)
    re = clean + NOISE_STD * r.standard_normal(clean.shape)
    im = NOISE_STD * r.standard_normal(clean.shape)
    return pd.DataFrame({
        "cir_re": list(re.astype(np.float32)),
        "cir_im": list(im.astype(np.float32)),
        "cir_period_ns": np.full(n, PERIOD_NS),
        "fp_index": np.full(n, FP),
        "condition": "los",
    })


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
    root = data_root(required=False)
    if root is None or not (root / "kolakowski2018" / "results").is_dir():
        pytest.skip("kolakowski2018 not in the data root (set UWBML_DATA or provide ../shared/datasets)")
    from uwbml.io.importers import read_kolakowski2018

    return read_kolakowski2018(root / "kolakowski2018").frame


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
