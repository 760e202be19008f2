"""diagnose: the closed loop on synthetic frames with an undeclared injected effect.

Frames: 4 anchors, 5 sessions x 40 tag positions x 4 anchors = 800 rows,
Gaussian noise sigma = 2 cm, fixed seeds.  The diagnosis is not told which
effect was injected; it must name it (or its covariate) in the first step and
bring the out-of-sample RMSE to within 1.2x the noise (library effects).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from uwbml.cli import main
from uwbml.diagnosis import diagnose, write_diagnosis_report

NOISE = 0.02
ANCHORS = {"A0": (0.0, 0.0, 2.0), "A1": (12.0, 0.0, 1.5), "A2": (12.0, 12.0, 2.5), "A3": (0.0, 12.0, 1.8)}
KEYS = {"n_rows", "target", "baseline", "steps", "final", "remaining_structure", "excluded_rows", "model_effects"}
STEP_KEYS = {"effect", "mechanism", "scope", "covariates", "params", "explained", "alternatives", "rmse_m", "mae_m",
             "p95_abs_m"}


def frame(seed: int = 0, n_sessions: int = 5, n_tags: int = 40, anchors=ANCHORS) -> pd.DataFrame:
    g = np.random.default_rng(seed)
    rows = []
    for s in range(n_sessions):
        for k in range(n_tags):
            tx, ty, tz = g.uniform(2, 10), g.uniform(2, 10), g.uniform(0.5, 1.5)
            t = k * 5.0 + g.uniform(0, 1)
            for a, (ax, ay, az) in anchors.items():
                rows.append(
                    dict(session=f"s{s}", time_s=1000.0 * s + t, anchor_id=a, tag_id=f"T{k % 3}",
                         device="dw1000", condition="los", anchor_x_m=ax, anchor_y_m=ay, anchor_z_m=az,
                         tag_x_m=tx, tag_y_m=ty, tag_z_m=tz, rx_power_dbm=g.uniform(-100, -70),
                         humidity_pct=g.uniform(20, 80))
                )
    df = pd.DataFrame(rows)
    d = np.sqrt((df.tag_x_m - df.anchor_x_m) ** 2 + (df.tag_y_m - df.anchor_y_m) ** 2 + (df.tag_z_m - df.anchor_z_m) ** 2)
    df["true_distance_m"] = d
    df["measured_distance_m"] = d + g.normal(0, NOISE, len(df))
    return df


def inject(df: pd.DataFrame, offset) -> pd.DataFrame:
    df = df.copy()
    df["measured_distance_m"] = df["measured_distance_m"] + np.asarray(offset, float)
    return df


def check_library(rep: dict, mechanism: str, scope: str | None = None) -> dict:
    assert KEYS <= set(rep)
    first = rep["steps"][0]
    assert STEP_KEYS <= set(first)
    assert first["explained"] == "library", first
    assert first["mechanism"] == mechanism, first
    if scope is not None:
        assert first["scope"] == scope, first
    assert rep["final"]["rmse_m"] <= 1.2 * NOISE < rep["baseline"]["rmse_m"]
    json.dumps({k: v for k, v in rep.items() if not k.startswith("_")})
    return first


def test_per_anchor_offset():
    df = frame(0)
    inj = {"A0": 0.10, "A1": -0.05, "A2": 0.20, "A3": 0.0}
    rep = diagnose(inject(df, df.anchor_id.map(inj)))
    first = check_library(rep, "offset", "anchor_id")
    assert first["covariates"] == ["anchor_id"]
    me = rep["model_effects"][0]
    assert me["name"] == "scoped_bias" and me["params"]["scope"] == "anchor_id"
    # 200 rows per anchor at 2 cm noise: the offset is known to 1.4 mm; 1 cm is 7 standard errors
    assert me["params"]["coefficients"]["A2"][0] == pytest.approx(0.2, abs=0.01)


def test_level_dependent_bias():
    df = frame(1)
    bias = 0.25 * np.clip((df.rx_power_dbm.to_numpy() + 85.0) / 15.0, 0, 1) ** 2
    rep = diagnose(inject(df, bias))
    check_library(rep, "level", "global")


def test_linear_time_drift():
    df = frame(2)
    rep = diagnose(inject(df, 0.05 + 0.001 * (df.time_s.to_numpy() % 1000.0)))
    first = check_library(rep, "drift")
    assert first["covariates"][0] in ("time_s", "time_in_session_s")


def test_mislocated_anchor():
    true = dict(ANCHORS, A2=(12.3, 11.6, 2.5))
    df = frame(3)
    ta = np.array([true[a] for a in df.anchor_id])
    d_true = np.sqrt((df.tag_x_m - ta[:, 0]) ** 2 + (df.tag_y_m - ta[:, 1]) ** 2 + (df.tag_z_m - ta[:, 2]) ** 2)
    rep = diagnose(inject(df, d_true - df.true_distance_m))
    check_library(rep, "anchor_position", "anchor_id")


def test_ground_two_ray_height_dependence():
    """Two-ray ground reflection (gamma = -0.9): a function of both heights and the distance
    jointly, so no single covariate explains it; sessions are anchor heights, so every CV
    fold predicts a height it never saw.  Noise 1 cm here (the effect's spread is 2.4 cm)."""
    from uwbml.devices import get_device
    from uwbml.sim.effects import GroundTwoRay
    from uwbml.sim.links import LinkBatch

    g = np.random.default_rng(5)
    n = 200
    parts = []
    for h in (0.3, 0.5, 0.8, 1.2, 1.6, 2.0):
        parts.append(pd.DataFrame(dict(
            session=f"h{h}", time_s=np.arange(n, dtype=float), anchor_id="A0", tag_id="T0", device="dw1000",
            condition="los", anchor_x_m=0.0, anchor_y_m=0.0, anchor_z_m=h, tag_x_m=g.uniform(1, 30, n),
            tag_y_m=0.0, tag_z_m=g.uniform(0.2, 2.0, n))))
    df = pd.concat(parts, ignore_index=True)
    a = df[["anchor_x_m", "anchor_y_m", "anchor_z_m"]].to_numpy()
    t = df[["tag_x_m", "tag_y_m", "tag_z_m"]].to_numpy()
    df["rx_power_dbm"] = -60.0 - 20 * np.log10(df.tag_x_m) + g.normal(0, 1, len(df))
    df["true_distance_m"] = np.linalg.norm(t - a, axis=1)
    off = GroundTwoRay(reflection_coefficient=-0.9).apply(LinkBatch.from_positions(a, t), get_device("dw1000")).offset_m
    noise = 0.01
    df["measured_distance_m"] = df.true_distance_m + off + g.normal(0, noise, len(df))
    rep = diagnose(df)
    first = rep["steps"][0]
    assert first["mechanism"] == "two_ray" and first["explained"] == "library", first
    assert first["params"]["reflection_coefficient"] == pytest.approx(-0.9, abs=0.25)
    assert rep["final"]["rmse_m"] <= 1.2 * noise < rep["baseline"]["rmse_m"]
    assert rep["model_effects"][0]["name"] == "ground_two_ray"


def test_effect_outside_library_flagged_unexplained():
    df = frame(4)
    rep = diagnose(inject(df, 0.15 * np.sin(df.humidity_pct.to_numpy() / 4.0)))
    first = rep["steps"][0]
    # the humidity is a column the simulator cannot produce: a curve of it reproduces the data
    # but names no mechanism
    assert first["explained"] == "unexplained" and first["covariates"] == ["humidity_pct"]
    me = rep["model_effects"][0]
    assert me["name"] == "scoped_bias" and me["params"]["mechanism"] == "smooth"
    assert me["params"]["covariate"] == "humidity_pct"
    assert rep["final"]["rmse_m"] <= 1.3 * NOISE < rep["baseline"]["rmse_m"]


def test_rows_without_truth_excluded_and_counted():
    df = inject(frame(0), frame(0).anchor_id.map({"A0": 0.1, "A1": 0.0, "A2": -0.1, "A3": 0.05}))
    df = df.astype({"tag_x_m": float})
    bad = df.index[:7]
    df.loc[bad, ["true_distance_m", "tag_x_m", "tag_y_m", "tag_z_m"]] = np.nan
    rep = diagnose(df, max_steps=1)
    assert rep["n_rows"] == len(df) - 7
    assert rep["excluded_rows"]["count"] == 7
    assert list(rep["excluded_rows"]["reasons"].values()) == [7]


def test_constant_covariates_raise():
    n = 50
    df = pd.DataFrame({"anchor_id": ["A0"] * n, "tag_id": ["T0"] * n, "session": ["s0"] * n,
                       "true_distance_m": [5.0] * n, "measured_distance_m": 5.0 + np.random.default_rng(0).normal(0, 0.02, n)})
    with pytest.raises(ValueError, match="every covariate is constant"):
        diagnose(df)


def test_report_writer_and_cli_round_trip(tmp_path, capsys):
    from uwbml.io import write_parquet

    df = frame(0, n_sessions=4, n_tags=20).drop(columns=["humidity_pct"])
    df = inject(df, df.anchor_id.map({"A0": 0.1, "A1": 0.0, "A2": -0.1, "A3": 0.05}))
    df["dataset"] = "synthetic"
    df["epoch"] = np.arange(len(df)) // len(ANCHORS)
    path = tmp_path / "data.parquet"
    write_parquet(df, path)
    assert main(["diagnose", str(path), "--out", str(tmp_path / "rep"), "--max-steps", "2"]) == 0
    rep = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert KEYS <= set(rep) and rep["target"] == "range_error_m"
    assert {"rmse_m", "mae_m", "p95_abs_m"} == set(rep["baseline"]) == set(rep["final"]) - {"ratio_to_noise"}
    assert rep["verdict"] in ("closed", "open") and rep["noise_floor_m"] > 0
    md = (tmp_path / "rep" / "report.md").read_text()
    assert md.splitlines()[2].startswith(f"**Verdict: {rep['verdict'].upper()}**")
    assert all(STEP_KEYS <= set(s) for s in rep["steps"]) and rep["steps"]
    assert all({"covariate", "score"} <= set(r) for r in rep["remaining_structure"])
    assert (tmp_path / "rep" / "report.md").read_text().startswith("# Diagnosis report")
    assert (tmp_path / "rep" / "figures" / "residual_vs_anchor_id_step1.png").exists()
    assert main(["diagnose", str(tmp_path / "missing.parquet"), "--out", str(tmp_path / "x")]) == 2
    write_diagnosis_report(diagnose(df, max_steps=0), tmp_path / "r0")
    assert json.loads((tmp_path / "r0" / "report.json").read_text())["steps"] == []


def test_no_grouping_is_refused_with_what_is_missing():
    # one session, one static tag position, no sessions column: nothing can be held out
    n = 200
    g = np.random.default_rng(0)
    df = pd.DataFrame({"anchor_id": np.repeat(["A0", "A1"], n // 2), "time_s": np.tile(np.arange(n // 2) * 0.1, 2),
                       "anchor_x_m": np.repeat([0.0, 10.0], n // 2), "anchor_y_m": 0.0, "anchor_z_m": 2.0,
                       "tag_x_m": 5.0, "tag_y_m": 3.0, "tag_z_m": 1.0})
    df["measured_distance_m"] = np.hypot(np.hypot(df.tag_x_m - df.anchor_x_m, df.tag_y_m), 1.0) + g.normal(0, 0.02, n)
    with pytest.raises(ValueError, match="2 cross-validation groups.*session"):
        diagnose(df)
    with pytest.raises(ValueError, match="ground truth"):
        diagnose(df.drop(columns=["tag_x_m", "tag_y_m", "tag_z_m"]))


def test_unexplainable_per_geometry_errors_leave_the_loop_open():
    """Static sessions, each with its own random error (multipath of that geometry): no
    covariate predicts a held-out session, so the loop must say open, and that the error
    lives between the groups."""
    g = np.random.default_rng(3)
    parts = []
    for s in range(12):
        tx, ty = g.uniform(2, 10, 2)
        for a, (ax, ay, az) in ANCHORS.items():
            m = 60
            parts.append(pd.DataFrame(dict(session=f"s{s}", time_s=np.arange(m) * 0.2, anchor_id=a, tag_id="T0",
                                           device="dw1000", anchor_x_m=ax, anchor_y_m=ay, anchor_z_m=az, tag_x_m=tx,
                                           tag_y_m=ty, tag_z_m=1.0, bias=g.normal(0, 0.15))))
    df = pd.concat(parts, ignore_index=True)
    d = np.sqrt((df.tag_x_m - df.anchor_x_m) ** 2 + (df.tag_y_m - df.anchor_y_m) ** 2 + (df.tag_z_m - df.anchor_z_m) ** 2)
    df["true_distance_m"] = d
    df["measured_distance_m"] = d + df.pop("bias") + g.normal(0, NOISE, len(df))
    rep = diagnose(df, max_steps=2)
    assert rep["cv_groups"] == "session"
    # 60 consecutive ranges per link: the floor is the 2 cm noise (sqrt(2 / 2832) ~ 3 % relative error)
    assert rep["noise_floor_m"] == pytest.approx(NOISE, rel=0.1)
    assert rep["verdict"] == "open" and rep["final"]["ratio_to_noise"] > 3
    # the error is a constant per anchor-tag link: between the groups (their mean) and between the
    # links of a group, hardly inside the links (that is the noise)
    rem = rep["remaining"]
    assert rem["between_groups_share"] + rem["between_links_share"] > 0.9 > 0.1 > rem["within_links_share"]
    assert "a constant error per anchor-tag link" in rem["text"]


def test_diag_kept_in_arrow_gives_the_same_report(tmp_path):
    """`uwbml diagnose` reads diag in Arrow (issue 16, memory): the report must not change."""
    from uwbml.diagnosis.open_world import make_case
    from uwbml.io import read_parquet, write_parquet

    case = make_case("humidity", 0)  # the family whose effect lives in diag (diag.humidity_pct)
    path = write_parquet(case.frame, tmp_path / "case.parquet")
    reps = [diagnose(read_parquet(path, diag=form), rng=0) for form in ("dicts", "arrow")]
    a, b = (json.dumps(r, sort_keys=True, default=str) for r in reps)
    assert a == b
    assert any("humidity" in s["effect"] for s in reps[0]["steps"])  # the diag covariate was used
