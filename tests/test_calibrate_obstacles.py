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


def test_held_out_fit_is_guarded_and_starts_neutral(tmp_path, monkeypatch):
    # issue 19: a held-out fit must not start from values fitted to what it holds out, and never
    # writes configs/; its neutral start carries nothing of Table 3.3
    import uwbml.experiments.calibrate_obstacles as co

    with pytest.raises(ConfigError, match="must start from neutral"):
        co.run(Config(fit_devices=["dw1000"], stages=["los"]), tmp_path)
    with pytest.raises(ConfigError, match="never writes configs"):
        co.run(Config(fit_devices="dw1000", start="neutral", dry_run=False, stages=["los"]), tmp_path)
    with pytest.raises(ConfigError, match="must start from neutral"):
        co.run(Config(p3_fit_devices=["dw3000", "3db"], stages=["los"]), tmp_path)
    fit = co.Fit(True, ("dw1000",), "neutral")
    assert fit.devices["3db"].toa.noise_threshold_multiple == co.PRIOR_NTM
    gain = co.NEUTRAL_START["devices"]["link.processing_gain_db"]
    assert all(fit.devices[d].link.processing_gain_db == gain for d in ("dw1000", "3db"))
    assert fit.materials["concrete"].excess_delay_m.mean == co.NEUTRAL_START["concrete"]["excess_delay_m.mean"]
    assert fit.materials["human"].diffraction.excess_delay_m.mean == co.NEUTRAL_START["human"]["diffraction.excess_delay_m.mean"]
    # the human stage fits the DW1000's gain but not the held-out 3db's threshold (no simulation here:
    # the optimiser is replaced by one that records the parameter vector it is given)
    seen = {}

    def fake_minimize(f, x0, **kw):
        seen["n"] = len(x0)
        return type("R", (), {"x": list(x0), "fun": 0.0})()

    monkeypatch.setattr(co, "minimize", fake_minimize)
    monkeypatch.setattr(fit, "stats", lambda *a, **k: {})
    keys, steps = co.MATERIAL_STAGES["human"]
    fit.stage_material("human", keys, steps)
    fitted = fit.record["stages"]["human"]["keys"]
    assert "dev:3db:toa.noise_threshold_multiple" not in fitted and "dev:dw1000:link.processing_gain_db" in fitted
    assert seen["n"] == len(keys) - 1
