"""The faster CIR pipeline of issue 18 gives the tables of the code it replaced, bit for bit.

tests/_legacy_simulator.py holds the changed functions as they were (commit 53ca0ac); every
case below runs the same seeded batch through both and compares every column's bytes (CIRs,
diagnostics, truth columns), the schema and the skipped counts.  The random draws are the
same generators in the same order, and every floating-point operation is the same operation
on the same operands (in-place forms, reused intermediates, a complex table gathered instead
of a real one cast), so nothing short of identity is accepted.
"""

from __future__ import annotations

import _legacy_simulator as legacy
import numpy as np
import pyarrow as pa
import pytest

from uwbml.channel.link import ChannelConfig, GroundConfig, propagate
from uwbml.channel.sv import generate_sv, list_environments, load_environment, sv_rays
from uwbml.devices import get_device
from uwbml.devices.profile import PulseTemplate
from uwbml.diagnosis.cir_setup import CirSetup, _copy_nested
from uwbml.paths import config_dir
from uwbml.rng import as_generator
from uwbml.sim.config import SimulationConfig
from uwbml.sim.links import LinkBatch
from uwbml.sim.simulator import simulate_links

DEVICES = ("dw1000", "dw3000", "3db", "tdsr")
NLOS = ("los", "drywall", "concrete", "human", "metal", "wood", "glass", "ndp")


def _links(n: int, seed: int, conditions=("los",), distance_m=(1.0, 12.0)) -> LinkBatch:
    g = np.random.default_rng(seed)
    d = g.uniform(*distance_m, n)
    anchor = np.c_[np.zeros(n), np.zeros(n), g.uniform(0.5, 2.5, n)]
    tag = np.c_[d, g.uniform(-1, 1, n), g.uniform(0.5, 2.0, n)]
    links = LinkBatch.from_positions(anchor, tag, condition=g.choice(list(conditions), n))
    return links.with_(extra={"obstacle_thickness_m": g.uniform(0.05, 0.3, n)})


def _column_bytes(col: pa.ChunkedArray) -> list[bytes]:
    """The values of a column as bytes (bitwise: NaN and -0.0 compare as stored)."""
    col = col.combine_chunks()
    parts = [np.asarray(col.is_null()).tobytes()]
    if pa.types.is_map(col.type):
        parts += [np.diff(np.asarray(col.offsets)).tobytes(), "\0".join(col.keys.to_pylist()).encode(),
                  np.asarray(col.items).tobytes()]
    elif pa.types.is_list(col.type):
        parts += [np.asarray(col.value_lengths().fill_null(-1)).tobytes(), np.asarray(col.flatten()).tobytes()]
    elif pa.types.is_string(col.type):
        parts.append("\0".join(map(str, col.to_pylist())).encode())
    else:
        parts.append(np.asarray(col.fill_null(0) if col.null_count else col).tobytes())
    return parts


def assert_same_result(new, old) -> None:
    assert new.table.schema.equals(old.table.schema, check_metadata=True)
    assert new.skipped == old.skipped
    for name in old.table.column_names:
        assert _column_bytes(new.table[name]) == _column_bytes(old.table[name]), f"column {name} differs"


def _both(links, device, seed, cfg, **kw):
    new = simulate_links(links, device, seed, config=cfg, **kw)
    old = legacy.simulate_links(links, device, seed, config=cfg, **kw)
    return new, old


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize(
    ("case", "cfg_kw", "conditions", "sim_kw"),
    [
        ("los-cir", {"store_cir": True}, ("los",), {}),
        ("los-nocir", {"store_cir": False}, ("los",), {}),
        ("nlos-office", {"store_cir": True, "channel": ChannelConfig(environment="office_nlos")}, NLOS, {}),
        ("nlos-repeats", {"store_cir": False}, NLOS, {"repeats": 3}),
    ],
)
def test_devices_and_conditions_match_the_old_pipeline(device, case, cfg_kw, conditions, sim_kw):
    cfg = SimulationConfig(devices=(device,), **cfg_kw)
    new, old = _both(_links(500, 11, conditions), device, 123, cfg, **sim_kw)
    assert_same_result(new, old)


@pytest.mark.parametrize("n_threads", [1, 2])
def test_threads_fresh_channels_effects_and_far_links_match(n_threads):
    effects = ({"name": "rsl_bias", "params": {}}, {"name": "constant_offset", "params": {"offset_m": 0.1}})
    for cfg, kw, links in [
        (SimulationConfig(store_cir=True, fresh_channel_per_repeat=True), {"repeats": 2}, _links(400, 3, NLOS)),
        (SimulationConfig(store_cir=False, effects=effects), {}, _links(400, 4, NLOS)),
        # links far enough to be lost (skipped counts) in the industrial tapped-delay-line model
        (SimulationConfig(store_cir=True, channel=ChannelConfig(environment="industrial_nlos")), {},
         _links(400, 5, NLOS, distance_m=(0.3, 40.0))),
    ]:
        new, old = _both(links, "dw1000", 9, cfg, n_threads=n_threads, **kw)
        assert_same_result(new, old)


@pytest.mark.parametrize("environment", [e for e in list_environments() if e != "outdoor_nlos_farm"])
def test_every_environment_matches(environment):
    # the legacy code has a smooth ground only: an environment's fitted roughness is set to 0 here
    # (tests/test_channel.py checks what the roughness changes)
    cfg = SimulationConfig(store_cir=True, channel=ChannelConfig(environment=environment,
                                                                 ground=GroundConfig(roughness_m=0.0)))
    new, old = _both(_links(300, 14, ("los", "human", "concrete")), "dw1000", 15, cfg)
    assert_same_result(new, old)


def test_channel_kernels_match_on_every_sv_model():
    # the farm model has no link environment: reached through sv_rays / generate_sv directly
    for env in list_environments():
        p = load_environment(env)
        for drop_first in (False, True):
            a, b = sv_rays(p, 300, as_generator(5), drop_first=drop_first), legacy.sv_rays(p, 300, as_generator(5), drop_first=drop_first)
            for x, y in zip(a, b, strict=True):
                assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), env
        mp = generate_sv(p, 200, 6)
        assert mp.amplitude.shape == mp.phase_rad.shape
    links = _links(300, 13, NLOS)
    for env in ("office_los", "office_nlos", "industrial_nlos", "residential_nlos"):
        cfg = ChannelConfig(environment=env)
        kw = dict(config=cfg, horizontal_distance_m=links.horizontal_distance_m, height_a_m=links.anchor_height_m,
                  height_b_m=links.tag_height_m, thickness_m=links.extra["obstacle_thickness_m"], ray_floor_gain=1e-9)
        a = propagate(links.true_distance_m, links.condition, 6.5e9, 9, **kw)
        b = legacy.propagate(links.true_distance_m, links.condition, 6.5e9, 9, **kw)
        for f in ("row", "delay_s", "gain", "kind", "distance_m", "tof_s", "direct_excess_delay_s",
                  "direct_attenuation_db", "direct_present"):
            x, y = getattr(a, f), getattr(b, f)
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), (env, f)


_T = np.linspace(-2, 2, 21)


@pytest.mark.parametrize(
    ("device", "overrides"),
    [
        ("dw1000", {"toa.interpolation": "log"}),
        ("3db", {"toa.interpolation": "log"}),
        ("dw1000", {"pulse_template": PulseTemplate(step_ns=0.2, re=tuple(np.exp(-_T**2)), im=tuple(0.2 * _T * np.exp(-_T**2)))}),
        ("dw1000", {"pulse_template": PulseTemplate(step_ns=0.2, re=tuple(np.exp(-_T**2) * (1 - 0.1 * _T**2)))}),
        ("dw1000", {"toa.first_path_per_frame": True}),
        ("3db", {"toa.first_path_per_frame": True}),
        ("dw1000", {"link.cir_dynamic_range_db": None}),
        ("dw1000", {"toa.peak_alignment": 0.5}),
    ],
    ids=lambda v: v if isinstance(v, str) else "-".join(v),
)
def test_device_variants_match(device, overrides):
    dev = get_device(device)
    for key, value in overrides.items():
        dev = _copy_nested(dev, key.split("."), value)
    new, old = _both(_links(300, 16, NLOS), dev, 17, SimulationConfig(devices=(device,), store_cir=True), repeats=2)
    assert_same_result(new, old)


def test_fitted_accumulator_setup_matches():
    """configs/fitted/kolakowski2018_channel.yaml: accumulator, diffuse tail, quantile tables, peak alignment."""
    import yaml

    raw = yaml.safe_load((config_dir("fitted") / "kolakowski2018_channel.yaml").read_text())
    setup = CirSetup().with_overrides(raw["overrides"], frame_device="dw1000")
    cfg = SimulationConfig(devices=("dw1000",), store_cir=True, channel=setup.channel)
    quantised = _copy_nested(_copy_nested(setup.device, ["accumulator", "quantise"], True), ["toa", "first_path_per_frame"], True)
    for dev, repeats in ((setup.device, 1), (setup.device, 3), (quantised, 3)):
        new, old = _both(_links(400, 12, ("los", "metal", "ndp")), dev, 7, cfg, materials=setup.materials, repeats=repeats)
        assert_same_result(new, old)
