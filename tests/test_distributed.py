"""Scale-out on dask (uwbml.distributed): a run on a LocalCluster of 2 worker *processes* gives
the serial run's bytes (simulate: manifest and every shard) and numbers (the cross-platform
grid, the P4 grid), a worker killed mid-run loses nothing, and bad settings are one clear error.

The cluster is started once for the module (processes=True: each worker is its own Python
process, as on a real cluster; the shared data and every unit travel pickled)."""

from __future__ import annotations

import hashlib
import json
import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest
import yaml

from uwbml.cli import main as cli_main
from uwbml.distributed import _call, _describe, _Failed, environment, executor, map_units
from uwbml.errors import ConfigError, UnknownDeviceError
from uwbml.extras import MissingExtraError
from uwbml.paths import config_dir
from uwbml.sim import simulator as sim_mod
from uwbml.sim.config import load_simulation_config
from uwbml.sim.simulator import run_simulation

#: the shard unit of the simulator as the workers import it (the test below patches the client's)
_REAL_SHARD = sim_mod._simulate_shard

SMALL_CAMPAIGN = {
    "name": "dask_small", "seed": 11, "mode": "cir", "devices": ["dw1000", "3db"], "repeats": 2,
    "store_cir": True, "shard_rows": 40,  # 4 anchors x 8 tags = 32 links, 20 per shard: 2 shards per device
    "scene": {
        "name": "small",
        "anchors": [{"id": "A0", "position_m": [0.0, 0.0, 3.0]}, {"id": "A1", "position_m": [9.0, 0.0, 2.7]},
                    {"id": "A2", "position_m": [9.0, 20.0, 3.0]}, {"id": "A3", "position_m": [0.0, 20.0, 2.7]}],
        "walls": [{"start_m": [0.0, 13.0], "end_m": [9.0, 13.0], "material": "drywall", "thickness_m": 0.125}],
        "tags": {"kind": "grid", "x_m": [1.0, 8.0], "y_m": [1.0, 19.0], "step_m": 6.0, "z_m": 1.0},
    },
    "effects": [{"name": "antenna_delay", "params": {"unit_seed": 3}}, {"name": "timestamp_quantisation"}],
}


@pytest.fixture(scope="module")
def client():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as c:
        c.wait_for_workers(2, timeout=120)
        yield c


@pytest.fixture(scope="module")
def campaign_yaml(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cfg") / "small.yaml"
    path.write_text(yaml.safe_dump(SMALL_CAMPAIGN))
    return path


def _digests(d: Path) -> dict[str, str]:
    """SHA-256 of the manifest and of every shard file of a dataset folder."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(d.iterdir()) if p.name == "manifest.json" or p.suffix == ".parquet"}


@pytest.fixture(scope="module")
def serial_dataset(tmp_path_factory, campaign_yaml) -> dict[str, str]:
    out = tmp_path_factory.mktemp("serial") / "ds"
    run_simulation(load_simulation_config(campaign_yaml), out, progress=False)
    return _digests(out)


# ---------------------------------------------------------------------------
# the executor
# ---------------------------------------------------------------------------
def test_map_units_keeps_plan_order_and_shares_data(client):
    units = list(range(-12, 0))
    assert map_units(abs, units) == map_units(abs, units, scheduler=client) == [abs(u) for u in units]
    # shared data, and a lazy generator of units (at most a window of them in flight)
    assert map_units(pow, (k for k in range(9)), shared=2, scheduler=client) == [2**k for k in range(9)]
    assert map_units(abs, [], scheduler=client) == []


def test_a_uwbml_error_in_a_unit_is_raised_at_once(client):
    from uwbml.devices import get_device

    with pytest.raises(UnknownDeviceError, match="dw9999"):
        map_units(get_device, ["dw1000", "dw9999"], scheduler=client)


def test_a_lost_unit_is_described_without_its_data():
    assert _describe((3, "dw1000", 0, np.zeros(10**6))) == "3, 'dw1000', 0, ndarray"


def test_a_worker_with_other_code_or_versions_is_refused():
    ok = environment()
    assert _call(abs, None, -3, ok) == 3
    bad = _call(abs, None, -3, {**ok, "numpy": "0.0.1", "uwbml_source": "0" * 64})
    assert isinstance(bad, _Failed) and isinstance(bad.exc, ConfigError)
    assert "numpy" in str(bad.exc) and "uwbml_source" in str(bad.exc) and "docs/scaling.md" in str(bad.exc)


@pytest.mark.parametrize("bad", ["nonsense", "local:0", "tcp//nohost"])
def test_bad_scheduler_is_one_config_error(bad):
    with pytest.raises(ConfigError, match="scheduler"), executor(bad):
        pass


def test_missing_dask_names_the_extra(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)  # as if not installed
    with pytest.raises(MissingExtraError, match=r"uwbml\[dask\]"), executor("local"):
        pass


# ---------------------------------------------------------------------------
# uwbml simulate
# ---------------------------------------------------------------------------
def test_simulate_on_the_cluster_gives_the_serial_bytes(client, campaign_yaml, serial_dataset, tmp_path, capsys):
    out = tmp_path / "ds"
    rc = cli_main(["simulate", str(campaign_yaml), "--out", str(out), "--quiet",
                   "--scheduler", client.scheduler.address])
    assert rc == 0
    assert json.loads(capsys.readouterr().out)["n_shards"] == len(serial_dataset) - 1 == 4  # + the manifest
    assert _digests(out) == serial_dataset
    # resuming on the cluster redoes only what is missing, to the same bytes
    (out / "part-00002.parquet").unlink()
    run_simulation(load_simulation_config(campaign_yaml), out, progress=False, scheduler=client)
    assert _digests(out) == serial_dataset


def test_simulate_with_a_bad_scheduler_leaves_nothing(campaign_yaml, tmp_path, capsys):
    out = tmp_path / "ds"
    assert cli_main(["simulate", str(campaign_yaml), "--out", str(out), "--quiet", "--scheduler", "nonsense"]) == 2
    assert "scheduler 'nonsense'" in capsys.readouterr().err
    assert not (out / "manifest.json").exists()


def test_a_worker_with_another_noise_backend_is_refused(campaign_yaml, tmp_path):
    from uwbml.io import ShardWriter
    from uwbml.rng import noise_backend

    other = "numpy" if noise_backend() == "torch" else "torch"
    writer = ShardWriter(tmp_path / "x", dataset_name="x", meta={}, n_shards=1)
    job = sim_mod._ShardJob(load_simulation_config(campaign_yaml), [], writer, other)
    with pytest.raises(ConfigError, match="noise backend"):
        _REAL_SHARD(job, (0, "dw1000", 0, None))


# ---------------------------------------------------------------------------
# the cross-platform and P4 grids
# ---------------------------------------------------------------------------
def _equal(a, b, path="") -> list[str]:
    """Paths where two reports differ (NaN equals NaN)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in _equal(a.get(k), b.get(k), f"{path}/{k}")]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in _equal(x, y, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return []
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def test_cross_platform_grid_on_the_cluster_gives_the_serial_report(client, tmp_path):
    pytest.importorskip("torch")
    from uwbml.evaluation.cross_platform import run_evaluation

    cfg = yaml.safe_load((config_dir("experiments") / "cross_platform.yaml").read_text())
    # the quick run on two devices, with an MLP and a tree pipeline (its NLOS classifier too), every grid
    names = ["agnostic_mlp_features", "agnostic_gbt_features"]
    cfg["quick"]["campaign"].update(devices=["dw1000", "3db"], locations_per_environment=3, links_per_location=6)
    cfg["quick"].update(pipelines=names, leave_one_environment_out={"pipelines": names[1:], "n_val": 2},
                        leave_one_device_out={"pipelines": names[1:]},
                        sim_to_real={"pipelines": names[1:], "training_sets": ["stock"], "n_val": 2})
    for p in cfg["pipelines"]:  # short training: the test is about equality, not accuracy
        p["quick_params"] = {"max_epochs": 8, "patience": 3} if p["model"] == "mlp" else {"max_iter": 20}
    cfg["cache_dir"] = str(tmp_path / "cache")  # one campaign for both runs
    path = tmp_path / "cp.yaml"
    path.write_text(yaml.safe_dump(cfg))
    serial = run_evaluation(path, tmp_path / "serial", quick=True, progress=False)
    spread = run_evaluation(path, tmp_path / "dask", quick=True, progress=False, scheduler=client)
    for rep in (serial, spread):
        rep.pop("runtime_s")
        rep["campaign"].pop("cached")
    assert len(serial["matrix"]) == 2 * 4 and serial["leave_one_device_out"] and serial["classifiers"]
    assert _equal(serial, spread) == []


def _small_p4_database():
    from uwbml.evaluation.p4_data import MeasurementDatabase

    rng = np.random.default_rng(5)
    n = 600
    nlos = np.arange(n) % 3 == 0
    return MeasurementDatabase(
        error_m=np.where(nlos, rng.normal(0.6, 0.3, n), rng.normal(0.0, 0.05, n)), nlos=nlos,
        condition=np.where(nlos, "concrete", "los"), features=rng.normal(size=(n, 6)) + 0.8 * nlos[:, None],
        feature_names=tuple(f"f{i}" for i in range(6)), group=np.array([f"g{i // 50}" for i in range(n)]),
        name="small")


def test_p4_grid_on_the_cluster_gives_the_serial_section(client):
    from uwbml.evaluation.p4 import run_p4

    kw = dict(ns=(5, 6), grid_spacing_m=3.0, seed=1, quick=True, progress=False)
    serial = run_p4(_small_p4_database(), **kw)
    spread = run_p4(_small_p4_database(), scheduler=client, **kw)
    serial.pop("runtime_s")
    spread.pop("runtime_s")
    assert {r["N"] for r in serial["rf"]} == {5, 6}
    assert _equal(serial, spread) == []


# last: the worker that replaces the killed one starts after the others (see environment())
def _dies_once(job, unit):
    """The shard unit, except that the first call of the run (on any worker) kills its worker."""
    flag = Path(job.writer.out_dir).parent / "killed"
    try:
        fd = os.open(flag, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return _REAL_SHARD(job, unit)
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    os.kill(os.getpid(), signal.SIGKILL)


def test_a_worker_killed_mid_run_loses_nothing(client, campaign_yaml, serial_dataset, tmp_path, monkeypatch):
    # the client submits _dies_once (workers import it from this module, where _REAL_SHARD is theirs)
    monkeypatch.setattr(sim_mod, "_simulate_shard", _dies_once)
    out = tmp_path / "ds"
    run_simulation(load_simulation_config(campaign_yaml), out, progress=False, scheduler=client)
    killed = int((tmp_path / "killed").read_text())
    assert killed != os.getpid()  # a worker process died, not this one
    assert _digests(out) == serial_dataset
    client.wait_for_workers(2, timeout=120)  # the nanny restarted it
