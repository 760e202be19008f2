"""Cross-platform harness (issue 5): campaign, location splits, metrics and the quick run end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("sklearn")

import torch  # noqa: E402

from uwbml.evaluation.cross_platform import (  # noqa: E402
    classifier_metrics,
    load_cross_platform_config,
    range_metrics,
    run_evaluation,
)
from uwbml.evaluation.cross_platform_data import (  # noqa: E402
    CampaignSpec,
    LocationSplit,
    campaign_links,
    check_splits,
    geometry_signature,
    location_splits,
    simulate_campaign,
)
from uwbml.paths import repo_root  # noqa: E402

CONFIG = repo_root() / "configs" / "experiments" / "cross_platform.yaml"
DEVICES = ("dw1000", "dw3000", "3db", "tdsr")
MATRIX_KEYS = {"model", "representation", "train", "test", "mu_init_m", "mu_corr_m", "reduction"}


@pytest.fixture(autouse=True)
def _one_thread():
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(prev)


# ---------------------------------------------------------------------------
# splits and campaign
# ---------------------------------------------------------------------------
def test_location_splits_never_share_a_location():
    locs = [f"env{e}/L{k:02d}" for e in range(3) for k in range(10)]
    splits = location_splits(locs, 10, n_test=3, n_val=3, seed=4)
    assert len(splits) == 10
    tested = []
    for s in splits:
        a, b, c = set(s.train), set(s.val), set(s.test)
        assert not (a & b or a & c or b & c)
        assert a | b | c == set(locs)
        assert (len(b), len(c)) == (3, 3)
        tested += list(c)
    # 10 splits x 3 test locations walk one permutation of the 30 locations: each tested once
    assert sorted(tested) == sorted(locs)
    # same seed -> same splits (the splits are shared by every device)
    assert location_splits(locs, 10, n_test=3, n_val=3, seed=4) == splits


def test_location_split_errors():
    with pytest.raises(ValueError, match="cannot hold"):
        location_splits(["a", "b"], 1, n_test=1, n_val=1)
    with pytest.raises(ValueError, match="more than one part"):
        check_splits([LocationSplit(0, ("a", "b"), ("c",), ("a",))])
    with pytest.raises(ValueError, match="empty part"):
        check_splits([LocationSplit(0, ("a",), (), ("b",))])


def test_identical_geometry_and_conditions_across_devices():
    spec = CampaignSpec(environments=("office_los",), locations_per_environment=2, links_per_location=4, repeats=2,
                        seed=3)
    # the links of a location are a function of (seed, environment, location) only
    a, b = campaign_links(spec, "office_los", 1), campaign_links(spec, "office_los", 1)
    np.testing.assert_array_equal(a.tag_pos_m, b.tag_pos_m)
    np.testing.assert_array_equal(a.condition, b.condition)
    frame = simulate_campaign(spec, progress=False)
    assert set(frame["device"]) == set(DEVICES)
    sig = geometry_signature(frame)
    per = {d: sig[sig["device"] == d].drop(columns="device").reset_index(drop=True) for d in DEVICES}
    # a link lost at low SNR on one chip is not emitted; compare the links every chip kept
    common = set.intersection(*(set(p["tag_id"]) for p in per.values()))
    assert len(common) >= 6  # of 8 links (at most a couple lost, 1-10 m)
    ref = per["dw1000"][per["dw1000"]["tag_id"].isin(common)].reset_index(drop=True)
    for d in DEVICES[1:]:
        got = per[d][per[d]["tag_id"].isin(common)].reset_index(drop=True)
        assert got.equals(ref), d
    assert set(frame["session"]) == {"office_los/L00", "office_los/L01"}


# ---------------------------------------------------------------------------
# metrics
# ---------------------------------------------------------------------------
def test_range_metrics_closed_form():
    e = np.array([1.0, -1.0, 2.0, 0.0])
    h = np.array([0.5, -0.5, 1.0, 0.0])
    m = range_metrics(e, h, offset_m=0.5)
    np.testing.assert_allclose(m["mu_init_m"], 1.0)  # (1 + 1 + 2 + 0) / 4
    np.testing.assert_allclose(m["mu_corr_m"], 0.5)  # (0.5 + 0.5 + 1 + 0) / 4
    np.testing.assert_allclose(m["reduction"], 0.5)
    np.testing.assert_allclose(m["corr_over_init"], 0.5)
    np.testing.assert_allclose(m["mu_cal_m"], (0.5 + 1.5 + 1.5 + 0.5) / 4)
    np.testing.assert_allclose(m["reduction_vs_calibrated"], 1 - 0.5 / 1.0)


def test_classifier_metrics():
    y = np.array([0, 0, 1, 1], bool)
    m = classifier_metrics(y, np.array([0.1, 0.4, 0.6, 0.9]))
    assert m["balanced_accuracy"] == 1.0 and m["auc"] == 1.0
    assert classifier_metrics(np.zeros(3, bool), np.zeros(3))["auc"] is None  # one class only


def test_config_validation(tmp_path):
    cfg = load_cross_platform_config(CONFIG)
    names = [p.name for p in cfg.pipelines]
    assert {"p3_naive_mlp", "agnostic_mlp_features"} <= set(names)
    text = CONFIG.read_text()
    i = text.index("leave_one_environment_out:\n  pipelines: [") + len("leave_one_environment_out:\n  pipelines: [")
    bad = text[:i] + "no_such_pipeline, " + text[i:]
    p = tmp_path / "bad.yaml"
    p.write_text(bad)
    with pytest.raises(ValueError, match="unknown pipeline"):
        load_cross_platform_config(p)


# ---------------------------------------------------------------------------
# the quick run end to end
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("cross_platform")
    rep = run_evaluation(CONFIG, out, quick=True, progress=False)
    return out, rep


def test_quick_report_structure(quick_report):
    out, rep = quick_report
    on_disk = json.loads((out / "report.json").read_text())
    # the claims recomputed from the written matrix (not the file compared with the object written)
    for name, claim in on_disk["claims"].items():
        cells = [c for c in on_disk["matrix"] if c["pipeline"] == name]
        diag = [c["reduction"] for c in cells if c["train"] == c["test"]]
        off = [c["reduction"] for c in cells if c["train"] != c["test"]]
        np.testing.assert_allclose(claim["diagonal_reduction_mean"], np.mean(diag), rtol=1e-9)
        np.testing.assert_allclose(claim["off_diagonal_reduction_mean"], np.mean(off), rtol=1e-9)
        np.testing.assert_allclose(claim["off_diagonal_reduction_min"], np.min(off), rtol=1e-9)
    # P3 sec. 4 on other devices: the naive pipelines make them worse, the device-agnostic ones less so
    # (measured, quick: naive -1.6 / -1.3, agnostic +0.11 / +0.14 mean off-diagonal reduction)
    off_mean = {n: c["off_diagonal_reduction_mean"] for n, c in on_disk["claims"].items()}
    naive = [v for n, v in off_mean.items() if "naive" in n]
    agnostic = [v for n, v in off_mean.items() if n.startswith("agnostic")]
    assert naive and agnostic and max(naive) < 0.0 < min(agnostic)
    assert (out / "report.md").read_text().startswith("# Cross-platform evaluation")
    pipelines = {p["name"] for p in rep["pipelines"]}
    for name in pipelines:
        assert (out / "figures" / f"heatmap_{name}.png").stat().st_size > 1000
        cells = [c for c in rep["matrix"] if c["pipeline"] == name]
        assert {(c["train"], c["test"]) for c in cells} == {(a, b) for a in DEVICES for b in DEVICES}
    for c in rep["matrix"]:
        assert MATRIX_KEYS <= set(c)
        np.testing.assert_allclose(c["reduction"], 1 - c["mu_corr_m"] / c["mu_init_m"], rtol=1e-9)
    # mu_init depends on the test rows only: identical for every pipeline and train device
    init = {}
    for c in rep["matrix"]:
        init.setdefault(c["test"], set()).add(round(c["mu_init_m"], 12))
    assert all(len(v) == 1 for v in init.values())
    # splits: by location, disjoint
    for s in rep["splits"]["splits"]:
        assert not (set(s["train"]) & set(s["test"]) or set(s["val"]) & set(s["test"]) or set(s["train"]) & set(s["val"]))
    lo = rep["leave_one_environment_out"]
    assert lo and {x["held_out_environment"] for x in lo} == set(rep["campaign"]["environments"])
    assert all(x["held_out_environment"] not in x["train_environments"] for x in lo)
    s2r = rep["sim_to_real"]
    assert s2r["status"] in ("ok", "skipped")
    if s2r["status"] == "ok":
        assert s2r["results"] and all(np.isfinite(r["reduction"]) for r in s2r["results"])
        assert s2r["n_eval_rows"] > 0 and s2r["calibration_sessions"]
    else:
        assert s2r["reason"]
    for c in rep["classifiers"]:
        assert c["auc"] is None or 0.0 <= c["auc"] <= 1.0


def test_quick_report_reproduces_p3_pattern(quick_report):
    """Seed-fixed properties of the quick run (4 locations x 3 environments, 2 splits).

    Tolerances: the quick run's test sets are ~120-250 rows per device, so only gaps of
    the size P3 reports (corrected error several times the initial one off the diagonal)
    are asserted, each with a wide margin below what the fixed seed gives.
    """
    _, rep = quick_report
    naive = rep["claims"]["p3_naive_mlp"]
    # P3: off-diagonal worse than the diagonal and worse than no correction for most pairs
    assert naive["off_diagonal_reduction_mean"] < naive["diagonal_reduction_mean"] - 0.3
    assert naive["off_diagonal_worse_than_uncorrected"] >= 8  # of 12
    cells = {(c["pipeline"], c["train"], c["test"]): c for c in rep["matrix"]}
    # 3db's constant LOS bias (~-0.25 m, the uncalibrated antenna delay) is learnable from its
    # own data: the same-device naive model must remove part of the mean error
    assert cells[("p3_naive_mlp", "3db", "3db")]["reduction"] > 0.1
    # the device-agnostic pipeline degrades far less off the diagonal than the naive one
    for name in ("agnostic_mlp_features", "agnostic_gbt_features"):
        ag = rep["claims"][name]
        assert ag["off_diagonal_reduction_mean"] > naive["off_diagonal_reduction_mean"] + 0.5
        assert ag["diagonal_reduction_mean"] > 0.0


def test_experiment_script_help():
    import subprocess
    import sys

    script = Path(repo_root()) / "experiments" / "cross_platform.py"
    r = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "--quick" in r.stdout


# ---------------------------------------------------------------------------
# the harness pipeline is exportable: Predictor == harness on the same rows
# ---------------------------------------------------------------------------
def test_agnostic_link_pipeline_exports_to_a_predictor(tmp_path):
    import pandas as pd

    from uwbml.evaluation.cross_platform import (
        PipelineSpec,
        _Features,
        _fit_pipeline,
        _rows_by_location,
    )
    from uwbml.evaluation.cross_platform_data import calibration_frame, range_error
    from uwbml.models.predictor import Predictor

    spec = CampaignSpec(devices=("dw1000", "tdsr"), locations_per_environment=2, links_per_location=6, repeats=2,
                        calibration_links=6, calibration_repeats=2)
    frame = simulate_campaign(spec, progress=False)
    frame["_error"] = range_error(frame)
    cal = pd.concat([calibration_frame(spec, d) for d in spec.devices], ignore_index=True)
    frames = {d: frame[frame["device"] == d].reset_index(drop=True) for d in spec.devices}
    offsets = {d: float(np.median(range_error(cal[cal["device"] == d]))) for d in spec.devices}
    feats = _Features(frames, None, cal)
    p = PipelineSpec(name="link", model="rf", representation="agnostic_link_features", calibration="los_offset",
                     representation_params={"correction_scale": 0.7}, params={"n_estimators": 10})
    rows = {d: np.arange(len(frames[d])) for d in spec.devices}
    fitted, _ = _fit_pipeline(p, feats, {"dw1000": rows["dw1000"]}, ("dw1000", rows["dw1000"]), ("dw1000", rows["dw1000"][:0]),
                              offsets["dw1000"], 3)
    # the representation's offsets are the harness's calibration offsets (all calibration rows are LOS)
    assert (cal["condition"] == "los").all()
    assert {d: fitted.rep.calibration_[d]["offset_m"] for d in spec.devices} == pytest.approx(offsets, abs=1e-12)
    Predictor(fitted.rep, regressor=fitted.reg, devices=("dw1000",), device_agnostic=True).save(tmp_path / "m")
    pred = Predictor.load(tmp_path / "m")
    for d in spec.devices:  # dw1000: trained on; tdsr: an unseen chip with its calibration
        want = fitted.predict_error(feats.get(fitted.rep, d), offsets[d])
        got = pred.correct(frames[d])["pred_error_m"].to_numpy()
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)  # same float32 inputs, same trees
    assert len(_rows_by_location(frames["tdsr"])) == len(spec.locations)


def test_quick_report_has_leave_one_device_out(quick_report):
    _, rep = quick_report
    ld = rep["leave_one_device_out"]
    assert {c["held_out_device"] for c in ld} == set(DEVICES)
    for c in ld:
        assert c["held_out_device"] not in c["train_devices"] and len(c["train_devices"]) == 3
        np.testing.assert_allclose(c["reduction"], 1 - c["mu_corr_m"] / c["mu_init_m"], rtol=1e-9)


def test_visible_conditions_follow_the_materials_file():
    from uwbml.evaluation.cross_platform import visible_conditions

    m = visible_conditions(["los", "concrete", "drywall", "human", "metal", "ndp", "unknown_thing"])
    assert m["los"] == m["concrete"] == m["drywall"] == "faint"  # 0-5 dB on the direct path
    assert m["human"] == "human" and m["metal"] == "metal"  # 35-40 dB
    assert m["ndp"] == "ndp"  # no direct path
    assert m["unknown_thing"] == "unknown_thing"  # not in the file: counted as visible


def test_quick_report_information_bounds(quick_report):
    """The oracle that knows the true condition must beat the one that knows only the visible ones.

    Both use the same training medians; grouping conditions can only lose information,
    so up to split-to-split noise (quick run: a few hundred test rows) the full oracle
    is at least as good; the bounds are the same kind of numbers as the matrix cells.
    """
    _, rep = quick_report
    b = {(x["bound"], x["device"]): x for x in rep["information_bounds"]}
    assert set(b) == {(k, d) for k in ("condition_oracle", "visible_condition") for d in DEVICES}
    init = {c["test"]: c["mu_init_m"] for c in rep["matrix"]}
    for d in DEVICES:
        full, vis = b[("condition_oracle", d)], b[("visible_condition", d)]
        np.testing.assert_allclose(full["mu_init_m"], init[d], rtol=1e-9)
        np.testing.assert_allclose(full["reduction"], 1 - full["mu_corr_m"] / full["mu_init_m"], rtol=1e-9)
        assert "faint" in vis["groups"] and "los" in full["groups"]
        assert full["reduction"] > vis["reduction"] - 0.02
        assert full["reduction"] > 0.2  # NLOS biases of 0.3-1.3 m in P3's mix: knowing the class removes a lot
