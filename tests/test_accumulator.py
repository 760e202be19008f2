"""The CIR-dump effects of the simulator (issue 13 item 5): accumulator (symbols, saturation,
native noise against RXPACC, self-noise, colour, DC, quantisation), pulse template,
first-path buffer position, per-frame buffer jitter, room tail, S-V overrides.  All off by default."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from uwbml.channel.link import ChannelConfig, LinkChannel, propagate
from uwbml.channel.reverb import DiffuseTail, diffuse_tail_rays
from uwbml.devices import get_device
from uwbml.diagnosis.cir_setup import CirSetup, simulate_matching
from uwbml.errors import ConfigError
from uwbml.features.cir_shape import cir_level_features, diag_values
from uwbml.sim.links import LinkBatch
from uwbml.sim.simulator import _strongest_excess_taps, simulate_links

DEV = "dw1000"


def _device(**overrides):
    return CirSetup().with_overrides(overrides, DEV).device


def _links(n=120, d=(2.0, 6.0), condition="los"):
    dist = np.linspace(*d, n)
    return LinkBatch.from_positions(np.tile([0, 0, 1.2], (n, 1)), np.c_[dist, np.zeros(n), np.full(n, 1.2)],
                                    condition=condition)


def _table(dev, n=120, seed=0, **kw):
    return simulate_links(_links(n, **{k: v for k, v in kw.items() if k in ("d", "condition")}), dev, rng=seed,
                          repeats=kw.get("repeats", 1)).table.to_pandas()


def _noise(tab):
    """Per row: complex mean and de-meaned per-quadrature std of the taps > 20 before fp_index."""
    h = np.stack(tab.cir_re.to_numpy()).astype(float) + 1j * np.stack(tab.cir_im.to_numpy()).astype(float)
    mask = np.arange(h.shape[1])[None, :] < np.floor(tab.fp_index.to_numpy())[:, None] - 20
    m = mask.sum(axis=1)
    dc = np.where(mask, h, 0).sum(axis=1) / m
    sd = np.sqrt((np.abs(np.where(mask, h - dc[:, None], 0)) ** 2).sum(axis=1) / (2 * m))
    return dc, sd, h, mask


def test_new_effects_are_off_by_default_and_explicit_defaults_change_nothing():
    dev = get_device(DEV)
    assert dev.accumulator is None and dev.pulse_template is None
    assert dev.toa.first_path_index_quantiles is None and dev.toa.peak_alignment == 0.0
    assert not dev.toa.first_path_per_frame
    cfg = ChannelConfig()
    assert cfg.diffuse_tail is None and cfg.sv_overrides is None
    # switching an effect "on" at its neutral value is the same simulation, bit for bit
    same = _device(**{"device.toa.peak_alignment": 0.0, "device.toa.first_path_per_frame": False})
    a, b = _table(dev, 40), _table(same, 40)
    np.testing.assert_array_equal(np.stack(a.cir_re.to_numpy()), np.stack(b.cir_re.to_numpy()))
    np.testing.assert_array_equal(a.measured_distance_m, b.measured_distance_m)


def test_native_noise_follows_rxpacc_as_configured():
    # symbols uniform in 200..800, no saturation: thermal std 100 (N / 500)^0.5 per quadrature
    for exponent in (0.5, 0.0):
        dev = _device(**{"device.accumulator": {"symbols_quantiles": [200.0, 800.0], "noise_std": 100.0,
                                                 "noise_ref_symbols": 500.0, "noise_rxpacc_exponent": exponent}})
        tab = _table(dev, 200, seed=1)
        n = diag_values(tab, "RXPACC")
        assert n.min() >= 200 and n.max() <= 800 and np.ptp(n) > 400
        _, sd, _, _ = _noise(tab)
        slope, icpt = np.polyfit(np.log(n / 500.0), np.log(sd), 1)
        # each std comes from ~700 taps (2.7 % scatter): the fitted exponent over a 4:1 range
        # of N is good to ~0.01, the level to ~0.3 %
        assert slope == pytest.approx(exponent, abs=0.03)
        assert np.exp(icpt) == pytest.approx(100.0, rel=0.02)


def test_saturation_stops_accumulation_at_the_level():
    level = 16384.0
    dev = _device(**{"device.accumulator": {"symbols_quantiles": [1000.0, 1000.0], "saturation_level": level,
                                             "gain_db": -12.0, "noise_std": 120.0}})
    tab = _table(dev, 150, seed=2, d=(1.0, 9.0))
    n = diag_values(tab, "RXPACC")
    h = np.stack(tab.cir_re.to_numpy()) + 1j * np.stack(tab.cir_im.to_numpy())
    top = np.maximum(np.abs(h.real), np.abs(h.imag)).max(axis=1)
    stopped = n < 1000
    assert 0.2 < stopped.mean() < 1.0  # close links saturate, far ones use every symbol
    # the chip stops on its noisy accumulator: the largest component ends within one symbol's
    # increment (top / N) above the level
    assert np.all(top[stopped] >= level - 1e-3)
    assert np.all(top[stopped] <= level + top[stopped] / n[stopped] + 1e-3)
    assert np.all(top[~stopped] < level + top[~stopped] / 1000.0)
    # the power formula gives back the same level either way: N scales the dump and RXPACC alike
    assert np.corrcoef(np.log(n[stopped]), -np.log(tab.true_distance_m[stopped]))[0, 1] < -0.5


def test_dc_offset_quantisation_and_colour():
    dev = _device(**{"device.accumulator": {"dc_per_symbol": [0.2, -0.1], "noise_std": 50.0, "quantise": True,
                                             "noise_filter_re": [1.0, 1.0], "noise_filter_im": [0.0, 0.0]}})
    tab = _table(dev, 80, seed=3)
    dc, sd, h, mask = _noise(tab)
    n = diag_values(tab, "RXPACC")
    np.testing.assert_array_equal(h.real, np.round(h.real))  # integers, as ACC_MEM holds them
    # the DC adds up with the symbols: N (0.2 - 0.1j); its noise-tap mean scatters by
    # sd sqrt(2) / sqrt(700) ~ 3 native units (coloured noise: x sqrt(2))
    np.testing.assert_allclose(dc.real, 0.2 * n, atol=12.0)
    np.testing.assert_allclose(dc.imag, -0.1 * n, atol=12.0)
    # the FIR [1, 1] (unit power gain) gives lag-1 correlation 1/2 and keeps the std
    f = cir_level_features(tab)
    np.testing.assert_allclose(f["noise_lag1_corr"].mean(), 0.5, atol=0.02)
    np.testing.assert_allclose(np.median(sd), 50.0 * np.sqrt(np.median(n) / 1000.0), rtol=0.05)


def test_self_noise_scales_with_peak_over_sqrt_rxpacc():
    # negligible thermal noise: the noise is the self-noise, 10^(-20/20) peak / sqrt(N)
    dev = _device(**{"device.accumulator": {"symbols_quantiles": [300.0, 900.0], "noise_std": 1e-3,
                                             "self_noise_db": -20.0}})
    tab = _table(dev, 150, seed=4)
    _, sd, h, _ = _noise(tab)
    n = diag_values(tab, "RXPACC")
    ratio = sd / (np.abs(h).max(axis=1) / np.sqrt(n))
    # the measured peak carries the noise too (1 % of it): 0.1 within a few %
    assert np.median(ratio) == pytest.approx(0.1, rel=0.05)
    assert np.percentile(ratio, 90) / np.percentile(ratio, 10) < 1.2


def test_pulse_template_reproduces_itself():
    from uwbml.diagnosis.cir_effects import estimate_pulse_template

    # a pulse with sidelobes and a quadrature part, on a 1/8-tap grid of +-8 taps; its magnitude
    # peaks at t = 0 with phase 0 (the estimator's convention: a constant delay or phase would be
    # absorbed by the crossing-lead calibration and the carrier phase anyway)
    period = get_device(DEV).cir_period_ns
    t = (np.arange(129) - 64) * period / 8
    true = np.exp(-0.5 * (t / 0.9) ** 2) - 0.2 * np.exp(-0.5 * ((np.abs(t) - 2.6) / 0.6) ** 2)
    true = true + 0.3j * (t / 0.9) * np.exp(-0.5 * (t / 0.9) ** 2)
    taper = np.clip((8 * period - np.abs(t)) / (2 * period), 0, 1)
    true = true * taper
    tpl = {"step_ns": period / 8, "re": list(true.real), "im": list(true.imag)}
    # a single path: no diffuse multipath (K-factor 60 dB) and no ground reflection
    setup = CirSetup().with_overrides({"device.pulse_template": tpl, "channel.k0_db": 60.0,
                                       "channel.ground": {"enabled": False}}, DEV)
    geo = pd.DataFrame({"device": DEV, "anchor_x_m": 0.0, "anchor_y_m": 0.0, "anchor_z_m": 1.2,
                        "tag_x_m": np.linspace(2.0, 6.0, 300), "tag_y_m": 0.0, "tag_z_m": 1.2, "condition": "los"})
    tab = simulate_matching(geo, setup=setup, rng=5)
    est = estimate_pulse_template(tab, setup=setup)["device.pulse_template"]
    got = np.asarray(est["re"]) + 1j * np.asarray(est["im"])
    assert est["step_ns"] == pytest.approx(period / 8)
    # equal up to the estimator's taper of the outer quarter and the sub-tap alignment error
    # (a parabola through three log-magnitude taps of a non-Gaussian peak: ~0.05 taps)
    inner = np.abs(t) <= 5 * period
    assert np.max(np.abs(got[inner] - true[inner])) < 0.06
    assert np.max(np.abs(np.abs(got) - np.abs(true))[inner]) < 0.05


def test_first_path_quantiles_alignment_and_per_frame_jitter():
    q = list(np.linspace(730.0, 760.0, 21) ** 1.0)
    dev = _device(**{"device.toa.first_path_index_quantiles": q})
    tab = _table(dev, 400, seed=6)
    f0 = tab.truth_first_path_index.to_numpy()
    # uniform on 730..760 (linear quantiles): mean 745, std 30 / sqrt(12) = 8.7
    assert f0.min() >= 730 and f0.max() <= 760
    assert f0.mean() == pytest.approx(745.0, abs=1.5) and f0.std() == pytest.approx(8.66, rel=0.1)
    # static links seen in several frames: the buffer position is redrawn per frame only when asked
    once = _table(get_device(DEV), 10, seed=7, repeats=4).truth_first_path_index.to_numpy().reshape(10, 4)
    per = _table(_device(**{"device.toa.first_path_per_frame": True}), 10, seed=7, repeats=4)
    per_f0 = per.truth_first_path_index.to_numpy().reshape(10, 4)
    assert np.all(np.ptp(once, axis=1) == 0) and np.all(np.ptp(per_f0, axis=1) > 0)
    # the strongest ray's excess delay, by link
    ch = LinkChannel(n=2, row=np.array([0, 0, 1, 1]), delay_s=np.array([10e-9, 15e-9, 20e-9, 21e-9]),
                     gain=np.array([0.5, 1.0, 2.0, 1.0], dtype=complex), kind=np.zeros(4, np.int8),
                     distance_m=np.array([3.0, 6.0]), tof_s=np.array([10e-9, 20e-9]),
                     direct_excess_delay_s=np.zeros(2), direct_attenuation_db=np.zeros(2),
                     direct_present=np.ones(2, bool))
    np.testing.assert_allclose(_strongest_excess_taps(ch, 1e-9), [5.0, 0.0])


def test_room_tail_follows_its_power_delay_profile():
    tail = DiffuseTail(gain_db_per_ns=-60.0, decay_ns=15.0, spacing_ns=1.0)
    rng = np.random.default_rng(8)
    tof = np.full(4000, 10e-9)
    row, delay, gain = diffuse_tail_rays(tail, tof, rng, max_excess_delay_ns=300.0)
    tau = (delay - 10e-9) * 1e9
    assert tau.min() >= 0 and tau.max() <= 6 * 15.0 and np.all(np.bincount(row) == 90)
    p = pd.Series(np.abs(gain) ** 2).groupby(np.floor(tau / 5.0)).mean()
    slope, icpt = np.polyfit(p.index.to_numpy() * 5.0 + 2.5, np.log(p.to_numpy()), 1)
    # 4000 links x 5 rays per bin: each bin's mean power to ~0.7 %: decay and onset to ~1 %
    assert -1.0 / slope == pytest.approx(15.0, rel=0.03)
    assert 10 * np.log10(np.exp(icpt)) == pytest.approx(-60.0, abs=0.2)
    # through the channel: the tail's rays join every link; none below the receiver floor
    ch = propagate(np.full(50, 4.0), np.full(50, "los"), 6.4896e9, 0,
                   config=ChannelConfig(diffuse_tail=tail), ray_floor_gain=1e-9)
    base = propagate(np.full(50, 4.0), np.full(50, "los"), 6.4896e9, 0, ray_floor_gain=1e-9)
    assert len(ch.row) > len(base.row)


def test_sv_overrides_and_profile_errors():
    with pytest.raises(ConfigError, match="unknown S-V parameter"):
        propagate(np.full(3, 4.0), np.full(3, "los"), 6.4896e9, 0, config=ChannelConfig(sv_overrides={"Lamda": 1.0}))
    few = propagate(np.full(300, 4.0), np.full(300, "los"), 6.4896e9, 0, config=ChannelConfig(sv_overrides={"Lmean": 1.0}))
    many = propagate(np.full(300, 4.0), np.full(300, "los"), 6.4896e9, 0, config=ChannelConfig(sv_overrides={"Lmean": 9.0}))
    assert len(many.row) > len(few.row)
    with pytest.raises(ValueError, match="accumulator needs a power_formula"):
        CirSetup(device=get_device("3db")).with_overrides({"device.accumulator": {}}, "3db")
    with pytest.raises(ValueError, match="odd length"):
        _device(**{"device.pulse_template": {"step_ns": 0.1, "re": [0.0, 1.0]}})
    with pytest.raises(ValueError, match="non-decreasing"):
        _device(**{"device.toa.first_path_index_quantiles": [750.0, 740.0]})
    with pytest.raises(ValueError, match="set the whole section first"):
        _device(**{"device.accumulator.gain_db": 3.0})


def test_gain_compression_closed_form():
    from uwbml.sim.accumulator import gain_compression

    knee_dbm = -60.0
    p_knee = 1e-6  # -60 dBm in mW
    p = np.array([1e-12, p_knee, 100 * p_knee])
    np.testing.assert_allclose(gain_compression(p, knee_dbm), [1.0, 1.0 / np.sqrt(2.0), 1.0 / np.sqrt(101.0)],
                               rtol=1e-6)
    # far above the knee the output amplitude sqrt(P) g stops growing: sqrt(P_knee)
    big = np.array([1e3, 1e5]) * p_knee
    np.testing.assert_allclose(np.sqrt(big) * gain_compression(big, knee_dbm), np.sqrt(p_knee), rtol=1e-3)
    np.testing.assert_array_equal(gain_compression(p, None), np.ones(3))


def test_gain_compression_scales_each_rows_signal():
    # common random numbers: with and without a knee the draws are the same, so every row's
    # (nearly noiseless) dump differs by the gain control's factor of that row's received power
    from uwbml.sim.accumulator import gain_compression

    acc = {"symbols_quantiles": [500.0, 500.0], "noise_std": 1e-3, "noise_ref_symbols": 500.0, "gain_db": -14.0}
    lin = _table(_device(**{"device.accumulator": acc}), 60, seed=3, d=(1.0, 8.0))
    knee = _table(_device(**{"device.accumulator": {**acc, "agc_knee_dbm": -70.0}}), 60, seed=3, d=(1.0, 8.0))
    amp = lambda t: np.abs(np.stack(t.cir_re.to_numpy()).astype(float) + 1j * np.stack(t.cir_im.to_numpy())).max(1)  # noqa: E731
    g = gain_compression(10.0 ** (lin["truth_rx_power_dbm"].to_numpy() / 10.0), -70.0)
    assert g.min() < 0.6 and g.max() > 0.9  # the links span the knee
    np.testing.assert_allclose(amp(knee) / amp(lin), g, rtol=1e-3)
    np.testing.assert_array_equal(diag_values(knee, "RXPACC"), 500.0)


def test_link_tail_spread_and_distance_exponent():
    tail = DiffuseTail(gain_db_per_ns=-60.0, decay_ns=15.0, gain_spread_db=4.0, decay_spread=0.3,
                       spread_correlation=-0.5)
    g0, decay = tail.link_parameters(20000, np.random.default_rng(1))
    lv, ld = 10 * np.log10(g0), np.log(decay)
    # 20000 draws: std to ~0.5 %, mean and correlation to ~0.01 (a few standard errors below)
    assert lv.mean() == pytest.approx(-60.0, abs=0.1) and lv.std() == pytest.approx(4.0, rel=0.03)
    assert ld.mean() == pytest.approx(np.log(15.0), abs=0.01) and ld.std() == pytest.approx(0.3, rel=0.03)
    assert np.corrcoef(lv, ld)[0, 1] == pytest.approx(-0.5, abs=0.03)
    # without spread nothing is drawn: a setup without it keeps its random stream
    rng = np.random.default_rng(2)
    DiffuseTail(gain_db_per_ns=-60.0, decay_ns=15.0).link_parameters(10, rng)
    assert rng.random() == np.random.default_rng(2).random()
    # the level follows d^-n: links at 2 m have 2^-2 the mean tail power of links at 1 m
    c = 299_792_458.0
    near = DiffuseTail(gain_db_per_ns=-60.0, decay_ns=15.0, distance_exponent=2.0)
    tof = np.r_[np.full(3000, 1.0), np.full(3000, 2.0)] / c
    row, _, gain = diffuse_tail_rays(near, tof, np.random.default_rng(3), max_excess_delay_ns=300.0)
    p = np.bincount(row, weights=np.abs(gain) ** 2, minlength=6000)
    # 3000 links, each ~90 exponential rays: the mean ratio to ~1 %
    assert p[3000:].mean() / p[:3000].mean() == pytest.approx(0.25, rel=0.04)
    with pytest.raises(ValueError):
        DiffuseTail(gain_db_per_ns=-60.0, decay_ns=15.0, spread_correlation=1.5)
