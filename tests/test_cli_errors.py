"""The command line never ends in a traceback (issue 16): one line and a non-zero exit."""

from __future__ import annotations

import pytest

from uwbml import cli


def test_an_unexpected_failure_is_one_line_and_debug_shows_the_traceback(monkeypatch, capsys):
    def boom(args):
        raise KeyError("cir_re")

    monkeypatch.setattr(cli, "_cmd_devices", boom)
    assert cli.main(["devices"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("uwbml devices: error: KeyError: 'cir_re'") and "--debug" in err and "\n" not in err
    with pytest.raises(KeyError):
        cli.main(["--debug", "devices"])


def test_ctrl_c_is_a_clear_exit_130(monkeypatch, capsys):
    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_cmd_devices", interrupted)
    assert cli.main(["devices"]) == 130
    assert "interrupted" in capsys.readouterr().err


def test_evaluate_quick_with_a_typo_in_its_pipelines_is_an_error(tmp_path, capsys):
    import yaml

    from uwbml.paths import config_dir

    raw = yaml.safe_load((config_dir() / "experiments" / "cross_platform.yaml").read_text())
    raw["quick"]["pipelines"] = ["agnostic_gbt_featurs"]  # typo
    cfg = tmp_path / "cp.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    assert cli.main(["evaluate", str(cfg), "--out", str(tmp_path / "o"), "--quick"]) == 2
    err = capsys.readouterr().err
    assert "unknown pipeline(s) ['agnostic_gbt_featurs']" in err
    assert not (tmp_path / "o" / "report.json").exists()


# ---- every path the issue found ending in a traceback: one line, exit code, nothing left behind ----
SCENE = """
name: probe
seed: 1
mode: cir
devices: [dw1000]
scene:
  name: s
  anchors:
    - {{id: A0, position_m: [0.0, 0.0, 3.0]}}
    - {{id: A1, position_m: {a1}}}
  walls:
    - {{name: w, start_m: [0.0, 1.5], end_m: [9.0, 1.5], z_m: [0.0, 3.2], material: {material}, thickness_m: 0.1}}
  tags: {{kind: points, positions_m: [[1.0, 1.0, 1.0], {tag}]}}
"""


def _scene(tmp_path, a1="[9.0, 0.0, 2.7]", material="drywall", tag="[2.0, 2.0, 1.0]"):
    p = tmp_path / f"scene-{len(list(tmp_path.glob('scene-*.yaml')))}.yaml"
    p.write_text(SCENE.format(a1=a1, material=material, tag=tag))
    return str(p)


def _frame_file(tmp_path, sessions=2):
    import pandas as pd

    from uwbml.io import write_parquet
    from uwbml.io.testing import make_frame

    parts = []
    for s in range(sessions):
        f = make_frame(40, devices=("dw1000",), cir=False, rng=s)
        f["session"] = f"s{s}"
        parts.append(f)
    path = tmp_path / "nocir.parquet"
    write_parquet(pd.concat(parts, ignore_index=True), path)
    return str(path)


def _model_with_list_estimators(tmp_path):
    import hashlib
    import json

    from uwbml.models.predictor import METADATA_NAME, METADATA_SHA_NAME, SCHEMA_VERSION

    d = tmp_path / "model"
    d.mkdir()
    meta = {"schema_version": SCHEMA_VERSION, "representation": {"name": "diagnostic_features", "state": {}},
            "estimators": [{"name": "gbt", "files": {}}]}
    (d / METADATA_NAME).write_text(json.dumps(meta))
    digest = hashlib.sha256((d / METADATA_NAME).read_bytes()).hexdigest()
    (d / METADATA_SHA_NAME).write_text(f"{digest}  {METADATA_NAME}\n")  # consistent: only the shape is wrong
    return str(d)


def _probes(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "a_file").write_text("x")
    bias = tmp_path / "bias.yaml"
    bias.write_text("fit:\n  lamda: null\n")  # typo of lambda
    out = str(tmp_path / "out")
    return {
        "diagnose on a folder without a manifest": (
            ["diagnose", str(tmp_path / "empty"), "--out", out], 2, "manifest.json not found"),
        "label on a folder without a manifest": (
            ["label", str(tmp_path / "empty"), "--out", out], 2, "is not a uwbml shard dataset"),
        "a NaN anchor position in a simulate config": (
            ["simulate", _scene(tmp_path, a1="[.nan, 0.0, 2.7]"), "--out", out, "--quiet"], 2,
            "'anchors.1.position_m.0': Input should be a finite number"),
        "a tag at an anchor's position": (
            ["simulate", _scene(tmp_path, tag="[9.0, 0.0, 2.7]"), "--out", out, "--quiet"], 2,
            "is 0 m from anchor 'A1'"),
        "an unknown NLOS material": (
            ["simulate", _scene(tmp_path, material="unobtainium"), "--out", out, "--quiet"], 2,
            "'walls.0.material': unknown material 'unobtainium'"),
        "--out pointing at a file": (
            ["simulate", _scene(tmp_path), "--out", str(tmp_path / "a_file"), "--quiet"], 2, "is a file"),
        "import csv without a source": (
            ["import", "csv", "--map", "configs/importers/example_csv_map.yaml", "--out", out], 2,
            "needs the CSV file"),
        "a typo'd key in a calibrate-bias config": (
            ["calibrate", "bias", _frame_file(tmp_path), "--out", out, "--config", str(bias)], 2,
            "unknown option(s) ['lamda']"),
        "train on data without CIR columns": (
            ["train", "dw1000-gbt", "--data", _frame_file(tmp_path), "--out", out, "--quiet"], 2,
            "reads CIRs, but the training data has no cir_re column"),
        "a list-valued estimators in metadata.json": (
            ["export", _model_with_list_estimators(tmp_path), "--onnx"], 2, "'estimators' must be a mapping"),
    }


PROBES = ["diagnose on a folder without a manifest", "label on a folder without a manifest",
          "a NaN anchor position in a simulate config", "a tag at an anchor's position", "an unknown NLOS material",
          "--out pointing at a file", "import csv without a source", "a typo'd key in a calibrate-bias config",
          "train on data without CIR columns", "a list-valued estimators in metadata.json"]


@pytest.mark.parametrize("probe", PROBES)
def test_former_traceback_paths_end_in_one_line(tmp_path, capsys, monkeypatch, probe):
    from pathlib import Path

    monkeypatch.chdir(Path(__file__).resolve().parents[1])  # configs/ relative paths
    argv, code, fragment = _probes(tmp_path)[probe]
    assert cli.main(argv) == code
    err = capsys.readouterr().err
    assert fragment in err, err
    assert "Traceback" not in err and err.count("\n") == 1  # one line
    assert not (tmp_path / "out").exists()  # a failed run leaves nothing that blocks the rerun


@pytest.mark.parametrize("argv, fragment", [
    (["simulate", "office_4anchor", "--out", "x", "--seed", "-1"], "a seed must be >= 0, got -1"),
    (["simulate", "office_4anchor", "--out", "x", "--seed", "abc"], "expected a non-negative integer"),
    (["export", "model", "--onnx", "--rows", "0"], "--rows: must be >= 1, got 0"),
    (["export", "model", "--onnx", "--rows", "-3"], "--rows: must be >= 1, got -3"),
])
def test_bad_numbers_on_the_command_line_are_usage_errors(capsys, argv, fragment):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    assert fragment in capsys.readouterr().err


def test_a_negative_seed_in_a_config_file_is_refused(tmp_path, capsys):
    from pathlib import Path

    path = _scene(tmp_path)
    Path(path).write_text(Path(path).read_text().replace("seed: 1", "seed: -1"))
    assert cli.main(["simulate", path, "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "'seed': Input should be greater than or equal to 0 (got -1)" in err
    assert not (tmp_path / "out").exists()


def test_a_killed_writer_leaves_no_temp_file_behind(tmp_path):
    import subprocess
    import sys

    from uwbml.io import ShardWriter

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".part-00001.parquet.tmp-{int(dead.stdout)}"  # a writer SIGKILLed mid-shard
    stale.write_bytes(b"half a shard")
    import os

    live = tmp_path / f".part-00002.parquet.tmp-{os.getpid()}"  # a live writer's file is kept
    live.write_bytes(b"being written")
    w = ShardWriter(tmp_path, dataset_name="d", meta={})
    assert w.removed_temps == [stale.name]
    assert not stale.exists() and live.exists()


def test_ctrl_c_during_simulate_resumes_to_the_same_bytes(tmp_path):
    """SIGINT while shards are written: exit 130, one line, no temp file; the rerun finishes the
    dataset with the same shard hashes as an uninterrupted run."""
    import json
    import signal
    import subprocess
    import sys
    import time

    cfg = tmp_path / "sim.yaml"
    cfg.write_text("name: ctrlc\nseed: 3\nmode: cir\ndevices: [dw1000]\nscene: office_4anchor\n"
                   "shard_rows: 1000\nstore_cir: false\n")  # 11,988 links in 12 shards
    cmd = [sys.executable, "-m", "uwbml.cli", "simulate", str(cfg), "--quiet", "--out"]
    whole, part = tmp_path / "whole", tmp_path / "part"
    subprocess.run([*cmd, str(whole)], check=True, capture_output=True)
    n_shards = len(json.loads((whole / "manifest.json").read_text())["shards"])
    assert n_shards >= 4  # enough shards to interrupt between them
    proc = subprocess.Popen([*cmd, str(part)], stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline:
        m = part / "manifest.json"
        if m.exists() and json.loads(m.read_text() or "{}").get("shards"):
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    err = proc.communicate(timeout=120)[1]
    if proc.returncode == 0:
        pytest.skip("the run finished before the interrupt arrived")
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert not list(part.glob(".*.tmp-*"))
    done = len(json.loads((part / "manifest.json").read_text())["shards"])
    assert 1 <= done < n_shards
    subprocess.run([*cmd, str(part)], check=True, capture_output=True)
    shards = lambda d: [(s["file"], s["sha256"]) for s in json.loads((d / "manifest.json").read_text())["shards"]]  # noqa: E731
    assert shards(part) == shards(whole)
