"""Closed-loop experiment scripts run in quick mode (they must not rot)."""

from __future__ import annotations

import json
import runpy
import sys
from pathlib import Path

import pytest

from uwbml.paths import data_root, repo_root


def test_closed_loop_hanyang_quick(tmp_path, monkeypatch):
    root = data_root(required=False)
    if root is None or not (root / "hanyang2025").is_dir():
        pytest.skip("Hanyang 2025 data not under the data root (set UWBML_DATA)")
    monkeypatch.setattr(sys, "argv", ["closed_loop_hanyang.py", "--out", str(tmp_path / "o"), "--quick"])
    with pytest.raises(SystemExit) as ex:
        runpy.run_path(str(repo_root() / "experiments" / "closed_loop_hanyang.py"), run_name="__main__")
    assert ex.value.code == 0
    rep = json.loads(Path(tmp_path / "o" / "report.json").read_text())
    assert set(rep) >= {"n_rows", "target", "baseline", "steps", "final", "remaining_structure"}
    # the loop must reduce the out-of-sample error of the geometry-only model
    assert rep["steps"] and rep["final"]["rmse_m"] < 0.5 * rep["baseline"]["rmse_m"]


def test_closed_loop_kolakowski_quick(tmp_path, monkeypatch):
    root = data_root(required=False)
    if root is None or not (root / "kolakowski2018").is_dir():
        pytest.skip("Kolakowski 2018 data not under the data root (set UWBML_DATA)")
    monkeypatch.setattr(sys, "argv", ["closed_loop_kolakowski.py", "--out", str(tmp_path / "o"), "--quick"])
    with pytest.raises(SystemExit) as ex:
        runpy.run_path(str(repo_root() / "experiments" / "closed_loop_kolakowski.py"), run_name="__main__")
    assert ex.value.code == 0
    rep = json.loads(Path(tmp_path / "o" / "report.json").read_text())
    assert rep["n_rows"] > 3000 and rep["steps"]
    assert rep["final"]["rmse_m"] < rep["baseline"]["rmse_m"]
