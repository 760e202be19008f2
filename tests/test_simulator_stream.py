"""Simulated shards written in the background are the files a synchronous writer makes."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from uwbml.errors import InvalidValueError
from uwbml.io import ShardWriter, read_dataset, read_manifest
from uwbml.io.parquet import BackgroundShardWriter
from uwbml.rng import as_generator, child_seed
from uwbml.sim.config import SimulationConfig
from uwbml.sim.links import LinkBatch
from uwbml.sim.simulator import simulate_links


def _shard_tables(n_shards: int, rows: int):
    cfg = SimulationConfig(store_cir=True, devices=("dw1000",))
    for k in range(n_shards):
        seed = child_seed(5, "dw1000", k)
        rng = as_generator(seed)
        d = rng.uniform(1.0, 10.0, rows)
        links = LinkBatch.from_positions(np.tile([0.0, 0.0, 1.0], (rows, 1)), np.c_[d, np.zeros(rows), np.ones(rows)])
        res = simulate_links(links, "dw1000", rng, config=cfg, n_threads=1)
        yield k, res, [int(x) for x in seed.entropy]


def _files(directory) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(directory.iterdir()) if not p.name.startswith(".")}


@pytest.mark.parametrize("threads", [1, 3])
def test_background_writer_makes_the_synchronous_files(tmp_path, threads):
    tables = list(_shard_tables(4, 60))
    sync = ShardWriter(tmp_path / "sync", dataset_name="s", meta={"k": 1}, n_shards=4)
    for k, res, seed in tables:
        sync.write_shard(k, res.table, seed=seed, skipped=res.skipped)
    bg_writer = ShardWriter(tmp_path / "bg", dataset_name="s", meta={"k": 1}, n_shards=4)
    with BackgroundShardWriter(bg_writer, threads=threads, max_pending=2) as bg:
        for k, res, seed in tables:
            bg.submit(k, res.table, seed=seed, skipped=res.skipped)
    assert _files(tmp_path / "bg") == _files(tmp_path / "sync")  # shards and manifest, byte for byte
    assert read_manifest(tmp_path / "bg")["n_rows"] == 240
    assert len(read_dataset(tmp_path / "bg")) == 240


def test_background_writer_reports_a_failed_shard_and_refuses_after_close(tmp_path):
    (k, res, seed), = _shard_tables(1, 20)
    writer = ShardWriter(tmp_path / "d", dataset_name="s", meta={}, n_shards=1)
    bg = BackgroundShardWriter(writer)
    bg.submit(5, res.table, seed=seed)  # out of range for n_shards=1: fails on the writer thread
    with pytest.raises(InvalidValueError, match="out of range for n_shards=1"):
        bg.close()
    with pytest.raises(InvalidValueError, match="after close"):
        bg.submit(0, res.table)
    with pytest.raises(InvalidValueError, match="threads must be an int >= 1"):
        BackgroundShardWriter(writer, threads=0)
    with pytest.raises(InvalidValueError, match="max_pending must be an int >= 1"):
        BackgroundShardWriter(writer, max_pending=0)
