"""Device profiles: the numbers of the seeds, energy per exchange, adding a device."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from uwbml.devices import get_device, list_devices, load_device_file
from uwbml.errors import ConfigError, UnknownDeviceError
from uwbml.paths import config_dir

# issue 2 table (thesis ch. 3, P1-P3): id -> (centre Hz, bandwidth Hz, period ns, taps, complex)
SEED_TABLE = {
    "dw1000": (6489.6e6, 499.2e6, 1.0016025641, 1016, True),
    "dw3000": (6489.6e6, 600e6, 1.0016025641, 1016, True),
    "3db": (6.52e9, 380e6, 1.0, 256, False),
    "tdsr": (4.3e9, 620e6, 0.061, 1632, False),
}


def test_the_four_profiles_carry_the_seed_numbers():
    assert set(SEED_TABLE) <= set(list_devices())
    for dev, (fc, bw, period, taps, cplx) in SEED_TABLE.items():
        p = get_device(dev)
        assert p.centre_freq_hz == fc
        assert p.pulse_bandwidth_hz == bw
        assert p.cir_period_ns == pytest.approx(period)
        assert p.cir_taps == taps
        assert p.cir_complex is cplx
    assert 992 in get_device("dw1000").cir_taps_allowed  # PRF 16
    assert 3993.6e6 in get_device("dw1000").alt_centre_freqs_hz  # channel 2
    assert get_device("dw3000").toa.first_path_index == (710.0, 750.0)  # P3 sec. 5.2
    assert 129 <= np.mean(get_device("3db").toa.first_path_index) <= 133


def test_diagnostics_have_native_names():
    names = {d.name for d in get_device("dw1000").diagnostics}
    assert {"FP_AMPL1", "FP_AMPL2", "FP_AMPL3", "CIR_PWR", "RXPACC", "STD_NOISE", "FP_INDEX"} <= names
    assert {"vPeak", "noise"} <= {d.name for d in get_device("tdsr").diagnostics}
    units = {d.name: d.unit for d in get_device("3db").diagnostics}
    assert "not dBm" in units["PEAK_AMPL"]


def test_energy_per_exchange_matches_thesis():
    # thesis sec. 3.2.3: DW1000 mode 14 SS-TWR ~180 uJ (237.6 mW TX + 392.7 mW RX over 287 us)
    e_dw = get_device("dw1000").energy_per_exchange_j("ss_twr") * 1e6
    np.testing.assert_allclose(e_dw, 180.0, rtol=0.01)
    # 3db: TX + RX over one 400 us packet = 24.6 uJ; the thesis quotes 28 uJ (it implies a
    # longer receive window than the packet, not documented), so 15 % is the honest band
    e_3db = get_device("3db").energy_per_exchange_j("ss_twr") * 1e6
    np.testing.assert_allclose(e_3db, 24.56, rtol=1e-3)
    assert abs(e_3db - 28.0) / 28.0 < 0.15
    # long-range mode 3: 12x longer packets (3487 vs 287 us) at lower power (Table 3.2)
    e3 = get_device("dw1000").energy_per_exchange_j("ss_twr", mode="mode_3") * 1e6
    np.testing.assert_allclose(e3, 3487 * (0.165 + 0.2673), rtol=1e-9)
    with pytest.raises(ValueError, match="no published TX/RX power"):
        get_device("dw3000").energy_per_exchange_j()


def test_unknown_device_lists_known_ones():
    with pytest.raises(UnknownDeviceError, match="known devices: 3db, dw1000"):
        get_device("dw9999")


def test_invalid_profile_names_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("id: bad\nname: x\n")
    with pytest.raises(ConfigError, match="bad.yaml"):
        load_device_file(bad)


def test_a_new_device_is_one_yaml_file(tmp_path, monkeypatch):
    """Copy the configs, add a profile, simulate with it: no code edits."""
    from uwbml.devices import registry
    from uwbml.sim.links import LinkBatch
    from uwbml.sim.simulator import simulate_links

    cfg = tmp_path / "configs"
    shutil.copytree(config_dir(), cfg)
    text = (cfg / "devices" / "dw1000.yaml").read_text().replace("id: dw1000", "id: mychip")
    text = text.replace("centre_freq_hz: 6489.6e6", "centre_freq_hz: 7987.2e6")
    (cfg / "devices" / "mychip.yaml").write_text(text)
    monkeypatch.setenv("UWBML_CONFIG_DIR", str(cfg))
    registry._all_profiles.cache_clear()
    try:
        assert "mychip" in list_devices()
        links = LinkBatch.from_positions([[0, 0, 1.0]] * 5, [[float(d), 0, 1.0] for d in range(1, 6)], condition="los")
        t = simulate_links(links, "mychip", 0).table
        assert set(t.column("device").to_pylist()) == {"mychip"}
        err = np.asarray(t.column("measured_distance_m")) - np.asarray(t.column("true_distance_m"))
        assert np.all(np.abs(err) < 0.5)
    finally:
        registry._all_profiles.cache_clear()
