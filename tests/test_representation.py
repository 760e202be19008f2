"""Model inputs (issue 5): TOA windows, naive and device-agnostic representations."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pandas as pd
import pytest

from uwbml.errors import DataValidationError
from uwbml.features.representation import (
    CIR_REPRESENTATIONS,
    REPRESENTATIONS,
    Representation,
    equalisation_sigma_ns,
    make_representation,
    noise_floor,
    reference_pulse_sigma_ns,
    toa_window,
)

DEVICES = ("dw1000", "dw3000", "3db", "tdsr")


# ---- hand-made CIRs ---------------------------------------------------------------
def _gauss(taps: int, centre: float, sigma: float, period: float = 1.0) -> np.ndarray:
    t = np.arange(taps) * period
    return np.exp(-0.5 * ((t - centre * period) / sigma) ** 2)


def _frame(device: str, re, im=None, fp=100.0, period=1.0) -> pd.DataFrame:
    n = len(re)
    return pd.DataFrame({
        "device": device,
        "cir_re": [np.asarray(r, dtype=np.float32) for r in re],
        "cir_im": [np.asarray(i, dtype=np.float32) for i in im] if im is not None else None,
        "cir_period_ns": period,
        "fp_index": np.broadcast_to(np.asarray(fp, dtype=float), (n,)).copy(),
    })


def test_toa_window_interpolates_at_the_fractional_toa():
    # a linear ramp |h| = k is reproduced exactly by linear interpolation: sample j of the
    # window sits at fp + (j - 30) native samples (period 1 ns)
    taps = 256
    ramp = np.arange(taps, dtype=float)
    re, im = ramp * 0.6, ramp * 0.8  # |h| = ramp
    w = toa_window(_frame("dw1000", [re, re], [im, im], fp=[100.25, 200.5], period=1.0))
    assert w.shape == (2, 40) and w.dtype == np.float32
    expected = np.array([100.25, 200.5])[:, None] + np.arange(-30, 10)[None, :]
    np.testing.assert_allclose(w, expected, rtol=1e-5)


def test_toa_window_resamples_the_period_and_zero_pads():
    # TDSR-like grid of 0.061 ns: window points are 1 ns apart = 1 / 0.061 native samples;
    # an RF-modulated Gaussian gives its envelope (Hilbert), points before tap 0 are 0
    period, taps, fc_ghz = 0.061, 1632, 4.3
    t_ns = np.arange(taps) * period
    env = _gauss(taps, 800.0, 1.0, period)
    rf = env * np.cos(2 * np.pi * fc_ghz * t_ns)
    w = toa_window(_frame("tdsr", [rf], fp=800.0, period=period))[0]
    expected = np.exp(-0.5 * (np.arange(-30, 10) / 1.0) ** 2)
    # Hilbert envelope of a 4.3 GHz carrier under a 1-ns Gaussian: exact to ~1e-3 of the
    # peak (spectral overlap of the negative-frequency image is ~exp(-(2 pi 4.3)^2 / 2))
    np.testing.assert_allclose(w, expected, atol=5e-3)
    w0 = toa_window(_frame("tdsr", [rf], fp=10.0, period=period))[0]
    assert np.all(w0[:30] == 0.0)  # the TOA is 0.61 ns into the buffer: every point before it is outside
    assert w0[30] > 0


def test_energy_kind_is_the_reported_envelope():
    # 3db's cir_re already is sqrt(energy) (uwbml.sim.simulator._reported_cir)
    env = 5.0 * _gauss(256, 130.0, 1.3)
    w = toa_window(_frame("3db", [env], fp=130.0))[0]
    np.testing.assert_allclose(w[30], 5.0, rtol=1e-6)


def test_equalisation_kernel_widens_every_pulse_to_the_reference():
    ref = reference_pulse_sigma_ns()
    np.testing.assert_allclose(ref, 1.271084, atol=1e-5)  # 3db: 380 MHz at -10 dB
    # power profile of a Gaussian envelope of std s has std s / sqrt(2); smoothing with the
    # kernel must give the reference's power std
    for s in (0.44, 0.53, 0.78):
        k = equalisation_sigma_ns(s, ref)
        np.testing.assert_allclose((s / np.sqrt(2)) ** 2 + k**2, (ref / np.sqrt(2)) ** 2, rtol=1e-12)
    assert equalisation_sigma_ns(2.0, ref) == 0.0


def test_noise_floor_is_the_mean_noise_power_and_ignores_a_stray_path():
    r = np.random.default_rng(0)
    power = r.exponential(2.0, size=(50, 600))
    power[:, 100] = 1e6  # a wrapped-around path in the noise region
    est = noise_floor(power, np.full(50, 500.0), 1.0)
    # ~480 exponential samples: the mean has 4.6 % relative std; 20 % is four of them
    np.testing.assert_allclose(est, 2.0, rtol=0.2)
    np.testing.assert_allclose(est.mean(), 2.0, rtol=0.03)


# ---- errors -----------------------------------------------------------------------
def _good() -> pd.DataFrame:
    env = _gauss(256, 130.0, 1.3) + 0.01
    return _frame("3db", [env, env, env], fp=130.0)


@pytest.mark.parametrize("name", CIR_REPRESENTATIONS)
def test_bad_inputs_name_column_and_row(name):
    rep = make_representation(name)
    with pytest.raises(ValueError, match=r"lacks column\(s\) \['cir_re'"):
        rep.fit(_good().drop(columns=["cir_re"]))
    good = _good()
    if name == "agnostic_link_features":  # calibrated per device: LOS rows at known distances
        good = good.assign(measured_distance_m=5.0, true_distance_m=5.0, condition="los")
    rep.fit(good)
    nan = good.copy()
    nan.at[1, "cir_re"] = np.full(256, np.nan, dtype=np.float32)
    with pytest.raises(ValueError, match="column cir_re has NaN.*row 1"):
        rep.transform(nan)
    out = good.assign(fp_index=[130.0, 130.0, 300.0])
    with pytest.raises(ValueError, match=r"column fp_index must lie inside.*row 2"):
        rep.transform(out)
    neg = good.assign(fp_index=[130.0, np.nan, 130.0])
    with pytest.raises(ValueError, match="column fp_index.*row 1"):
        rep.transform(neg)
    unknown = good.assign(device=["3db", "3db", "uwb9000"])
    with pytest.raises(ValueError, match="column device: unknown device 'uwb9000' in row 2"):
        rep.transform(unknown)
    null = good.copy()
    null["cir_re"] = [good["cir_re"][0], None, good["cir_re"][2]]
    with pytest.raises(ValueError, match="column cir_re is null in row 1"):
        rep.transform(null)


def test_complex_device_without_cir_im_is_a_magnitude_or_an_error():
    env = _gauss(1016, 745.0, 0.5)
    # cir_re >= 0 without cir_im: a magnitude-only CIR (the contract's rule, eWINE), read as |h|
    assert np.isfinite(toa_window(_frame("dw1000", [env], fp=745.0))).all()
    # a real part with negative samples and no imaginary part cannot be a magnitude
    with pytest.raises(ValueError, match="column cir_im is null in row 0"):
        toa_window(_frame("dw1000", [env - 0.5 * env.max()], fp=745.0))


def test_unknown_names_and_states_raise():
    with pytest.raises(ValueError, match="unknown representation 'foo'"):
        make_representation("foo")
    with pytest.raises(ValueError, match="unknown representation"):
        Representation.from_state({"name": "foo"})
    with pytest.raises(ValueError, match="reference must be"):
        make_representation("agnostic_window", reference="mean")


# ---- simulated: the four chips on the same links ----------------------------------
@pytest.fixture(scope="module")
def chips() -> dict[str, pd.DataFrame]:
    from uwbml.sim.config import SimulationConfig
    from uwbml.sim.links import LinkBatch
    from uwbml.sim.simulator import simulate_links

    r = np.random.default_rng(1)
    n = 240
    d, th = r.uniform(2.0, 12.0, n), r.uniform(0.0, 2 * np.pi, n)
    cond = np.array(["los", "concrete", "human"])[r.integers(0, 3, n)]
    links = LinkBatch.from_positions(np.tile([0.0, 0.0, 1.0], (n, 1)), np.c_[d * np.cos(th), d * np.sin(th), np.ones(n)],
                                     condition=cond)
    out = {
        dev: simulate_links(links, dev, 1, config=SimulationConfig(devices=(dev,), store_cir=True), n_threads=1)
        .table.to_pandas()
        for dev in DEVICES
    }
    common = set.intersection(*(set(df["epoch"]) for df in out.values()))  # links no chip lost
    assert len(common) > 200
    return {k: df[df["epoch"].isin(common)].sort_values("epoch").reset_index(drop=True) for k, df in out.items()}


@pytest.fixture(scope="module")
def pooled(chips) -> pd.DataFrame:
    return pd.concat(chips.values(), ignore_index=True)


@pytest.mark.parametrize("name", CIR_REPRESENTATIONS)
def test_shapes_and_state_round_trip(name, pooled):
    rep = make_representation(name).fit(pooled)
    x = rep.transform(pooled)
    assert x.dtype == np.float32 and x.shape == (len(pooled), len(rep.feature_names))
    assert np.isfinite(x).all()
    assert rep.kind == ("window" if name.endswith("window") else "vector") and rep.name == name
    state = json.loads(json.dumps(rep.get_state(), allow_nan=False))
    again = Representation.from_state(state)
    np.testing.assert_array_equal(again.transform(pooled), x)
    assert type(again).from_state(state).get_state() == rep.get_state()


def test_naive_window_is_per_device_min_max(chips, pooled):
    rep = make_representation("naive_window").fit(pooled)
    for df in chips.values():
        x = rep.transform(df)
        np.testing.assert_allclose([x.min(), x.max()], [0.0, 1.0], atol=1e-6)
    only = make_representation("naive_window").fit(chips["dw1000"])
    with pytest.raises(ValueError, match="no min-max for device 'tdsr'.*fitted on \\['dw1000'\\]"):
        only.transform(chips["tdsr"])


def test_agnostic_window_needs_no_fit_and_is_row_local(chips):
    rep = make_representation("agnostic_window")
    a = rep.transform(chips["tdsr"])
    np.testing.assert_array_equal(rep.fit(chips["dw1000"]).transform(chips["tdsr"]), a)
    np.testing.assert_array_equal(rep.transform(chips["tdsr"].iloc[5:9]), a[5:9])  # no data-set scaling
    assert a.min() >= -30.0 and a.max() <= 0.0


def _device_offset(windows: dict[str, np.ndarray]) -> float:
    """Mean over chip pairs of the RMS difference of their mean windows, in pooled within-chip stds.

    Scale-free, so naive [0, 1] and dB windows compare: it is the systematic part of a chip
    change (what a model trained on one chip sees shifted on another).  Per-link distances
    are not used: the chips draw their own multipath realisations of the same geometry.
    """
    pooled_std = np.sqrt(np.mean([w.var(axis=0).mean() for w in windows.values()]))
    return float(np.mean([
        np.sqrt(np.mean((windows[a].mean(axis=0) - windows[b].mean(axis=0)) ** 2)) / pooled_std
        for a, b in itertools.combinations(windows, 2)
    ]))


def test_agnostic_window_removes_most_of_the_chip_offset(chips, pooled):
    naive = make_representation("naive_window").fit(pooled)
    agn = make_representation("agnostic_window")
    d_naive = _device_offset({k: naive.transform(df) for k, df in chips.items()})
    d_agn = _device_offset({k: agn.transform(df) for k, df in chips.items()})
    # measured on links seeded 1, 2, 3: naive 0.79 / 0.66 / 0.68, agnostic 0.42 / 0.46 / 0.40
    # (ratio 0.54-0.70); the bound 0.8 x naive leaves ~15 % for other channel draws
    assert d_agn < 0.8 * d_naive
    assert d_agn < 0.55


def test_agnostic_features_agree_across_chips(chips):
    rep = make_representation("agnostic_features")
    f = {k: pd.DataFrame(rep.transform(df), columns=rep.feature_names) for k, df in chips.items()}
    # the link budget (distance, obstacle loss) drives SNR and energy for every chip:
    # measured pairwise correlations 0.72-0.99 over seeds 1-3, bound 0.6
    for col in ("peak_snr_db", "energy_db"):
        for a, b in itertools.combinations(DEVICES, 2):
            assert np.corrcoef(f[a][col], f[b][col])[0, 1] > 0.6, (col, a, b)
    # delay spread of the coherent chips with >= 100 ns after the TOA: measured r 0.78-0.99
    for a, b in (("dw1000", "dw3000"), ("dw1000", "3db"), ("dw3000", "3db")):
        assert np.corrcoef(f[a]["rms_delay_spread_ns"], f[b]["rms_delay_spread_ns"])[0, 1] > 0.6


# ---- agnostic_link_features: per-device LOS calibration --------------------------
def test_agnostic_link_features_calibration_is_the_los_median(chips, pooled):
    rep = make_representation("agnostic_link_features").fit(pooled)
    assert rep.calibrated_devices == sorted(DEVICES)
    names = rep.feature_names
    for dev, df in chips.items():
        los = df[df["condition"] == "los"]
        # antenna-delay offset: exactly the median LOS range error of the chip
        np.testing.assert_allclose(rep.calibration_[dev]["offset_m"],
                                   np.median(los["measured_distance_m"] - los["true_distance_m"]), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(rep.error_offset(df), rep.calibration_[dev]["offset_m"])
        # the budget is the median of fp_snr + 20 log10 d_true over the LOS rows, so the loss
        # (taken at the *measured* distance, < 1 % off in LOS) has a median within 0.5 dB of 0
        x = rep.transform(los)
        assert abs(np.median(x[:, names.index("fp_loss_db")])) < 0.5
        assert abs(np.median(x[:, names.index("peak_loss_db")])) < 0.5


def test_agnostic_link_features_new_device_needs_calibration(chips, pooled):
    seen = pd.concat([chips[d] for d in ("dw1000", "3db")], ignore_index=True)
    rep = make_representation("agnostic_link_features", correction_scale=0.7).fit(seen)
    with pytest.raises(ValueError, match=r"no LOS calibration for device\(s\) \['tdsr'\].*add_calibration"):
        rep.transform(chips["tdsr"])
    with pytest.raises(ValueError, match="add_calibration"):
        rep.error_offset(chips["tdsr"])
    rep.add_calibration(chips["tdsr"])
    full = make_representation("agnostic_link_features", correction_scale=0.7).fit(pooled)
    # calibrations are per device: adding tdsr later gives what fitting on all four gives
    np.testing.assert_array_equal(rep.transform(chips["tdsr"]), full.transform(chips["tdsr"]))
    assert rep.calibration_["dw1000"] == full.calibration_["dw1000"]
    r = np.linspace(-0.2, 0.5, len(chips["tdsr"]))
    np.testing.assert_allclose(rep.error_from_residual(r, chips["tdsr"]), full.calibration_["tdsr"]["offset_m"] + 0.7 * r)
    with pytest.raises(ValueError, match="correction_scale"):
        make_representation("agnostic_link_features", correction_scale=0.0)
    with pytest.raises(DataValidationError, match="true_distance_m"):
        make_representation("agnostic_link_features").fit(chips["dw1000"].drop(columns="true_distance_m"))


# ---- scikit-learn transformers (issue 17) ----------------------------------------------------
@pytest.mark.parametrize("name", sorted(REPRESENTATIONS))
def test_every_representation_is_a_cloneable_sklearn_transformer(name):
    from sklearn.base import BaseEstimator, TransformerMixin, clone

    rep = make_representation(name)
    assert isinstance(rep, BaseEstimator) and isinstance(rep, TransformerMixin)
    c = clone(rep)
    assert type(c) is type(rep) and c.get_params() == rep.get_params()
    assert c.get_state() == rep.get_state()  # unfitted: the same JSON state


def test_representation_in_a_pipeline_matches_the_steps_by_hand():
    from sklearn.linear_model import LinearRegression
    from sklearn.pipeline import make_pipeline

    from uwbml.io.testing import make_frame

    frame = make_frame(30, devices=("dw1000",))
    y = frame["measured_distance_m"].to_numpy() - frame["true_distance_m"].to_numpy()
    pipe = make_pipeline(make_representation("agnostic_link_features"), LinearRegression()).fit(frame, y)
    rep = make_representation("agnostic_link_features").fit(frame)
    by_hand = LinearRegression().fit(rep.transform(frame), y).predict(rep.transform(frame))
    np.testing.assert_allclose(pipe.predict(frame), by_hand, rtol=1e-12, atol=1e-12)
    assert list(pipe[0].get_feature_names_out()) == rep.feature_names
    pipe.set_params(agnosticlinkfeatures__after=20)
    assert pipe[0].after == 20
