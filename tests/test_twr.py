"""Timestamp-level TWR simulators against their closed forms (uwbml.sim.twr)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from uwbml.devices import get_device
from uwbml.sim import twr

C = twr.SPEED_OF_LIGHT_M_S
N = 2000
# The simulators difference float64 timestamps of up to ~10 ms: rounding leaves
# ~1e-18 s absolute error on the ToF (measured max 8e-19 s), i.e. 0.3 nm.
ATOL_S = 5e-18
# Closed forms are exact under the module's clock model, so only rounding remains.
RTOL = 1e-9


@pytest.fixture
def links():
    """Random ToF (0.3-100 m), +-20 ppm crystals, 0.1-5 ms replies."""
    rng = np.random.default_rng(1234)
    return {
        "tof": rng.uniform(0.3, 100.0, N) / C,
        "e_i": rng.uniform(-20e-6, 20e-6, N),
        "e_r": rng.uniform(-20e-6, 20e-6, N),
        "r_resp": rng.uniform(1e-4, 5e-3, N),
        "r_init": rng.uniform(1e-4, 5e-3, N),
    }


def test_dw1000_lsb_matches_profile():
    np.testing.assert_allclose(twr.DW1000_TIMESTAMP_LSB_S, 1 / (128 * 499.2e6), rtol=1e-15)
    np.testing.assert_allclose(
        get_device("dw1000").timestamp_lsb_s, twr.DW1000_TIMESTAMP_LSB_S, rtol=1e-12
    )


def test_ideal_clocks_recover_tof(links):
    for scheme in twr.TWR_SCHEMES:
        est = twr.simulate_twr_tof_s(
            scheme, links["tof"], reply_resp_s=links["r_resp"], reply_init_s=links["r_init"]
        )
        np.testing.assert_allclose(est, links["tof"], rtol=0, atol=ATOL_S, err_msg=scheme)


def test_ss_twr_matches_p2_eq3(links):
    est = twr.ss_twr_tof_s(
        links["tof"],
        reply_resp_s=links["r_resp"],
        clock_drift_init=links["e_i"],
        clock_drift_resp=links["e_r"],
    )
    expected = twr.ss_twr_error_s(links["tof"], links["r_resp"], links["e_i"], links["e_r"])
    np.testing.assert_allclose(est - links["tof"], expected, rtol=RTOL, atol=ATOL_S)
    # the reply-time term dominates: centimetres to metres for uncorrected 20 ppm crystals
    assert np.median(np.abs(expected)) * C > 0.05


def test_ss_twr_doctest_numbers():
    # e1 = 1 ppm, e2 = -1 ppm, Tp = 10 ns, Tproc = 1 ms: 1e-14 + 0.5e-3 * 2e-6 = 1.00001 ns
    est = twr.ss_twr_tof_s(1e-8, reply_resp_s=1e-3, clock_drift_init=1e-6, clock_drift_resp=-1e-6)
    np.testing.assert_allclose(est - 1e-8, 1e-14 + 1e-9, rtol=1e-9)


def test_ss_twr_cfo_correction_leaves_initiator_term(links):
    est = twr.ss_twr_tof_s(
        links["tof"],
        reply_resp_s=links["r_resp"],
        clock_drift_init=links["e_i"],
        clock_drift_resp=links["e_r"],
        resp_clock_offset_estimate=links["e_r"] - links["e_i"],
    )
    # residual after perfect correction: e1 Tp + O(e^2 Tproc) (<= 4e-10 * 5 ms = 2e-12 s)
    resid = est - links["tof"] - links["e_i"] * links["tof"]
    assert np.max(np.abs(resid)) < 2.5e-12


def test_ds_twr_matches_closed_form(links):
    est = twr.ds_twr_tof_s(
        links["tof"],
        reply_resp_s=links["r_resp"],
        reply_init_s=links["r_init"],
        clock_drift_init=links["e_i"],
        clock_drift_resp=links["e_r"],
    )
    expected = twr.ds_twr_error_s(
        links["tof"], links["r_resp"], links["r_init"], links["e_i"], links["e_r"]
    )
    np.testing.assert_allclose(est - links["tof"], expected, rtol=RTOL, atol=ATOL_S)


def test_ds_twr_cancels_first_order_drift_with_equal_replies(links):
    kw = {"clock_drift_init": links["e_i"], "clock_drift_resp": links["e_r"]}
    ds = twr.ds_twr_tof_s(
        links["tof"], reply_resp_s=links["r_resp"], reply_init_s=links["r_resp"], **kw
    )
    ss = twr.ss_twr_tof_s(links["tof"], reply_resp_s=links["r_resp"], **kw)
    # only the Tp (e1 + e2) / 2 term is left: < 20 ppm * 333 ns = 6.7 ps
    np.testing.assert_allclose(
        ds - links["tof"],
        0.5 * links["tof"] * (links["e_i"] + links["e_r"]),
        rtol=1e-6,
        atol=ATOL_S,
    )
    assert np.max(np.abs(ds - links["tof"])) < 7e-12
    assert np.median(np.abs(ss - links["tof"])) > 1e3 * np.median(np.abs(ds - links["tof"]))


def test_alt_ds_twr_matches_closed_form_with_asymmetric_replies(links):
    est = twr.alt_ds_twr_tof_s(
        links["tof"],
        reply_resp_s=links["r_resp"],
        reply_init_s=links["r_init"],
        clock_drift_init=links["e_i"],
        clock_drift_resp=links["e_r"],
    )
    expected = twr.alt_ds_twr_error_s(links["tof"], links["e_i"], links["e_r"])
    np.testing.assert_allclose(est - links["tof"], expected, rtol=RTOL, atol=ATOL_S)
    # first order Tp (e1 + e2) / 2; the remainder is O(Tp e1 e2) <= 333 ns * 4e-10
    first_order = links["tof"] * (links["e_i"] + links["e_r"]) / 2
    np.testing.assert_allclose(expected, first_order, rtol=0, atol=2e-16)


@pytest.mark.parametrize("form", ["17", "16a", "16b"])
def test_four_msg_alt_ds_twr_matches_seed000(links, form):
    est = twr.four_msg_alt_ds_twr_tof_s(
        links["tof"],
        reply_resp_s=links["r_resp"],
        reply_init_s=links["r_init"],
        gap_resp_s=2e-3,
        clock_drift_init=links["e_i"],
        clock_drift_resp=links["e_r"],
        form=form,
    )
    expected = twr.four_msg_alt_ds_twr_error_s(links["tof"], links["e_i"], links["e_r"], form=form)
    np.testing.assert_allclose(est - links["tof"], expected, rtol=RTOL, atol=ATOL_S)


def test_four_msg_eq20_signs():
    # seed 000 eq. (20): T_f - T~_f = -e T_f; the helper returns T~_f - T_f
    tf = np.array([1e-7])
    np.testing.assert_allclose(
        twr.four_msg_alt_ds_twr_error_s(tf, 5e-6, -3e-6, form="16a"), -3e-6 * tf
    )
    np.testing.assert_allclose(
        twr.four_msg_alt_ds_twr_error_s(tf, 5e-6, -3e-6, form="16b"), 5e-6 * tf
    )
    with pytest.raises(ValueError, match="form must be"):
        twr.four_msg_alt_ds_twr_error_s(tf, 0, 0, form="4b")
    with pytest.raises(ValueError, match="form must be"):
        twr.four_msg_alt_ds_twr_tof_s(tf, reply_resp_s=1e-3, reply_init_s=1e-3, form="x")


@pytest.mark.parametrize("scheme", twr.TWR_SCHEMES)
def test_antenna_delays_add_half_the_round_trip(links, scheme):
    rng = np.random.default_rng(7)
    d = {
        k: rng.normal(0, 0.3e-9, N)
        for k in ("tx_delay_init_s", "rx_delay_init_s", "tx_delay_resp_s", "rx_delay_resp_s")
    }
    est = twr.simulate_twr_tof_s(
        scheme, links["tof"], reply_resp_s=links["r_resp"], reply_init_s=links["r_init"], **d
    )
    np.testing.assert_allclose(
        est - links["tof"], twr.antenna_delay_error_s(**d), rtol=RTOL, atol=ATOL_S
    )


def test_quantise_timestamps_error_is_uniform():
    rng = np.random.default_rng(3)
    lsb = twr.DW1000_TIMESTAMP_LSB_S
    t = rng.uniform(0, 1e-3, 20000)
    err = (t - twr.quantise_timestamps_s(t, lsb)) / lsb
    assert err.min() >= 0 and err.max() < 1
    # KS against U[0, 1): p-value of a correct model is uniform; 1e-3 is a 0.1 % false alarm
    assert stats.kstest(err, "uniform").pvalue > 1e-3
    np.testing.assert_array_equal(twr.quantise_timestamps_s(t, 0.0), t)
    with pytest.raises(ValueError, match="timestamp_lsb_s"):
        twr.quantise_timestamps_s(t, -1.0)


# std of the ToF quantisation error in units of lsb / sqrt(12):
#   SS-TWR  ((t4-t1) - (t3-t2)) / 2: four timestamps with weight 1/2      -> 1
#   DS-TWR  eq. (2.3): weights (1, 1, 2, 2, 1, 1) / 4                      -> sqrt(12) / 4
#   AltDS   eq. (2.4) with equal replies: same weights to first order      -> sqrt(12) / 4
#   4M      eq. (17), equal replies: eight timestamps with weight 1/4      -> sqrt(8) / 4
QUANT_SCALE = {
    "ss_twr": 1.0,
    "ds_twr": np.sqrt(12) / 4,
    "alt_ds_twr": np.sqrt(12) / 4,
    "4m_alt_ds_twr": np.sqrt(8) / 4,
}


@pytest.mark.parametrize("scheme", twr.TWR_SCHEMES)
def test_quantisation_error_statistics(scheme):
    rng = np.random.default_rng(11)
    n = 20000
    lsb = twr.DW1000_TIMESTAMP_LSB_S
    tof = rng.uniform(1, 50, n) / C
    # Random replies: a reply of an exact number of ticks (1 ms = 63 897 600 DW ticks)
    # would give RX and TX stamps the same sub-tick phase and cancel their errors.
    reply = rng.uniform(2e-4, 2e-3, n)
    est = twr.simulate_twr_tof_s(
        scheme,
        tof,
        reply_resp_s=reply,
        clock_offset_init_s=rng.uniform(0, 1e-3, n),
        clock_offset_resp_s=rng.uniform(0, 1e-3, n),
        timestamp_lsb_s=lsb,
    )
    err = est - tof
    expected_std = QUANT_SCALE[scheme] * lsb / np.sqrt(12)
    # Sums of uniforms have kurtosis < 3, so SE(std)/std <= sqrt(2 / (4 n)) = 0.5 %;
    # 3 % is > 6 SE.  SE(mean) = std / sqrt(n) = 0.7 % of std; allow 5 SE.
    np.testing.assert_allclose(err.std(), expected_std, rtol=0.03)
    assert abs(err.mean()) < 5 * expected_std / np.sqrt(n)


def test_rx_timestamp_noise_scaling():
    n = 20000
    sigma = 50e-12
    tof = np.full(n, 1e-8)
    est = twr.ss_twr_tof_s(tof, reply_resp_s=1e-3, timestamp_noise_std_s=sigma, rng=5)
    # two noisy RX timestamps (t2, t4), each with weight 1/2 -> sigma / sqrt(2); SE(std) = 0.5 %
    np.testing.assert_allclose((est - tof).std(), sigma / np.sqrt(2), rtol=0.03)
    again = twr.ss_twr_tof_s(tof, reply_resp_s=1e-3, timestamp_noise_std_s=sigma, rng=5)
    np.testing.assert_array_equal(est, again)


def test_range_wrapper_and_broadcasting():
    d = np.array([1.0, 10.0, 100.0])
    r = twr.simulate_twr_range_m("ds_twr", d, reply_resp_s=np.array([1e-3]))
    np.testing.assert_allclose(r, d, rtol=0, atol=1e-9)


def test_input_errors():
    with pytest.raises(ValueError, match="unknown TWR scheme"):
        twr.simulate_twr_tof_s("tw_ss", 1e-8, reply_resp_s=1e-3)
    with pytest.raises(ValueError, match="reply_resp_s must be > 0"):
        twr.ss_twr_tof_s(1e-8, reply_resp_s=0.0)
    with pytest.raises(ValueError, match="tof_s must be finite"):
        twr.ss_twr_tof_s(-1e-8, reply_resp_s=1e-3)
    with pytest.raises(ValueError, match="ppm were passed unscaled"):
        twr.ss_twr_tof_s(1e-8, reply_resp_s=1e-3, clock_drift_init=20.0)
    with pytest.raises(ValueError, match="timestamp_noise_std_s"):
        twr.ss_twr_tof_s(1e-8, reply_resp_s=1e-3, timestamp_noise_std_s=-1.0)
