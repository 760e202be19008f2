"""The Table 3.3 fit as a registered experiment (uwbml.experiments.calibrate_obstacles)."""

from __future__ import annotations

import json
import re
import shutil

import pytest

from uwbml.errors import ConfigError
from uwbml.experiments import load_config
from uwbml.experiments.calibrate_obstacles import Config
from uwbml.paths import package_config_dir


def test_stages_take_the_old_comma_list_or_names():
    assert Config(stages="los,human").stages == ("los", "human")
    assert Config(stages=["p3_cir,los", "human"]).stages == ("p3_cir", "los", "human")
    assert Config().dry_run  # configs/ are written only when asked
    with pytest.raises(ConfigError, match="stages"):
        load_config("calibrate_obstacles", {"stages": ["los", "glass"]})


def test_quick_los_stage_writes_only_the_config_folder_it_is_given(tmp_path, monkeypatch, capsys):
    """One quick stage (~10 s): --no-dry-run writes the fitted gains into $UWBML_CONFIG, nothing else."""
    from uwbml.experiments import cli_main

    cfg = tmp_path / "configs"
    shutil.copytree(package_config_dir(), cfg)
    monkeypatch.setenv("UWBML_CONFIG", str(cfg))
    before = (package_config_dir() / "devices" / "dw1000.yaml").read_text()
    assert cli_main("calibrate_obstacles", ["--out", str(tmp_path / "o"), "--quick", "--stages", "los", "--no-dry-run"]) == 0
    rep = json.loads((tmp_path / "o" / "report.json").read_text())
    assert [h["stage"] for h in rep["history"]] == ["los"] and rep["dry_run"] is False
    assert rep["written"] and all(p.startswith(str(cfg)) for p in rep["written"])
    gain = float(re.search(r"processing_gain_db:\s*([-0-9.]+)", (cfg / "devices" / "dw1000.yaml").read_text()).group(1))
    assert gain == pytest.approx(rep["stages"]["los"]["x"][0], abs=0.005)  # written with 2 decimals
    assert json.loads((cfg / "calibration" / "table33_fit.json").read_text())["stages"]["los"]["x"] == rep["stages"]["los"]["x"]
    assert (package_config_dir() / "devices" / "dw1000.yaml").read_text() == before
    assert (tmp_path / "o" / "report.md").read_text().startswith("# Table 3.3 fit")
    assert json.loads(capsys.readouterr().out)["history"][0]["stage"] == "los"
