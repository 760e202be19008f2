"""Closed-loop experiment scripts run in quick mode (they must not rot)."""

from __future__ import annotations

import json
import runpy
import sys
from pathlib import Path

import pytest
from conftest import require_data

from uwbml.paths import repo_root


@pytest.mark.parametrize(
    ("script", "dataset", "min_gain", "min_rows"),
    [
        # Hanyang static: the loop must at least halve the geometry-only RMSE (measured: 0.255 -> 0.051 m)
        ("closed_loop_hanyang.py", "hanyang2025", 0.5, 1000),
        # Kolakowski: at least a quarter off the geometry-only RMSE (measured: 0.864 -> 0.452 m, 0.52x;
        # the quick run is seeded, 0.75 leaves room for platform-level numeric differences only)
        ("closed_loop_kolakowski.py", "kolakowski2018", 0.75, 3000),
    ],
)
def test_closed_loop_script_quick(tmp_path, monkeypatch, script, dataset, min_gain, min_rows):
    require_data(dataset, what=f"{dataset} data")
    cfg = tmp_path / "fitted" / f"{dataset}.yaml"
    monkeypatch.setattr(sys, "argv", [script, "--out", str(tmp_path / "o"), "--quick", "--write-config", str(cfg)])
    with pytest.raises(SystemExit) as ex:
        runpy.run_path(str(repo_root() / "experiments" / script), run_name="__main__")
    assert ex.value.code == 0
    rep = json.loads(Path(tmp_path / "o" / "report.json").read_text())
    assert set(rep) >= {"n_rows", "target", "baseline", "steps", "final", "remaining_structure"}
    assert rep["n_rows"] > min_rows
    assert rep["steps"] and rep["final"]["rmse_m"] < min_gain * rep["baseline"]["rmse_m"], (
        rep["final"]["rmse_m"], rep["baseline"]["rmse_m"])
    # the found effects as a runnable model: registered effects, reloaded and re-predicting
    from uwbml.diagnosis.model import load_range_model

    model = load_range_model(cfg)
    assert [e["name"] for e in model.effects] == [s["model_effect"]["name"] for s in rep["steps"]]
    assert (tmp_path / "o" / "model.yaml").exists() and (tmp_path / "o" / "simulator_model.yaml").exists()
    # the loop from the simulator itself: measured minus the mean simulated range per geometry
    sim = rep["simulator_loop"]
    assert sim["steps"] and sim["final"]["rmse_m"] < sim["baseline"]["rmse_m"]
    if dataset == "kolakowski2018":
        cir = rep["cir_level"]
        assert cir["after"]["condition_distance"] <= cir["before"]["condition_distance"]
        assert (tmp_path / "fitted" / "kolakowski2018_channel.yaml").exists()
        assert sim["setup"] == "CIR-level fitted setup"
    # the markdown tables of docs/closed_loop_results.md (experiments/closed_loop_tables.py)
    from uwbml.experiments.closed_loop_common import markdown_tables

    md = markdown_tables([tmp_path / "o"])
    assert md.startswith(f"### {rep['dataset']} ({rep['n_rows']} ranges") and "**From geometry only**" in md
    assert md.count("\n| ") >= 1 + len(rep["steps"]) and ("**CIR level**" in md) == (dataset == "kolakowski2018")
