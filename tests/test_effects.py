"""The range-effect registry and each registered effect (uwbml.sim.effects)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from uwbml.devices import get_device
from uwbml.errors import ConfigError, DataValidationError, SimulationError
from uwbml.sim import effects as fx
from uwbml.sim import twr
from uwbml.sim.links import LinkBatch

C = twr.SPEED_OF_LIGHT_M_S
REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference" / "dw1000_range_bias.yaml"


@pytest.fixture(scope="module")
def dw1000():
    return get_device("dw1000")


def make_links(
    n=200, *, anchors=4, seed=0, rx_power_dbm=None, height_a=2.0, height_t=1.0, condition="los"
):
    rng = np.random.default_rng(seed)
    a = np.c_[rng.uniform(-10, 10, (n, 2)), np.full(n, height_a)]
    t = np.c_[rng.uniform(-10, 10, (n, 2)), np.full(n, height_t)]
    ids = np.array([f"A{i % anchors}" for i in range(n)])
    links = LinkBatch.from_positions(
        a, t, anchor_id=ids, tag_id=np.array([f"T{i % 3}" for i in range(n)]), condition=condition
    )
    if rx_power_dbm is not None:
        links = links.with_(
            rx_power_dbm=np.broadcast_to(np.asarray(rx_power_dbm, float), (n,)).copy()
        )
    return links


# ---- registry and config ---------------------------------------------------------
EXPECTED = {
    "antenna_delay",
    "rsl_bias",
    "clock_drift",
    "timestamp_quantisation",
    "ground_two_ray",
    "constant_offset",
    "scale_error",
    "empirical_error",
}


def test_registry_lists_the_effects():
    assert EXPECTED <= set(fx.EFFECTS)
    for name, cls in fx.EFFECTS.items():
        assert cls.name == name and issubclass(cls.Params, fx.EffectParams)
    with pytest.raises(TypeError):
        fx.EFFECTS["x"] = fx.AntennaDelay  # read-only view


def test_register_effect_errors():
    with pytest.raises(TypeError, match="RangeEffect subclass"):
        fx.register_effect(dict)

    class Dup(fx.RangeEffect):
        name = "antenna_delay"

    with pytest.raises(ValueError, match="already registered"):
        fx.register_effect(Dup)

    class NoName(fx.RangeEffect):
        pass

    with pytest.raises(ValueError, match="non-empty identifier"):
        fx.register_effect(NoName)


def test_a_new_effect_is_one_class(dw1000):
    @fx.register_effect
    class Half(fx.RangeEffect):
        name = "test_half_cm"

        class Params(fx.EffectParams):
            amount_m: float = 0.005

        def apply(self, links, device, rng=None, *, state=None):
            return self.result(np.full(len(links), self.params.amount_m))

    try:
        (eff,) = fx.build_effects([{"name": "test_half_cm", "params": {"amount_m": 0.01}}])
        total, truth = fx.apply_effects([eff], make_links(5), dw1000, rng=0)
        np.testing.assert_allclose(total, 0.01)
        assert list(truth) == ["truth_test_half_cm_m", "truth_effects"]
    finally:
        fx.unregister_effect("test_half_cm")


def test_build_effects_errors():
    with pytest.raises(
        ConfigError, match="unknown effect .antena_delay.; registered effects: .*antenna_delay"
    ):
        fx.build_effects([{"name": "antena_delay"}])
    with pytest.raises(
        ConfigError, match="'sprd_s': unknown parameter; allowed parameters: spread_s, unit_seed"
    ):
        fx.build_effects([{"name": "antenna_delay", "params": {"sprd_s": 1e-10}}])
    with pytest.raises(ConfigError, match="'spread_s': Input should be greater than or equal to 0"):
        fx.build_effects([{"name": "antenna_delay", "params": {"spread_s": -1.0}}])
    with pytest.raises(
        ConfigError, match=r"effects\[0\] is malformed \('parameters': unknown parameter\)"
    ):
        fx.build_effects([{"name": "antenna_delay", "parameters": {}}])
    with pytest.raises(ConfigError, match="listed twice"):
        fx.build_effects([{"name": "scale_error"}, {"name": "scale_error", "enabled": False}])
    with pytest.raises(ConfigError, match="must be a list"):
        fx.build_effects({"name": "scale_error"})
    with pytest.raises(ConfigError, match="scheme"):
        fx.build_effects([{"name": "clock_drift", "params": {"scheme": "tdoa"}}])


def test_load_effects_config(tmp_path):
    path = tmp_path / "effects.yaml"
    path.write_text(
        "effects:\n"
        "  - {name: antenna_delay, params: {unit_seed: 7}}\n"
        "  - {name: rsl_bias, enabled: false}\n"
        "  - name: clock_drift\n"
        "    params: {scheme: ds_twr, reply_resp_s: 3.0e-4}\n"
    )
    effects = fx.load_effects_config(path)
    assert [e.name for e in effects] == ["antenna_delay", "rsl_bias", "clock_drift"]
    assert [e.enabled for e in effects] == [True, False, True]
    assert effects[2].params.reply_resp_s == 3e-4
    (tmp_path / "bad.yaml").write_text("- {name: scale_error}\n")
    with pytest.raises(ConfigError, match="'effects' list"):
        fx.load_effects_config(tmp_path / "bad.yaml")


def test_apply_effects_sums_and_records(dw1000):
    links = make_links(300, rx_power_dbm=-80.0)
    effects = fx.build_effects(
        [
            {"name": "antenna_delay"},
            {"name": "rsl_bias", "enabled": False},
            {"name": "clock_drift", "params": {"scheme": "ds_twr"}},
            {"name": "constant_offset", "params": {"offset_m": 0.1}},
        ]
    )
    total, truth = fx.apply_effects(effects, links, dw1000, rng=3)
    parts = [truth[f"truth_{n}_m"] for n in ("antenna_delay", "clock_drift", "constant_offset")]
    np.testing.assert_allclose(total, np.sum(parts, axis=0), rtol=1e-12)
    assert "truth_rsl_bias_m" not in truth
    assert set(truth["truth_effects"]) == {"antenna_delay,clock_drift,constant_offset"}
    assert all(len(v) == len(links) for v in truth.values())
    total2, _ = fx.apply_effects(effects, links, dw1000, rng=3)
    np.testing.assert_array_equal(total, total2)
    with pytest.raises(TypeError, match="build_effects"):
        fx.apply_effects([{"name": "scale_error"}], links, dw1000)


def test_effect_streams_do_not_depend_on_other_effects(dw1000):
    links = make_links(100)
    q = {"name": "timestamp_quantisation"}
    _, alone = fx.apply_effects(fx.build_effects([q]), links, dw1000, rng=9)
    _, mixed = fx.apply_effects(
        fx.build_effects([{"name": "empirical_error"}, q]), links, dw1000, rng=9
    )
    np.testing.assert_array_equal(
        alone["truth_timestamp_quantisation_m"], mixed["truth_timestamp_quantisation_m"]
    )


def test_per_unit_values_are_stable():
    ids = np.array(["A1", "A2", "A1", "A3"])
    v = fx.per_unit_values(ids, lambda g: g.normal(), seed=5, keys=("k",))
    assert v[0] == v[2] and len(set(v)) == 3
    w = fx.per_unit_values(ids[::-1], lambda g: g.normal(), seed=5, keys=("k",))
    np.testing.assert_array_equal(w, v[::-1])
    other = fx.per_unit_values(ids, lambda g: g.normal(), seed=6, keys=("k",))
    assert not np.any(other == v)


# ---- antenna delay -------------------------------------------------------------
def test_antenna_delay_per_unit_and_formula(dw1000):
    eff = fx.AntennaDelay(unit_seed=42)
    r1 = eff.apply(make_links(50, seed=1), dw1000)
    links2 = make_links(80, seed=2)
    r2 = eff.apply(links2, dw1000)
    d1 = dict(
        zip(make_links(50, seed=1).anchor_id, r1.truth["truth_antenna_delay_anchor_s"], strict=True)
    )
    d2 = dict(zip(links2.anchor_id, r2.truth["truth_antenna_delay_anchor_s"], strict=True))
    assert d1 == d2  # the same anchor id always gets the same delay
    # each node's TX+RX residual enters the round trip once: offset = c (d_a + d_t) / 2
    da, dt = r2.truth["truth_antenna_delay_anchor_s"], r2.truth["truth_antenna_delay_tag_s"]
    np.testing.assert_allclose(r2.offset_m, C * (da + dt) / 2, rtol=1e-12)
    # ... which is what the timestamp simulator gives with any TX/RX split of each delay
    tof = links2.true_distance_m / C
    est = twr.alt_ds_twr_tof_s(
        tof,
        reply_resp_s=3e-4,
        reply_init_s=7e-4,
        tx_delay_init_s=0.3 * dt,
        rx_delay_init_s=0.7 * dt,
        tx_delay_resp_s=0.6 * da,
        rx_delay_resp_s=0.4 * da,
    )
    np.testing.assert_allclose(C * (est - tof), r2.offset_m, rtol=1e-6, atol=1e-9)
    # state supplies the unit seed when the parameter is None
    a = fx.AntennaDelay().apply(links2, dw1000, state={"unit_seed": 42})
    np.testing.assert_array_equal(a.offset_m, r2.offset_m)


def test_antenna_delay_spread_statistics(dw1000):
    n = 4000
    ids = np.array([f"N{i}" for i in range(n)])
    d = fx.AntennaDelay(unit_seed=1).unit_delays_s(ids, dw1000)
    # SE(std)/std = 1/sqrt(2n) = 1.1 % for a Gaussian; 5 % is > 4 SE
    np.testing.assert_allclose(d.std(), dw1000.antenna_delay_spread_s, rtol=0.05)
    assert abs(d.mean()) < 5 * dw1000.antenna_delay_spread_s / np.sqrt(n)
    np.testing.assert_allclose(
        fx.AntennaDelay(unit_seed=1, spread_s=0.3e-9).unit_delays_s(ids, dw1000), 2 * d
    )


# ---- RSL bias ---------------------------------------------------------------
def test_range_bias_config_matches_reference():
    if not REFERENCE.is_file():
        pytest.skip(f"shared reference {REFERENCE} not present (fresh clone)")
    ref = yaml.safe_load(REFERENCE.read_text())["aps011_rsl_table"]
    table = fx.load_range_bias_table()
    assert list(table.rsl_dbm) == ref["rsl_dBm"]
    for key, row in ref["bias_cm"].items():
        assert list(table.bias_cm[key]) == row


def test_rsl_bias_table_points_interpolation_and_clamp(dw1000):
    eff = fx.RslBias()
    assert eff.row_key(dw1000) == "prf64_bw500"  # mode_14, channel 5
    rsl = np.array([-61.0, -77.0, -62.0, -50.0, -100.0, -95.0])
    r = eff.apply(make_links(6, rx_power_dbm=rsl), dw1000)
    # APS011 Table 2 PRF64/500 MHz: -11.0 cm @ -61, 0 @ -77, 8.6 cm @ -95; -62 is the mean of -11.0 and -10.5
    np.testing.assert_allclose(
        r.offset_m, [-0.110, 0.0, -0.1075, -0.110, 0.086, 0.086], rtol=0, atol=1e-12
    )


def test_rsl_bias_sign_convention(dw1000):
    # APS011: actual = reported - bias, so reported - actual = bias: too short at strong signal
    r = fx.RslBias(prf_mhz=16, bandwidth_mhz=900).apply(
        make_links(2, rx_power_dbm=[-61.0, -95.0]), dw1000
    )
    np.testing.assert_allclose(r.offset_m, [-0.275, 0.394], rtol=1e-12)
    assert set(r.truth["truth_rsl_bias_row"]) == {"prf16_bw900"}
    doubled = fx.RslBias(scale=2.0).apply(make_links(2, rx_power_dbm=[-61.0, -95.0]), dw1000)
    np.testing.assert_allclose(doubled.offset_m, [-0.22, 0.172], rtol=1e-12)


def test_rsl_bias_errors(dw1000):
    with pytest.raises(SimulationError, match="needs links.rx_power_dbm"):
        fx.RslBias().apply(make_links(3), dw1000)
    with pytest.raises(DataValidationError, match="non-finite"):
        fx.RslBias().apply(make_links(3, rx_power_dbm=np.nan), dw1000)
    with pytest.raises(ConfigError, match="set params.prf_mhz"):
        fx.RslBias().apply(make_links(3, rx_power_dbm=-70.0), get_device("3db"))
    with pytest.raises(ConfigError, match="prf_mhz"):
        fx.RslBias(prf_mhz=32)


# ---- clock drift / quantisation ------------------------------------------------------
def test_clock_drift_ss_twr_matches_closed_form(dw1000):
    links = make_links(200)
    eff = fx.ClockDrift(scheme="ss_twr", reply_resp_s=1e-3, unit_seed=3)
    r = eff.apply(links, dw1000)
    e_a = r.truth["truth_clock_drift_anchor_ppm"] * 1e-6
    e_t = r.truth["truth_clock_drift_tag_ppm"] * 1e-6
    assert np.all(np.abs(e_a) <= dw1000.crystal_ppm * 1e-6) and np.all(np.abs(e_t) <= 20e-6)
    tof = links.true_distance_m / C
    expected = C * twr.ss_twr_error_s(tof, 1e-3, e_t, e_a)  # tag initiates
    np.testing.assert_allclose(r.offset_m, expected, rtol=1e-9, atol=1e-9)
    # per-unit: the same tag id has the same crystal in another batch
    r_again = eff.apply(links.take(np.arange(10)), dw1000)
    np.testing.assert_array_equal(
        r_again.truth["truth_clock_drift_tag_ppm"], r.truth["truth_clock_drift_tag_ppm"][:10]
    )


def test_clock_drift_double_sided_is_small(dw1000):
    links = make_links(200)
    ds = fx.ClockDrift(scheme="ds_twr", unit_seed=3).apply(links, dw1000)
    alt = fx.ClockDrift(
        scheme="alt_ds_twr", reply_resp_s=2e-4, reply_init_s=9e-4, unit_seed=3
    ).apply(links, dw1000)
    m4 = fx.ClockDrift(scheme="4m_alt_ds_twr", reply_init_s=9e-4, unit_seed=3).apply(links, dw1000)
    # |error| <= c Tp 20 ppm = 20e-6 d: under 1 mm for d < 40 m
    for r in (ds, alt, m4):
        assert np.max(np.abs(r.offset_m)) <= 20e-6 * links.true_distance_m.max() + 1e-9


def test_clock_drift_cfo_correction(dw1000):
    links = make_links(100)
    raw = fx.ClockDrift(scheme="ss_twr", unit_seed=3).apply(links, dw1000)
    fixed = fx.ClockDrift(scheme="ss_twr", unit_seed=3, cfo_correction=True).apply(
        links, dw1000, rng=0
    )
    assert np.max(np.abs(fixed.offset_m)) < 1e-3 < np.median(np.abs(raw.offset_m))
    with pytest.raises(ConfigError, match="ss_twr only"):
        fx.ClockDrift(scheme="ds_twr", cfo_correction=True).apply(links, dw1000)


def test_timestamp_quantisation_statistics(dw1000):
    links = make_links(20000)
    r = fx.TimestampQuantisation(scheme="ss_twr").apply(links, dw1000, rng=4)
    # SS-TWR: c * lsb / sqrt(12) = 1.35 mm; SE(std) < 0.5 % at n = 20000, allow 3 %
    np.testing.assert_allclose(
        r.offset_m.std(), C * dw1000.timestamp_lsb_s / np.sqrt(12), rtol=0.03
    )
    ds = fx.TimestampQuantisation(scheme="ds_twr").apply(links, dw1000, rng=4)
    np.testing.assert_allclose(ds.offset_m.std(), C * dw1000.timestamp_lsb_s / 4, rtol=0.03)


# ---- ground two-ray ----------------------------------------------------------------
def test_ground_excess_delay_and_fresnel():
    dh, ha, hb = np.array([0.5, 3.0, 30.0, 3000.0]), 2.0, 1.2
    direct = (np.sqrt(dh**2 + (ha + hb) ** 2) - np.sqrt(dh**2 + (ha - hb) ** 2)) / C
    np.testing.assert_allclose(fx.ground_excess_delay_s(dh, ha, hb), direct, rtol=1e-6)
    # long range: 2 ha hb / (dh c)
    np.testing.assert_allclose(
        fx.ground_excess_delay_s(3e4, ha, hb), 2 * ha * hb / 3e4 / C, rtol=1e-6
    )
    eps = 5.0
    for pol in ("vertical", "horizontal"):
        np.testing.assert_allclose(
            fx.fresnel_reflection_coefficient(1e-9, eps, pol), -1.0, atol=1e-7
        )
    s = np.sqrt(eps)
    np.testing.assert_allclose(
        fx.fresnel_reflection_coefficient(np.pi / 2, eps, "horizontal"), (1 - s) / (1 + s)
    )
    np.testing.assert_allclose(
        fx.fresnel_reflection_coefficient(np.pi / 2, eps, "vertical"), (s - 1) / (s + 1)
    )
    brewster = np.arctan(1 / s)  # grazing Brewster angle: vertical coefficient vanishes
    np.testing.assert_allclose(
        fx.fresnel_reflection_coefficient(brewster, eps, "vertical"), 0.0, atol=1e-12
    )
    with pytest.raises(ValueError, match="eps_r must be > 1"):
        fx.fresnel_reflection_coefficient(0.1, 0.5)
    with pytest.raises(ValueError, match="polarisation"):
        fx.fresnel_reflection_coefficient(0.1, 4.0, "circular")


def test_gaussian_pulse_bandwidth():
    b, x = 499.2e6, 3.0
    sigma = fx.gaussian_pulse_sigma_s(b, x)
    # power spectrum of exp(-t^2 / 2 sigma^2) is X dB down at f = B / 2
    np.testing.assert_allclose(
        10 * np.log10(np.exp(-4 * np.pi**2 * sigma**2 * (b / 2) ** 2)), -x, rtol=1e-12
    )


def test_leading_edge_shift_limits_and_small_echo():
    sig, fc, f = 0.5e-9, 6.4896e9, 0.3
    delay = np.linspace(0, 4 * sig, 41)
    zero, gain0 = fx.leading_edge_shift_s(delay, 0.0, centre_freq_hz=fc, pulse_sigma_s=sig)
    np.testing.assert_allclose(zero, 0.0, atol=1e-15)
    np.testing.assert_allclose(gain0, 1.0, rtol=1e-3)
    far, _ = fx.leading_edge_shift_s(
        [13 * sig, 40 * sig], -0.9, centre_freq_hz=fc, pulse_sigma_s=sig
    )
    np.testing.assert_array_equal(far, 0.0)  # resolved echo: leading edge untouched
    # first order in a small echo g: |s| ~ p(t) + Re(g') p(t - D), peak ~ 1 + Re(g') p(D), so
    # dt = Re(g') [f p(D) - p(t0 - D)] / p'(t0) with t0 = -sigma sqrt(-2 ln f), g' = g exp(-j 2 pi fc D)
    g = 0.01
    shift, _ = fx.leading_edge_shift_s(
        delay, g, centre_freq_hz=fc, pulse_sigma_s=sig, samples_per_sigma=200
    )
    t0 = -sig * np.sqrt(-2 * np.log(f))

    def p(t):
        return np.exp(-0.5 * (t / sig) ** 2)

    re_g = g * np.cos(2 * np.pi * fc * delay)
    expected = re_g * (f * p(delay) - p(t0 - delay)) / (-t0 / sig**2 * f)
    # The remainder is second order: measured 1.7e-5 sigma at g = 0.01 and 6.7e-5 at
    # g = 0.02 (x4, as g^2 should); allow 3x, i.e. 5e-5 sigma, against a 3e-3 sigma signal.
    np.testing.assert_allclose(shift, expected, rtol=0, atol=5e-5 * sig)
    assert np.max(np.abs(expected)) > 20 * 5e-5 * sig  # the check is not vacuous


def test_ground_two_ray_dips_follow_signal_drops(dw1000):
    n = 1500
    a = np.c_[np.zeros(n), np.zeros(n), np.full(n, 1.5)]
    t = np.c_[np.linspace(2, 60, n), np.zeros(n), np.full(n, 0.5)]
    r = fx.GroundTwoRay().apply(LinkBatch.from_positions(a, t), dw1000)
    off, gain = r.offset_m, r.truth["truth_ground_two_ray_peak_gain_db"]
    # seed 001 sec. III-C: range-bias dips coincide with drops of the signal strength
    assert off.min() < -0.02 and np.corrcoef(off, gain)[0, 1] > 0.8
    assert np.all(off[gain < -3] < 0)
    assert np.max(np.abs(off)) < C * fx.gaussian_pulse_sigma_s(dw1000.pulse_bandwidth_hz)
    np.testing.assert_array_equal(r.truth["truth_ground_two_ray_gamma"], -0.7)


def test_ground_two_ray_fresnel_and_errors(dw1000):
    links = make_links(50)
    r = fx.GroundTwoRay(eps_r=5.0).apply(links, dw1000)
    psi = np.arctan2(links.anchor_height_m + links.tag_height_m, links.horizontal_distance_m)
    np.testing.assert_allclose(
        r.truth["truth_ground_two_ray_gamma"], fx.fresnel_reflection_coefficient(psi, 5.0)
    )
    none = fx.GroundTwoRay(reflection_coefficient=0.0).apply(links, dw1000)
    np.testing.assert_allclose(none.offset_m, 0.0, atol=1e-9)
    with pytest.raises(DataValidationError, match="heights above ground_z_m"):
        fx.GroundTwoRay().apply(make_links(5, height_t=0.0), dw1000)
    with pytest.raises(DataValidationError, match="heights above ground_z_m"):
        fx.GroundTwoRay(ground_z_m=1.5).apply(make_links(5), dw1000)


# ---- simple offsets ------------------------------------------------------------------
def test_constant_offset_and_scale_error(dw1000):
    links = make_links(8, anchors=2)
    eff = fx.ConstantOffset(
        offset_m=0.01,
        per_device_m={"dw1000": 0.1, "3db": 5.0},
        per_anchor_m={"A1": 0.02},
        per_tag_m={"T0": -0.03},
    )
    r = eff.apply(links, dw1000)
    expected = (
        0.11 + np.where(links.anchor_id == "A1", 0.02, 0) + np.where(links.tag_id == "T0", -0.03, 0)
    )
    np.testing.assert_allclose(r.offset_m, expected, rtol=1e-12)
    s = fx.ScaleError(factor=1.001).apply(links, dw1000)
    np.testing.assert_allclose(s.offset_m, 1e-3 * links.true_distance_m, rtol=1e-9)
    with pytest.raises(ConfigError, match="factor"):
        fx.ScaleError(factor=0)


def test_empirical_error_effect(dw1000):
    links = make_links(4000, condition=np.where(np.arange(4000) % 2, "los", "concrete"))
    r = fx.EmpiricalError().apply(links, dw1000, rng=1)
    los = r.offset_m[links.condition == "los"]
    # N(0.004, 0.071): SE(mean) = 0.071 / sqrt(2000) = 1.6 mm, allow 5 SE
    assert abs(los.mean() - 0.004) < 0.008
    with pytest.raises(SimulationError, match="available conditions"):
        fx.EmpiricalError().apply(make_links(3, condition="metal"), dw1000)
