"""Experiments as registered runs (issue 17): ``uwbml run --list`` / ``uwbml run NAME``."""

from __future__ import annotations

import inspect
import json

import pytest
from pydantic import BaseModel

from uwbml.cli import main
from uwbml.experiments import EXPERIMENTS, describe, load_config


@pytest.mark.parametrize("name", sorted(EXPERIMENTS))
def test_every_experiment_has_a_config_and_a_run(name):
    import importlib

    mod = importlib.import_module(EXPERIMENTS[name])
    assert issubclass(mod.Config, BaseModel) and mod.Config.model_config.get("extra") == "forbid"
    assert list(inspect.signature(mod.run).parameters)[:3] == ["cfg", "out", "quick"]
    assert load_config(name) == mod.Config()  # every setting has a default


def test_list_names_every_experiment(capsys):
    assert main(["run", "--list"]) == 0
    out = capsys.readouterr().out
    assert all(e["name"] in out and e["description"] for e in describe())


def test_run_writes_the_report_with_its_config(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("seed: 2\nepisodes: 1\nslots_per_episode: 30\n")
    assert main(["run", "tdoa_table6", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 0
    rep = json.loads((tmp_path / "o" / "report.json").read_text())
    assert rep["config"] == {"seed": 2, "episodes": 1, "slots_per_episode": 30} and rep["quick"] is False
    assert rep["episodes"] == 1 and len(rep["p6_table6"]) == 2 * 3 * 4
    assert (tmp_path / "o" / "report.md").read_text().startswith("# P6 Table 6")


@pytest.mark.parametrize("argv, message", [
    (["run", "nope", "--out", "x"], "unknown experiment 'nope'"),
    (["run", "tdoa_table6"], "--out DIR is required"),
    (["run"], "name an experiment"),
])
def test_bad_runs_are_one_line_errors(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_unknown_config_key_is_named(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("sed: 1\n")
    assert main(["run", "tdoa_table6", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
    assert "'sed': unknown key" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_script_flags_come_from_the_config_fields(tmp_path, capsys):
    from uwbml.experiments import cli_main

    cfg = tmp_path / "c.yaml"
    cfg.write_text("seed: 5\nepisodes: 1\n")
    # the flag overrides the file; the file's other settings stay
    assert cli_main("tdoa_table6", ["--out", str(tmp_path / "o"), "--config", str(cfg), "--seed", "3",
                                    "--slots-per-episode", "20"]) == 0
    rep = json.loads((tmp_path / "o" / "report.json").read_text())
    assert rep["config"] == {"seed": 3, "episodes": 1, "slots_per_episode": 20}
    with pytest.raises(SystemExit):
        cli_main("closed_loop_hanyang", ["--help"])
    helptext = capsys.readouterr().out
    assert "--write-config" in helptext and "--no-cir" in helptext and "--data-root" in helptext
