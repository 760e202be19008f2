"""CIR features against hand-made CIRs with closed-form answers and scipy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from scipy.signal import find_peaks

from uwbml.errors import DataValidationError
from uwbml.features import (
    CIR_STATISTICS_KEYS,
    P4_FEATURE_KEYS,
    P4_FEATURES,
    cir_kernels,
    cir_statistics,
    feature_matrix,
    p4_features,
    significant_peaks,
)

# delays are integer sample counts times the period: only float rounding separates them
DELAY_ATOL_NS = 1e-9
# moments are sums of a few hundred float64 products
MOMENT_RTOL = 1e-12


def gaussian_pulses(t_ns, delays_ns, amplitudes, sigma_ns=0.3):
    t = np.asarray(t_ns)[None, :]
    d = np.asarray(delays_ns)[:, None]
    a = np.asarray(amplitudes)[:, None]
    return (a * np.exp(-0.5 * ((t - d) / sigma_ns) ** 2)).sum(axis=0)


# ---------------------------------------------------------------------------
# significant peaks (P3 sec. 5.3)
# ---------------------------------------------------------------------------
def test_two_gaussian_pulses_give_two_peaks_and_exact_first_last_delay():
    period = 0.1
    t = np.arange(800) * period
    # main paths at 20 ns and 35 ns; a side lobe 1 ns after the first (above 25 %
    # but closer than 2 ns) and a weak path at 50 ns (below 25 %) must not count
    cir = gaussian_pulses(t, [20.0, 21.0, 35.0, 50.0], [1.0, 0.5, 0.6, 0.2])
    s = cir_statistics(cir[None, :], period, np.array([190.0]))
    assert s["n_peaks"][0] == 2
    np.testing.assert_allclose(s["first_last_ns"], [15.0], atol=DELAY_ATOL_NS)
    peaks = np.flatnonzero(significant_peaks(cir[None, :], period)[0])
    np.testing.assert_array_equal(peaks, [200, 350])


def test_side_lobe_counts_once_separation_allows_it():
    period = 0.1
    t = np.arange(800) * period
    cir = gaussian_pulses(t, [20.0, 21.0, 35.0, 50.0], [1.0, 0.5, 0.6, 0.2])
    s = cir_statistics(cir[None, :], period, np.array([190.0]), min_separation_ns=0.5)
    assert s["n_peaks"][0] == 3


def test_complex_cir_uses_magnitude():
    period = 0.1
    t = np.arange(800) * period
    real = gaussian_pulses(t, [20.0, 35.0], [1.0, 0.6])
    phase = np.exp(1j * np.linspace(0, 40, t.size))
    a = cir_statistics(real[None, :], period, np.array([195.3]))
    b = cir_statistics((real * phase)[None, :], period, np.array([195.3]))
    for k in CIR_STATISTICS_KEYS:
        np.testing.assert_allclose(b[k], a[k], rtol=MOMENT_RTOL)


def test_greedy_separation_chain_matches_find_peaks():
    # A > B > C spaced 10 samples, rule 15 samples: greedy keeps A and C (B is
    # dropped by A, so it cannot drop C); one max-filter pass would keep only A
    cir = np.zeros(256)
    for idx, amp in [(100, 1.0), (110, 0.8), (120, 0.6)]:
        cir[idx] = amp
    mask = significant_peaks(cir[None, :], 0.1, min_separation_ns=1.5)[0]
    ref, _ = find_peaks(cir, height=np.nextafter(0.25, np.inf), distance=15)
    np.testing.assert_array_equal(np.flatnonzero(mask), ref)
    np.testing.assert_array_equal(ref, [100, 120])


@pytest.mark.parametrize(("period_ns", "taps"), [(1.0, 256), (0.061, 1632), (0.25, 400)])
def test_peaks_match_scipy_find_peaks_on_random_cirs(period_ns, taps):
    rng = np.random.default_rng(1234)
    n = 120
    # multipath-like: noise plus a slowly varying envelope so many peaks compete
    cir = np.abs(rng.normal(size=(n, taps)) + 2.0 * np.sin(np.arange(taps) / 7.0))
    cir *= np.exp(-np.arange(taps) / taps)
    mask = significant_peaks(cir, period_ns)
    distance = int(np.ceil(2.0 / period_ns - 1e-9))
    for i in range(n):
        # P3 says "exceeds": find_peaks' height is inclusive, so nudge it up one ulp
        height = np.nextafter(0.25 * cir[i].max(), np.inf)
        ref, _ = find_peaks(cir[i], height=height, distance=distance)
        np.testing.assert_array_equal(np.flatnonzero(mask[i]), ref, err_msg=f"row {i}")
    assert mask.sum() > n  # the comparison is not vacuous


def test_plateaus_follow_find_peaks_midpoint_rule():
    rng = np.random.default_rng(7)
    # quantised energies have flat peaks; at 1 ns the 2-ns rule never binds, so
    # only the plateau rule is compared (ties under the distance rule are
    # ordered arbitrarily by scipy)
    cir = np.round(np.abs(rng.normal(size=(200, 128))) * 2) / 2
    mask = significant_peaks(cir, 1.0, kind="energy")
    for i in range(len(cir)):
        ref, _ = find_peaks(cir[i], height=np.nextafter(0.25 * cir[i].max(), np.inf), distance=2)
        np.testing.assert_array_equal(np.flatnonzero(mask[i]), ref, err_msg=f"row {i}")


def test_edge_samples_are_not_peaks():
    cir = np.array([[5.0, 1.0, 2.0, 1.0, 6.0]])
    np.testing.assert_array_equal(np.flatnonzero(significant_peaks(cir, 1.0)[0]), [2])
    s = cir_statistics(np.array([[3.0, 2.0, 1.0, 0.5]]), 1.0, np.array([0.0]))
    assert s["n_peaks"][0] == 0 and np.isnan(s["first_last_ns"][0])


# ---------------------------------------------------------------------------
# delay moments from the TOA to the end of the buffer
# ---------------------------------------------------------------------------
def two_delta_cir(taps=128):
    cir = np.zeros(taps)
    cir[10] = 3.0  # before the TOA: excluded from energy, MED, RMS
    cir[31] = 1.0
    cir[45] = 0.5
    return cir


def closed_form_moments(p, tau):
    p, tau = np.asarray(p), np.asarray(tau)
    med = (p * tau).sum() / p.sum()
    rms = np.sqrt((p * tau**2).sum() / p.sum() - med**2)
    return p.sum(), med, rms


def test_two_delta_paths_med_rms_closed_form():
    period, toa = 1.0, 30.4  # window starts at sample 30
    e, med, rms = closed_form_moments([1.0, 0.25], [31 - toa, 45 - toa])
    s = cir_statistics(two_delta_cir()[None, :], period, np.array([toa]))
    np.testing.assert_allclose(s["energy"], [e], rtol=MOMENT_RTOL)
    np.testing.assert_allclose(s["med_ns"], [med], rtol=MOMENT_RTOL)
    np.testing.assert_allclose(s["rms_ns"], [rms], rtol=MOMENT_RTOL)


def test_period_scales_delays_not_energy():
    toa = 30.4
    a = cir_statistics(two_delta_cir()[None, :], 1.0, np.array([toa]))
    b = cir_statistics(two_delta_cir()[None, :], 0.5, np.array([toa]))
    np.testing.assert_allclose(b["energy"], a["energy"], rtol=MOMENT_RTOL)
    np.testing.assert_allclose(b["med_ns"], 0.5 * a["med_ns"], rtol=MOMENT_RTOL)
    np.testing.assert_allclose(b["rms_ns"], 0.5 * a["rms_ns"], rtol=MOMENT_RTOL)


def test_energy_kind_takes_samples_as_power():
    toa = 30.4
    amp = two_delta_cir()
    a = cir_statistics(amp[None, :], 1.0, np.array([toa]), kind="amplitude")
    b = cir_statistics((amp**2)[None, :], 1.0, np.array([toa]), kind="energy")
    for k in ("energy", "med_ns", "rms_ns"):
        np.testing.assert_allclose(b[k], a[k], rtol=MOMENT_RTOL)


def test_batch_rows_are_independent_and_chunking_is_invisible(monkeypatch):
    rng = np.random.default_rng(3)
    cir = rng.normal(size=(37, 64)) + 1j * rng.normal(size=(37, 64))
    toa = rng.uniform(5, 30, size=37)
    full = p4_features(cir, 1.0, toa)
    monkeypatch.setattr(cir_kernels, "CHUNK_ROWS", 8)
    chunked = p4_features(cir, 1.0, toa)
    single = p4_features(cir[5:6], 1.0, toa[5:6])
    for k in P4_FEATURE_KEYS:
        np.testing.assert_array_equal(chunked[k], full[k])
        np.testing.assert_array_equal(single[k], full[k][5:6])


# ---------------------------------------------------------------------------
# P4 features
# ---------------------------------------------------------------------------
def test_p4_features_on_hand_made_cir():
    period, toa = 1.0, 30.4
    cir = two_delta_cir()
    f = p4_features(cir[None, :], period, np.array([toa]))
    assert set(f) == set(P4_FEATURE_KEYS)
    e, med, rms = closed_form_moments([1.0, 0.25], [31 - toa, 45 - toa])
    np.testing.assert_allclose(f["energy"], [e], rtol=MOMENT_RTOL)
    np.testing.assert_allclose(f["mean_excess_delay_ns"], [med], rtol=MOMENT_RTOL)
    np.testing.assert_allclose(f["rms_delay_spread_ns"], [rms], rtol=MOMENT_RTOL)
    # the strongest sample of the whole buffer is the one before the TOA
    np.testing.assert_allclose(f["max_amplitude"], [3.0], rtol=MOMENT_RTOL)
    np.testing.assert_allclose(f["toa_to_max_ns"], [(10 - toa) * period], atol=DELAY_ATOL_NS)
    # first-path window is samples 30, 31, 32: holds the unit path only
    np.testing.assert_allclose(f["first_path_power_ratio"], [1.0 / 1.25], rtol=MOMENT_RTOL)
    window = np.abs(cir[30:])
    np.testing.assert_allclose(
        f["kurtosis"], [stats.kurtosis(window, fisher=True) + 3.0], rtol=1e-10
    )
    assert f["n_peaks"][0] == 2  # 3.0 and 1.0 exceed 25 % of the maximum (0.75); 0.5 does not


def test_kurtosis_matches_scipy_pearson_on_random_cirs():
    rng = np.random.default_rng(5)
    cir = rng.normal(size=(20, 100)) + 1j * rng.normal(size=(20, 100))
    toa = rng.uniform(0, 60, size=20)
    f = p4_features(cir, 1.0, toa)
    ref = [
        stats.kurtosis(np.abs(c[int(np.floor(t)) :]), fisher=False)
        for c, t in zip(cir, toa, strict=True)
    ]
    np.testing.assert_allclose(f["kurtosis"], ref, rtol=1e-10)


def test_rise_time_interpolates_the_crossing():
    period = 0.5
    cir = np.zeros(64)
    cir[20:31] = np.linspace(0.0, 1.0, 11)  # linear ramp 0 -> 1 over samples 20..30
    cir[31:] = np.linspace(0.9, 0.1, 33)
    f = p4_features(cir[None, :], period, np.array([20.0]), rise_fraction=0.6)
    # 0.6 is reached at sample 26 exactly: 6 samples after the TOA
    np.testing.assert_allclose(f["rise_time_ns"], [6 * period], atol=1e-12)
    f = p4_features(cir[None, :], period, np.array([20.0]), rise_fraction=0.65)
    np.testing.assert_allclose(f["rise_time_ns"], [6.5 * period], atol=1e-12)
    np.testing.assert_allclose(f["toa_to_max_ns"], [10 * period], atol=DELAY_ATOL_NS)


def test_zero_cir_gives_nan_not_errors():
    f = p4_features(np.zeros((2, 16)), 1.0, np.array([2.0, 3.5]))
    assert np.all(f["energy"] == 0)
    for k in (
        "mean_excess_delay_ns",
        "rms_delay_spread_ns",
        "kurtosis",
        "rise_time_ns",
        "first_path_power_ratio",
    ):
        assert np.all(np.isnan(f[k])), k
    np.testing.assert_array_equal(f["n_peaks"], [0, 0])


def test_feature_matrix_orders_columns():
    f = p4_features(two_delta_cir()[None, :].repeat(3, axis=0), 1.0, np.full(3, 30.4))
    x = feature_matrix(f)
    assert x.shape == (3, len(P4_FEATURES))
    np.testing.assert_array_equal(x[:, 0], f["energy"])
    with pytest.raises(KeyError, match="features lack"):
        feature_matrix(f, ("energy", "nope"))


# ---------------------------------------------------------------------------
# error paths
# ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("cir", "toa", "kwargs", "exc", "match"),
    [
        (np.zeros(16), 0.0, {}, DataValidationError, r"shape \(n, taps\)"),
        (np.full((1, 16), np.nan), [0.0], {}, DataValidationError, "NaN or inf"),
        (np.zeros((2, 16)), [0.0], {}, DataValidationError, r"shape \(2,\)"),
        (np.zeros((1, 16)), [16.0], {}, DataValidationError, r"\[0, 16\)"),
        (np.zeros((1, 16)), [np.nan], {}, DataValidationError, "finite sample index"),
        (-np.ones((1, 16)), [0.0], {"kind": "energy"}, DataValidationError, "non-negative"),
        (np.ones((1, 16)) * 1j, [0.0], {"kind": "energy"}, DataValidationError, "complex"),
        (np.zeros((1, 16)), [0.0], {"kind": "power"}, ValueError, "kind must be"),
        (np.zeros((1, 16)), [0.0], {"period_ns": 0.0}, ValueError, "period_ns"),
        (np.zeros((1, 16)), [0.0], {"min_separation_ns": -1.0}, ValueError, "min_separation_ns"),
        (np.zeros((1, 16)), [0.0], {"rel_height": 1.5}, ValueError, "rel_height"),
    ],
)
def test_invalid_input_raises_clear_errors(cir, toa, kwargs, exc, match):
    kwargs = dict(kwargs)
    period = kwargs.pop("period_ns", 1.0)
    with pytest.raises(exc, match=match):
        cir_statistics(cir, period, np.asarray(toa), **kwargs)


def test_p4_parameter_errors():
    cir, toa = np.zeros((1, 16)), np.array([0.0])
    with pytest.raises(ValueError, match="first_path_samples"):
        p4_features(cir, 1.0, toa, first_path_samples=0)
    with pytest.raises(ValueError, match="rise_fraction"):
        p4_features(cir, 1.0, toa, rise_fraction=0.0)
