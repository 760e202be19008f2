"""Channel layer against closed forms and the 802.15.4a model's own statistics."""

from __future__ import annotations

import numpy as np
import pytest

from uwbml.channel.ground import fresnel_reflection, ground_reflection
from uwbml.channel.link import RAY_DIRECT, RAY_GROUND, ChannelConfig, propagate
from uwbml.channel.pathloss import SPEED_OF_LIGHT_M_S, free_space_path_loss_db
from uwbml.channel.sv import generate_sv, list_environments, load_environment
from uwbml.errors import ConfigError

R_TOL = 1e-9


def test_free_space_path_loss_closed_form():
    d = np.array([1.0, 2.0, 10.0])
    f = 6.4896e9
    expected = 20 * np.log10(4 * np.pi * d * f / SPEED_OF_LIGHT_M_S)
    np.testing.assert_allclose(free_space_path_loss_db(d, f), expected, rtol=R_TOL)
    # doubling distance costs 6.02 dB
    np.testing.assert_allclose(np.diff(free_space_path_loss_db([1.0, 2.0], f)), 20 * np.log10(2), rtol=R_TOL)


def test_fresnel_limits():
    eps = 5.0
    np.testing.assert_allclose(fresnel_reflection(0.0, eps), -1.0, atol=1e-12)  # grazing
    normal = (np.sqrt(eps) - 1) / (np.sqrt(eps) + 1)
    np.testing.assert_allclose(np.real(fresnel_reflection(np.pi / 2, eps)), normal, rtol=1e-12)
    np.testing.assert_allclose(np.real(fresnel_reflection(np.pi / 2, eps, "horizontal")), -normal, rtol=1e-12)


def test_ground_reflection_geometry():
    dh, ha, hb = np.array([3.0, 10.0]), np.array([1.0, 2.0]), np.array([1.5, 0.5])
    tau, gain, psi = ground_reflection(dh, ha, hb)
    expected = (np.hypot(dh, ha + hb) - np.hypot(dh, ha - hb)) / SPEED_OF_LIGHT_M_S
    np.testing.assert_allclose(tau, expected, rtol=R_TOL)
    np.testing.assert_allclose(psi, np.arctan2(ha + hb, dh), rtol=R_TOL)
    assert np.all(np.abs(gain) < 1)


@pytest.mark.parametrize("env", list_environments())
def test_sv_realisations_have_unit_energy_and_start_at_zero(env):
    mp = generate_sv(load_environment(env), 300, rng=1)
    np.testing.assert_allclose(mp.total_power(), 1.0, rtol=1e-9)
    assert np.all(mp.n_rays >= 1)
    p = load_environment(env)
    first = mp.excess_delay_s[mp.first]
    if p.nlos != 1:
        np.testing.assert_array_equal(first, 0.0)  # first ray of the first cluster at the direct path
    assert np.all(mp.excess_delay_s >= 0)


def test_sv_first_cluster_ray_rate_matches_mixed_poisson():
    """Rays of the first cluster (CM1, mixed Poisson) arrive at the model's mean rate."""
    p = load_environment("residential_los")
    mp = generate_sv(p, 4000, rng=3, dynamic_range_db=80.0)
    # count rays with excess delay < 10 ns that belong to cluster 0: cluster gaps are
    # Exp(1/Lam) ~ 21 ns, so condition on realisations whose second cluster is later than 12 ns
    tau = mp.excess_delay_s * 1e9
    counts = np.bincount(mp.row, weights=(tau < 10.0), minlength=mp.n)
    mean_gap = p.beta / p.lambda_1 + (1 - p.beta) / p.lambda_2
    expected_min = 1 + 10.0 / mean_gap  # at least the first cluster's rays
    # second-cluster rays can only add; allow the Poisson standard error of the mean (5 sigma)
    se = np.sqrt(10.0 / mean_gap) / np.sqrt(mp.n)
    assert counts.mean() > expected_min - 5 * se


def test_unknown_environment_and_condition():
    with pytest.raises(ConfigError, match="unknown channel model"):
        load_environment("CM99")
    with pytest.raises(ConfigError, match="unknown condition"):
        propagate([3.0], ["plasma"], 6.5e9, 0)


def test_direct_path_delay_and_obstacle_excess():
    d = np.full(200, 5.0)
    ch_los = propagate(d, np.full(200, "los"), 6.5e9, 1)
    ch_con = propagate(d, np.full(200, "concrete"), 6.5e9, 1)
    dp = ch_los.kind == RAY_DIRECT
    np.testing.assert_allclose(ch_los.delay_s[dp], 5.0 / SPEED_OF_LIGHT_M_S, rtol=R_TOL)
    dpc = ch_con.kind == RAY_DIRECT
    extra = (ch_con.delay_s[dpc] - 5.0 / SPEED_OF_LIGHT_M_S) * SPEED_OF_LIGHT_M_S
    np.testing.assert_allclose(extra, ch_con.direct_excess_delay_s * SPEED_OF_LIGHT_M_S, rtol=1e-9)
    assert extra.mean() > 0.2  # a 29 cm concrete slab adds decimetres (calibrated, see materials.yaml)


def test_ndp_removes_the_direct_path_and_ground_ray_follows_geometry():
    n = 50
    d = np.linspace(2, 10, n)
    ch = propagate(d, np.full(n, "ndp"), 6.5e9, 2)
    assert not ch.direct_present.any()
    assert np.all(ch.gain[ch.kind == RAY_DIRECT] == 0)
    ch = propagate(d, np.full(n, "los"), 6.5e9, 2, horizontal_distance_m=d, height_a_m=np.ones(n), height_b_m=np.ones(n))
    g = ch.kind == RAY_GROUND
    tau, _, _ = ground_reflection(d, np.ones(n), np.ones(n))
    np.testing.assert_allclose(ch.delay_s[g] - ch.tof_s, tau, rtol=1e-9)
    ch_off = propagate(d, np.full(n, "los"), 6.5e9, 2, config=ChannelConfig(ground={"enabled": False}),
                       horizontal_distance_m=d, height_a_m=np.ones(n), height_b_m=np.ones(n))
    assert not np.any(ch_off.kind == RAY_GROUND)


def test_ground_roughness_scales_the_ground_ray_only():
    # the roughness factor exp(-8 (pi h sin psi / lambda)^2) multiplies the ground ray's amplitude and
    # nothing else: same seed, same rays, the ground gains in the ratio of the factor
    n = 40
    d = np.linspace(2, 60, n)
    kw = dict(horizontal_distance_m=d, height_a_m=np.full(n, 1.5), height_b_m=np.ones(n))
    env = "outdoor_los"
    smooth = propagate(d, np.full(n, "los"), 6.4896e9, 4, config=ChannelConfig(environment=env, ground={"roughness_m": 0.0}), **kw)
    rough = propagate(d, np.full(n, "los"), 6.4896e9, 4, config=ChannelConfig(environment=env, ground={"roughness_m": 0.2}), **kw)
    g = smooth.kind == RAY_GROUND
    np.testing.assert_array_equal(smooth.gain[~g], rough.gain[~g])
    np.testing.assert_array_equal(smooth.delay_s, rough.delay_s)
    _, _, psi = ground_reflection(d, np.full(n, 1.5), np.ones(n))
    lam = SPEED_OF_LIGHT_M_S / 6.4896e9
    rho = np.exp(-8 * (np.pi * 0.2 * np.sin(psi) / lam) ** 2)
    np.testing.assert_allclose(rough.gain[g], smooth.gain[g] * rho, rtol=1e-12)
    assert rho[0] < 1e-6 and 0.05 < rho[-1] < 0.1  # steep at 2 m nothing is left; grazing at 60 m, 8 %
    # None: the environment's value (outdoor_los sets 0.2 m, fitted by `uwbml run ground_hanyang`)
    default = propagate(d, np.full(n, "los"), 6.4896e9, 4, config=ChannelConfig(environment=env), **kw)
    np.testing.assert_array_equal(default.gain, rough.gain)
    office = propagate(d, np.full(n, "los"), 6.4896e9, 4, config=ChannelConfig(environment="office_los"), **kw)
    office0 = propagate(d, np.full(n, "los"), 6.4896e9, 4,
                        config=ChannelConfig(environment="office_los", ground={"roughness_m": 0.0}), **kw)
    np.testing.assert_array_equal(office.gain, office0.gain)  # indoors: a smooth floor
    with pytest.raises(ValueError):
        ChannelConfig(ground={"roughness_m": -0.1})


def test_path_loss_gives_link_loss_at_long_range():
    """Distance-dependent SNR: a DW1000 link fades out in the hundreds of metres."""
    from uwbml.devices import get_device

    p = get_device("dw1000")
    d = np.array([5.0, 50.0, 2000.0])
    snr = p.snr_per_tap_db(p.link.tx_power_dbm - free_space_path_loss_db(d, p.centre_freq_hz))
    assert snr[0] > snr[1] > snr[2]
    assert snr[2] < p.link.detection_snr_db < snr[0]


def test_propagate_is_deterministic():
    d = np.linspace(1, 10, 40)
    a = propagate(d, np.full(40, "human"), 6.5e9, 5)
    b = propagate(d, np.full(40, "human"), 6.5e9, 5)
    np.testing.assert_array_equal(a.delay_s, b.delay_s)
    np.testing.assert_array_equal(a.gain, b.gain)


def test_generate_sv_is_sv_rays_normalised():
    """generate_sv wraps sv_rays: same rays, amplitudes normalised to unit energy."""
    from uwbml.channel.sv import sv_rays

    p = load_environment("office_los")
    mp = generate_sv(p, 200, rng=4)
    rays = sv_rays(p, 200, np.random.default_rng(4))
    np.testing.assert_array_equal(mp.n_rays, rays.n_rays)
    np.testing.assert_array_equal(mp.excess_delay_s, rays.excess_delay_s)
    np.testing.assert_array_equal(mp.phase_rad, rays.phase_rad)
    tot = np.add.reduceat(rays.power, mp.first)
    np.testing.assert_allclose(mp.amplitude**2, rays.power / np.repeat(tot, mp.n_rays), rtol=R_TOL)


@pytest.mark.parametrize("env", ["office_los", "residential_nlos", "industrial_nlos"])
def test_sv_rays_drop_first_leaves_out_exactly_the_first_ray(env):
    """drop_first removes each realisation's first ray and nothing else (in distribution)."""
    from uwbml.channel.sv import sv_rays

    p = load_environment(env)
    n = 3000
    full = sv_rays(p, n, np.random.default_rng(5))
    dropped = sv_rays(p, n, np.random.default_rng(6), drop_first=True)
    # ray counts are Poisson-like with sd ~ sqrt(mean) per realisation: 6 standard errors
    se = np.sqrt(full.n_rays.var() / n + dropped.n_rays.var() / n)
    assert abs(full.n_rays.mean() - 1 - dropped.n_rays.mean()) <= 6 * se  # exact for the TDL (CM8)
    if p.nlos != 1:
        # the only ray at zero excess delay was the first cluster's first ray
        assert np.all(dropped.excess_delay_s > 0)
        assert np.count_nonzero(full.excess_delay_s == 0) == n
