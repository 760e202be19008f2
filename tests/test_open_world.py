"""Open-world cases (uwbml.diagnosis.open_world): the generator, the checker, the loop on them.

Three groups:

* the generator's own properties, independent of the loop (contract-valid frames, the stated
  amplitudes and noise, determinism, effects where they are said to be);
* :func:`check_case` on hand-made reports (its matching rules);
* :func:`uwbml.diagnosis.diagnose` on every family x :data:`SEEDS` and on every real-data
  injection (skipped without the shared data): it must end within 1.3x of the injected noise
  (or of the clean frame's final RMSE) and name every injected effect, or say "ambiguous".
  About 30 diagnose runs of a few seconds each.
"""

from __future__ import annotations

import json
import runpy
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import require_data

from uwbml.diagnosis.open_world import (
    FAMILIES,
    MIN_RMS_RATIO,
    NOISE_RANGE_M,
    REAL_CASES,
    OpenWorldCase,
    TruthComponent,
    check_case,
    diag_values,
    inject_real,
    make_case,
    real_frame,
)
from uwbml.io.schema import validate_table
from uwbml.paths import repo_root

SEEDS = (0, 1)
CASES = [(f, s) for f in FAMILIES for s in SEEDS]
#: relative tolerance on the sample std of the noise: with n >= 3000 rows its relative standard
#: error is 1 / sqrt(2 n) <= 1.3 %, so 6 % is more than 4.5 standard errors
NOISE_STD_RTOL = 0.06
#: exact identities (sums and RMS of stored arrays) hold to float64 rounding
EXACT_RTOL = 1e-9


def _offsets(case: OpenWorldCase) -> pd.DataFrame:
    return case.truth.drop(columns="noise_m")


# ---- the generator -----------------------------------------------------------------
@pytest.mark.parametrize(("family", "seed"), CASES)
def test_case_is_valid_and_its_truth_adds_up(family, seed):
    case = make_case(family, seed)
    f = case.frame
    validate_table(f, source=case.name)
    assert 3000 <= len(f) <= 10000
    assert (case.family, case.seed, case.name) == (family, seed, f"{family}-{seed}")
    assert not [c for c in f.columns if c.startswith(("truth_", "pred_", "label_"))]
    assert set(f["dataset"]) == {"open_world"} and set(f["device"]) == {"dw1000"}
    assert NOISE_RANGE_M[0] <= case.noise_m <= NOISE_RANGE_M[1]
    assert case.truth.index.equals(f.index)
    assert list(case.truth.columns) == [f"c{i}" for i in range(len(case.components))] + ["noise_m"]
    # measured = true + every injected offset + noise, exactly
    np.testing.assert_allclose(
        f["measured_distance_m"], f["true_distance_m"] + case.truth.sum(axis=1), rtol=EXACT_RTOL
    )
    noise = case.truth["noise_m"].to_numpy()
    np.testing.assert_allclose(noise.std(), case.noise_m, rtol=NOISE_STD_RTOL)
    assert abs(noise.mean()) < 5 * case.noise_m / np.sqrt(len(noise))
    for comp, (_, off) in zip(case.components, _offsets(case).items(), strict=True):
        rms = float(np.sqrt(np.mean(off**2)))
        np.testing.assert_allclose(rms, comp.amplitude_m, rtol=EXACT_RTOL)
        # clearly above the noise: missing any one component costs more than 1.3x
        assert rms >= MIN_RMS_RATIO * case.noise_m * (1 - EXACT_RTOL)
        assert off.abs().max() >= 2 * case.noise_m
        assert comp.description and comp.accept


@pytest.mark.parametrize("family", list(FAMILIES))
def test_same_seed_same_case_other_seed_other_case(family):
    a, b, c = make_case(family, 0), make_case(family, 0), make_case(family, 1)
    pd.testing.assert_frame_equal(a.frame, b.frame)
    pd.testing.assert_frame_equal(a.truth, b.truth)
    assert a.description == b.description and a.components == b.components
    assert len(a.frame) != len(c.frame) or not np.allclose(
        a.frame["measured_distance_m"], c.frame["measured_distance_m"]
    )


def test_families_draw_their_own_layouts():
    sizes = {len(make_case(f, 0).frame) for f in FAMILIES}
    assert len(sizes) > len(FAMILIES) // 2


def test_layouts_vary_over_seeds():
    cases = [make_case("null", s) for s in range(12)]
    n_anchors = {c.frame["anchor_id"].nunique() for c in cases}
    n_sessions = {c.frame["session"].nunique() for c in cases}
    n_tags = {c.frame["tag_id"].nunique() for c in cases}
    assert len(n_anchors) >= 3 and len(n_sessions) >= 3 and len(n_tags) >= 2
    assert {"own time base" in c.description for c in cases} == {True, False}


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("family", ["anchor_scale", "anchor_scale_region"])
def test_anchor_scale_lives_in_the_interaction(family, seed):
    case = make_case(family, seed)
    off = case.truth["c0"].to_numpy()
    d = case.frame["true_distance_m"].to_numpy()
    a = pd.factorize(case.frame["anchor_id"])[0]
    one_hot = np.eye(a.max() + 1)[a]
    # per anchor, k_a * d explains it exactly ...
    per_anchor = one_hot * d[:, None]
    k = np.linalg.lstsq(per_anchor, off, rcond=None)[0]
    np.testing.assert_allclose(per_anchor @ k, off, atol=1e-12)
    assert k.min() < 0 < k.max()
    # ... while the pooled fit c + s d over all anchors explains nothing
    pooled = np.column_stack([np.ones_like(d), d])
    fit = pooled @ np.linalg.lstsq(pooled, off, rcond=None)[0]
    assert np.sqrt(np.mean(fit**2)) < 1e-6 * np.sqrt(np.mean(off**2))


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize(
    ("family", "frac"), [("region_bias", (0.1, 0.3)), ("region_anchor_bias", (0.2, 0.4))]
)
def test_region_bias_is_local(family, seed, frac):
    case = make_case(family, seed)
    off = case.truth["c0"].to_numpy()
    inside = off != 0
    assert np.unique(off[inside]).size == 1  # one constant bias inside
    rows = case.frame
    if family == "region_anchor_bias":
        assert rows.loc[inside, "anchor_id"].nunique() == 1
        rows = rows[rows["anchor_id"] == rows.loc[inside, "anchor_id"].iloc[0]]
        inside = inside[rows.index]
    # the drawn fraction of the rows it acts on (quantile ties: one row either way)
    assert frac[0] - 0.01 <= inside.mean() <= frac[1] + 0.01
    if case.frame["session"].nunique() > 1:
        assert rows.loc[inside, "session"].nunique() >= 2


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("family", ["anchor_step", "change_point"])
def test_step_is_a_change_point_in_time(family, seed):
    case = make_case(family, seed)
    off = case.truth["c0"].to_numpy()
    t = case.frame["time_s"].to_numpy()
    on = off != 0
    scope = case.frame
    if family == "anchor_step":
        assert case.frame.loc[on, "anchor_id"].nunique() == 1
        scope = case.frame[case.frame["anchor_id"] == case.frame.loc[on, "anchor_id"].iloc[0]]
    i = case.frame.index.get_indexer(scope.index)
    ts, ons = t[i], on[i]
    assert ons.any() and not ons.all()
    assert ts[ons].min() > ts[~ons].max()  # one threshold in time_s
    assert np.unique(off[on]).size == 1


@pytest.mark.parametrize("seed", SEEDS)
def test_anchor_drift_is_linear_in_time_per_anchor(seed):
    case = make_case("anchor_drift", seed)
    off, t = case.truth["c0"].to_numpy(), case.frame["time_s"].to_numpy()
    for _, rows in case.frame.groupby("anchor_id").groups.items():
        i = case.frame.index.get_indexer(rows)
        slope, icpt = np.polyfit(t[i], off[i], 1)
        np.testing.assert_allclose(slope * t[i] + icpt, off[i], atol=1e-9)
    slopes = [
        np.polyfit(t[i], off[i], 1)[0] for i in case.frame.groupby("anchor_id").indices.values()
    ]
    assert np.ptp(slopes) > 0


@pytest.mark.parametrize("seed", SEEDS)
def test_tag_offset_plus_drift(seed):
    case = make_case("tag_offset_drift", seed)
    tag_off, drift = case.truth["c0"], case.truth["c1"].to_numpy()
    assert case.frame["tag_id"].nunique() >= 2
    assert (tag_off.groupby(case.frame["tag_id"]).nunique() == 1).all()
    t = case.frame["time_s"].to_numpy()
    np.testing.assert_allclose(np.polyval(np.polyfit(t, drift, 1), t), drift, atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_humidity_effect_is_a_function_of_the_logged_humidity(seed):
    case = make_case("humidity", seed)
    (comp,) = case.components
    assert comp.explained == "unexplained" and comp.covariates == ("humidity_pct",)
    h = diag_values(case.frame["diag"], "humidity_pct")
    assert np.isfinite(h).all() and 5 <= h.min() and h.max() <= 95
    off = case.truth["c0"]
    assert (off.groupby(h).nunique() == 1).all()  # same humidity, same offset
    assert case.frame["session"].nunique() >= 3
    # the logger cycles: humidity is not a function of the time in the session
    t_in = case.frame["time_s"] - case.frame.groupby("session")["time_s"].transform("min")
    assert abs(np.corrcoef(t_in, h)[0, 1]) < 0.5


def test_every_case_logs_the_environment_and_null_has_no_effect():
    case = make_case("null", 0)
    assert case.components == () and list(case.truth.columns) == ["noise_m"]
    np.testing.assert_allclose(
        case.frame["measured_distance_m"] - case.frame["true_distance_m"], case.truth["noise_m"]
    )
    for key in ("humidity_pct", "temperature_c"):
        assert np.isfinite(diag_values(case.frame["diag"], key)).all()


def test_diag_values_handles_missing_keys_and_rows():
    diag = pd.Series([{"a": 1.0, "b": 2.0}, None, {"b": 3.0}])
    np.testing.assert_array_equal(diag_values(diag, "b"), [2.0, np.nan, 3.0])
    np.testing.assert_array_equal(diag_values(diag, "a"), [1.0, np.nan, np.nan])


def test_unknown_family_and_bad_truth_raise():
    with pytest.raises(ValueError, match="unknown open-world family 'nope'; choose one of"):
        make_case("nope", 0)
    with pytest.raises(ValueError, match="accept must be a non-empty tuple"):
        TruthComponent(accept=(("wobble", "global"),))
    with pytest.raises(ValueError, match="accept must be a non-empty tuple"):
        TruthComponent(accept=())
    with pytest.raises(ValueError, match="explained must be 'library' or 'unexplained'"):
        TruthComponent(accept=(("offset", "global"),), explained="ambiguous")


# ---- check_case on hand-made reports ---------------------------------------------------
def _step(mech, scope, explained="library", covariates=(), alternatives=()):
    return {
        "mechanism": mech,
        "scope": scope,
        "explained": explained,
        "covariates": list(covariates),
        "alternatives": [
            {"mechanism": m, "scope": s, "covariates": list(c)} for m, s, c in alternatives
        ],
    }


def _rep(final_m, *steps):
    return {
        "final": {"rmse_m": final_m},
        "baseline": {"rmse_m": 1.0},
        "verdict": "closed",
        "steps": list(steps),
    }


def _case(*components, noise_m=0.03):
    return OpenWorldCase("hand-made", pd.DataFrame(), noise_m, tuple(components), "hand-made case")


SCALE = TruthComponent(accept=(("scale", "anchor_id"),), description="scale", amplitude_m=0.1)
REGION = TruthComponent(accept=(("spatial", "global"), ("offset", "region")), description="region")
HUMID = TruthComponent(
    accept=(("smooth", "global"),), explained="unexplained", covariates=("humidity_pct",)
)


def test_check_case_accepts_the_right_answer():
    res = check_case(
        _rep(0.035, _step("scale", "anchor_id", covariates=["true_distance_m"])), _case(SCALE)
    )
    assert (
        res["ok"] and res["matched"] == [True] and res["matched_step"] == [0] and not res["wrong"]
    )
    assert res["ratio"] == pytest.approx(0.035 / 0.03)


def test_check_case_final_too_high_missing_and_wrong():
    res = check_case(_rep(0.04, _step("scale", "anchor_id")), _case(SCALE))
    assert not res["ok"] and not res["final_ok"] and "TOO HIGH" in res["message"]
    res = check_case(_rep(0.03, _step("offset", "anchor_id")), _case(SCALE))
    assert (
        not res["ok"]
        and res["matched"] == [False]
        and res["wrong"] == ["offset/anchor_id[]:library"]
    )
    # one of two components found, an extra library claim
    res = check_case(
        _rep(0.03, _step("scale", "anchor_id"), _step("offset", "global")), _case(SCALE, REGION)
    )
    assert res["matched"] == [True, False] and len(res["wrong"]) == 1 and "MISSED" in res["message"]
    # two effects, both found (either accepted pair of the region)
    res = check_case(
        _rep(0.03, _step("offset", "region"), _step("scale", "anchor_id")), _case(SCALE, REGION)
    )
    assert res["ok"] and res["matched_step"] == [1, 0]


def test_check_case_ambiguous_needs_the_answer_among_its_alternatives():
    amb = _step(
        "offset",
        "anchor_id",
        "ambiguous",
        alternatives=[("scale", "anchor_id", ["true_distance_m"])],
    )
    assert check_case(_rep(0.03, amb), _case(SCALE))["ok"]
    amb = _step("scale", "anchor_id", "ambiguous", alternatives=[("offset", "anchor_id", [])])
    assert check_case(_rep(0.03, amb), _case(SCALE))["ok"]
    amb = _step(
        "offset", "anchor_id", "ambiguous", alternatives=[("anchor_position", "anchor_id", [])]
    )
    res = check_case(_rep(0.03, amb), _case(SCALE))
    assert not res["ok"] and res["matched"] == [False] and not res["wrong"]


def test_check_case_joint_hypotheses_name_each_part():
    joint = {"mechanism": "scale + offset", "scope": "anchor_id + region", "covariates": []}
    amb = _step("spatial", "anchor_id", "ambiguous")
    amb["alternatives"] = [joint]
    assert check_case(_rep(0.03, amb), _case(SCALE))["matched"] == [True]
    both = dict(joint, explained="library", alternatives=[])
    assert check_case(_rep(0.03, both), _case(SCALE, REGION))["ok"]
    # one part of a joint library claim names nothing: wrong
    res = check_case(_rep(0.03, both), _case(SCALE))
    assert res["matched"] == [True] and res["wrong"] == [
        "scale + offset/anchor_id + region[]:library"
    ]


def test_check_case_unexplained_effect_needs_label_and_covariate():
    good = _step("smooth", "global", "unexplained", covariates=["diag.humidity_pct"])
    assert check_case(_rep(0.03, good), _case(HUMID))["ok"]
    # claimed as library physics: not matched (but the pair is accepted, so not "wrong")
    res = check_case(
        _rep(0.03, _step("smooth", "global", "library", ["diag.humidity_pct"])), _case(HUMID)
    )
    assert res["matched"] == [False] and not res["wrong"]
    # the right shape of the wrong covariate: not matched; as a library claim it is wrong
    res = check_case(_rep(0.03, _step("smooth", "global", "unexplained", ["time_s"])), _case(HUMID))
    assert res["matched"] == [False] and not res["wrong"]
    res = check_case(_rep(0.03, _step("smooth", "global", "library", ["time_s"])), _case(HUMID))
    assert res["wrong"] and not res["ok"]


def test_check_case_null_and_real_reference():
    null = _case()
    assert check_case(_rep(0.031), null)["ok"]
    assert not check_case(_rep(0.031, _step("offset", "global")), null)["ok"]
    assert check_case(_rep(0.031, _step("smooth", "global", "unexplained")), null)["ok"]
    real = _case(SCALE, noise_m=float("nan"))
    with pytest.raises(ValueError, match="no reference RMSE.*pass reference_m"):
        check_case(_rep(0.1, _step("scale", "anchor_id")), real)
    rep = _rep(0.1, _step("level", "global"), _step("scale", "anchor_id"))
    assert not check_case(rep, real, reference_m=0.09)["ok"]  # level/global: no component
    res = check_case(rep, real, reference_m=0.09, background=[_step("level", "global")])
    assert res["ok"] and res["reference_m"] == 0.09
    assert not check_case(rep, real, reference_m=0.07, background=[_step("level", "global")])["ok"]


def test_check_case_reads_reports_without_the_new_keys():
    # a report of the previous loop (``effect`` instead of ``mechanism``): never ok, never a crash
    old = {
        "final": {"rmse_m": 0.03},
        "baseline": {"rmse_m": 0.1},
        "steps": [
            {"effect": "constant_offset", "covariates": ["anchor_id"], "explained": "library"}
        ],
    }
    res = check_case(old, _case(SCALE))
    assert not res["ok"] and res["steps"] == ["constant_offset/?[anchor_id]:library"]


# ---- real data with an injected effect -------------------------------------------------
def _real_or_skip(dataset: str) -> Path:
    return require_data(dataset, what=f"{dataset} data").parent


def test_real_cases_absent_data_give_none(tmp_path):
    for dataset, effect in REAL_CASES:
        assert real_frame(dataset, root=tmp_path) is None
        assert inject_real(dataset, effect, 0, root=tmp_path) is None
    with pytest.raises(ValueError, match="unknown real dataset"):
        real_frame("eWINE")
    with pytest.raises(ValueError, match="unknown injected effect"):
        inject_real("kolakowski2018", "humidity", 0)


@pytest.mark.parametrize(("dataset", "effect"), REAL_CASES)
def test_real_injection_adds_exactly_the_stated_effect(dataset, effect):
    _real_or_skip(dataset)
    case = inject_real(dataset, effect, 0)
    clean = real_frame(dataset)
    assert np.isnan(case.noise_m) and case.truth["noise_m"].isna().all()
    assert len(case.frame) == len(clean) <= 10_000
    assert "cir_re" not in case.frame.columns
    validate_table(case.frame, source=case.name)
    (comp,) = case.components
    np.testing.assert_allclose(
        case.frame["measured_distance_m"],
        clean["measured_distance_m"] + case.truth["c0"],
        rtol=EXACT_RTOL,
    )
    np.testing.assert_allclose(
        np.sqrt(np.mean(case.truth["c0"] ** 2)), comp.amplitude_m, rtol=EXACT_RTOL
    )
    pd.testing.assert_frame_equal(inject_real(dataset, effect, 0).frame, case.frame)


# ---- the loop ------------------------------------------------------------------------
def _diagnose(frame: pd.DataFrame) -> dict:
    from uwbml.diagnosis import diagnose

    return diagnose(frame, rng=0)


@pytest.mark.parametrize(("family", "seed"), CASES)
def test_loop_on_open_world_case(family, seed):
    case = make_case(family, seed)
    res = check_case(_diagnose(case.frame), case)
    assert res["ok"], res["message"]


@pytest.fixture(scope="module")
def clean_reports():
    """The loop's report on each clean real frame, computed once (the reference floor)."""
    cache: dict[str, dict] = {}

    def get(dataset: str) -> dict:
        if dataset not in cache:
            cache[dataset] = _diagnose(real_frame(dataset))
        return cache[dataset]

    return get


@pytest.mark.parametrize(("dataset", "effect"), REAL_CASES)
def test_loop_on_real_injection(dataset, effect, clean_reports):
    _real_or_skip(dataset)
    case = inject_real(dataset, effect, 0)
    clean = clean_reports(dataset)
    res = check_case(
        _diagnose(case.frame), case, reference_m=clean["final"]["rmse_m"], background=clean["steps"]
    )
    assert res["ok"], res["message"]


def test_experiment_script_quick(tmp_path, monkeypatch):
    script = repo_root() / "experiments" / "open_world.py"
    out = tmp_path / "ow"
    monkeypatch.setattr(
        sys, "argv", [str(script), "--out", str(out), "--quick", "--families", "null", "--no-real"]
    )
    with pytest.raises(SystemExit) as ex:
        runpy.run_path(str(script), run_name="__main__")
    assert ex.value.code == 0
    rep = json.loads((out / "report.json").read_text())
    assert [c["case"] for c in rep["cases"]] == ["null-0"]
    assert {"family", "seed", "noise_m", "baseline_m", "final_m", "ratio", "steps", "ok"} <= set(
        rep["cases"][0]
    )
    md = (out / "report.md").read_text()
    assert md.startswith("# Open-world diagnosis") and "| family | seed |" in md
