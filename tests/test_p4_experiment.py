"""The P4 experiment script in quick mode (issue 4): machine-readable output and sanity of the numbers."""

from __future__ import annotations

import json
import runpy
import sys

import pytest

from uwbml.paths import repo_root


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("p4")
    argv = sys.argv
    sys.argv = ["p4_self_learning.py", "--out", str(out), "--quick", "--databases", "synthetic_3db,kolakowski2018"]
    # (the Hanyang dynamic comparison runs too when the data are present: quick, ~1 s)
    try:
        with pytest.raises(SystemExit) as ex:
            runpy.run_path(str(repo_root() / "experiments" / "p4_self_learning.py"), run_name="__main__")
    finally:
        sys.argv = argv
    assert ex.value.code == 0
    return json.loads((out / "report.json").read_text())


def test_report_has_the_issue_keys(report):
    sec = report["synthetic_3db"]
    assert {(r["N"], r["Q"]) for r in sec["labelling"]} == {(n, q) for n in range(5, 10) for q in (0.0, 0.3, 0.5)}
    assert all({"acc_los", "acc_nlos", "acc_balanced", "classified_pct"} <= set(r) for r in sec["labelling"])
    assert {r["N"] for r in sec["rf"]} == set(range(5, 10))
    methods = {r["method"] for r in sec["localization"]}
    assert {"none", "los_only", "chen", "p4"} <= methods
    assert all({"mean_m", "std_m", "p95_m", "peb_m", "eval"} <= set(r) for r in sec["localization"])
    # P4's own protocol (localization on the training scene's ambiguous epochs) is reported too
    assert {r["eval"] for r in sec["localization"]} == {"heldout_scene", "p4_protocol"}
    # the numbers, not only the keys: residual self-labels beat chance on the NLOS scenes (Q > 0) for
    # every N (P4's premise), and the forest trained on them does on the held-out scene
    for r in sec["labelling"]:  # None: nothing of a class was labelled (Q = 0 labels 0-2 % of the epochs)
        assert r["acc_balanced"] is None or 0.0 <= r["acc_balanced"] <= 100.0
        assert 0.0 <= r["classified_pct"] <= 100.0
    # chance is 50 %; measured (quick): labelling 77-94 % on Q > 0, the forest 67-70 % held out (P4: > 90 %)
    assert all(r["acc_balanced"] > 55.0 for r in sec["labelling"] if r["Q"] > 0)
    assert all(r["acc_balanced"] > 55.0 for r in sec["rf"] if r["model"] == "p4" and r["eval"] == "heldout_scene")


def test_mitigation_helps_where_there_is_nlos(report):
    """With Q = 30 % the oracle-labelled P4 correction must beat no mitigation for every N, and
    no method may beat the position error bound by more than the bound's own spread allows
    (mean error >= 0.5 x mean PEB: the PEB is a per-location lower bound on the RMS error)."""
    for key in ("synthetic_3db",):
        rows = [x for x in report[key]["localization"] if x["eval"] == "heldout_scene"]
        for n in range(5, 10):
            r = {x["method"]: x for x in rows if x["N"] == n and x["Q"] == 0.3}
            assert r["p4_oracle"]["mean_m"] < r["none"]["mean_m"]
            assert all(x["mean_m"] >= 0.5 * x["peb_m"] for x in r.values())
    if "skipped" not in report["kolakowski2018"]:
        assert report["kolakowski2018"]["labelling"]


def test_residual_features_beat_cir_features_alone(report):
    """Ours vs P4 on the held-out scene: the forest that also sees the all-anchor residual
    classifies better than P4's CIR-only forest for every N (quick run, seed 0: 84-88 % vs
    67-72 % balanced; the 5-point margin is well inside that gap), and its mitigation is
    at least as good as P4's at Q = 30 %."""
    sec = report["synthetic_3db"]
    held = {(r["N"], r["model"]): r for r in sec["rf"] if r["eval"] == "heldout_scene"}
    loc = {(r["N"], r["Q"], r["method"]): r for r in sec["localization"] if r["eval"] == "heldout_scene"}
    for n in range(5, 10):
        assert held[(n, "cir_resid")]["acc_balanced"] > held[(n, "p4")]["acc_balanced"] + 5.0
        assert loc[(n, 0.3, "p4_cir_resid")]["mean_m"] <= loc[(n, 0.3, "p4")]["mean_m"]
