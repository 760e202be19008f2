"""The mechanism x scope hypothesis space: fits, config forms, selection, evidence."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from sklearn.model_selection import GroupKFold

from uwbml.devices import get_device
from uwbml.diagnosis.hypotheses import (
    Combination,
    Design,
    Hypothesis,
    enumerate_hypotheses,
    fit_hypothesis,
    grouped_fit,
    hypothesis_spec,
    predict_hypothesis,
    scan_change_points,
)
from uwbml.diagnosis.model import RangeModel, model_covariates, predict_offsets, resimulate
from uwbml.diagnosis.selection import contains, cross_validate, encompassing_test, select
from uwbml.errors import ConfigError
from uwbml.sim.effects import apply_effects, build_effects
from uwbml.sim.links import LinkBatch

NOISE = 0.02
ANCHORS = {"A0": (0.0, 0.0, 2.0), "A1": (15.0, 0.0, 1.5), "A2": (15.0, 12.0, 2.5), "A3": (0.0, 12.0, 1.8)}


def walk(seed=0, n_epochs=600, sessions=2) -> pd.DataFrame:
    """A tag walking a smooth path through a 15 x 12 m room, 4 anchors, 10 Hz, per session."""
    g = np.random.default_rng(seed)
    parts = []
    for s in range(sessions):
        t = np.arange(n_epochs) * 0.1 + 1000.0 * s
        ph = g.uniform(0, 2 * np.pi, 4)
        tx = 7.5 + 6.0 * np.sin(0.05 * t + ph[0]) * np.cos(0.013 * t + ph[1])
        ty = 6.0 + 5.0 * np.sin(0.037 * t + ph[2]) * np.cos(0.011 * t + ph[3])
        for a, (ax, ay, az) in ANCHORS.items():
            parts.append(pd.DataFrame(dict(
                session=f"s{s}", epoch=np.arange(n_epochs) + n_epochs * s, time_s=t, anchor_id=a, tag_id="T0",
                device="dw1000", condition="los", anchor_x_m=ax, anchor_y_m=ay, anchor_z_m=az, tag_x_m=tx,
                tag_y_m=ty, tag_z_m=1.0)))
    df = pd.concat(parts, ignore_index=True)
    d = np.sqrt((df.tag_x_m - df.anchor_x_m) ** 2 + (df.tag_y_m - df.anchor_y_m) ** 2 + (df.tag_z_m - df.anchor_z_m) ** 2)
    df["true_distance_m"] = d
    df["rx_power_dbm"] = -40.0 - 20 * np.log10(d) + g.normal(0, 1.5, len(df))
    df["measured_distance_m"] = d + g.normal(0, NOISE, len(df))
    return df


def design(df):
    return Design(model_covariates(df))


def folds_of(df):
    from uwbml.diagnosis.structure import cv_groups

    codes, _ = cv_groups(df, None)
    return list(GroupKFold(5).split(np.zeros(len(df)), groups=codes))


def test_every_hypothesis_is_its_registered_effect():
    """Fitted on a residual with structure of every kind, each hypothesis' prediction equals what
    its written effect (scoped_bias / anchor_position_error / ground_two_ray) gives in the
    simulator's effect stage, for every row: the config form is the fit."""
    df = walk(1)
    g = np.random.default_rng(2)
    y = (0.1 * np.sin(df.tag_x_m / 2.0) + 0.002 * df.true_distance_m * (df.anchor_id == "A1")
         + 0.05 * (df.time_s > 300) + g.normal(0, NOISE, len(df))).to_numpy()
    d = design(df)
    hyps = enumerate_hypotheses(d, smooth=[("true_distance_m", "anchor_id")])
    assert {h.mechanism for h in hyps} >= {"offset", "scale", "drift", "step", "smooth", "level", "spatial",
                                           "anchor_position", "two_ray"}
    assert any(h.scope == "region" for h in hyps)
    rows = np.arange(len(df))
    for h in hyps:
        params = fit_hypothesis(h, d, y, rows)
        spec = hypothesis_spec(h, params)
        written, _ = predict_offsets(RangeModel([spec]), df)
        np.testing.assert_allclose(written, predict_hypothesis(h, params, d), atol=1e-9, err_msg=h.key)


def test_resimulation_runs_the_simulator_and_matches_the_fast_path():
    df = walk(3, n_epochs=100)
    spec = {"name": "scoped_bias", "params": {"mechanism": "scale", "scope": "anchor_id", "covariate": "true_distance_m",
                                              "coefficients": {"A1": [0.0, 0.01]}, "default": [0.0, 0.0]}}
    model = RangeModel([spec])
    fast, _ = predict_offsets(model, df)
    sim, _ = resimulate(model, df)
    np.testing.assert_allclose(sim, fast, atol=1e-9)
    np.testing.assert_allclose(sim, np.where(df.anchor_id == "A1", 0.01 * df.true_distance_m, 0.0), atol=1e-9)


def test_scoped_bias_forms_and_errors():
    dev = get_device("dw1000")
    lb = LinkBatch.from_positions(np.tile([0, 0, 2.0], (4, 1)), np.c_[[1.0, 4.0, 6.0, 9.0], [1.0, 1.0, 5.0, 5.0], np.ones(4)],
                                  anchor_id=np.array(["a", "b", "a", "b"]), time_s=np.array([0.0, 10.0, 20.0, 30.0]))
    off = apply_effects(build_effects([{"name": "scoped_bias", "params": {
        "mechanism": "offset", "scope": "region", "regions": {"ellipse": [5.0, 5.0, 2.0, 1.0]},
        "coefficients": {"in": [0.3]}, "default": [0.1], "restrict": {"anchor_id": ["a"]}}}]), lb, dev)[0]
    np.testing.assert_allclose(off, [0.1, 0.0, 0.3, 0.0])  # row 3: inside the ellipse but anchor b
    off = apply_effects(build_effects([{"name": "scoped_bias", "params": {
        "mechanism": "drift", "scope": "global", "covariate": "time_s", "t_ref_s": 10.0, "default": [0.1, 0.01]}}]),
        lb, dev)[0]
    np.testing.assert_allclose(off, [0.0, 0.1, 0.2, 0.3])
    with pytest.raises(ConfigError, match="needs 2"):
        build_effects([{"name": "scoped_bias", "params": {"mechanism": "drift", "covariate": "time_s", "default": [0.1]}}])
    with pytest.raises(ConfigError, match="needs a covariate"):
        build_effects([{"name": "scoped_bias", "params": {"mechanism": "scale", "default": [0.0, 0.1]}}])
    with pytest.raises(ConfigError, match="strictly increasing"):
        build_effects([{"name": "scoped_bias", "params": {"mechanism": "smooth", "covariate": "x", "knots": [2, 1],
                                                          "default": [0, 0]}}])


def test_grouped_fit_without_shrinkage_is_per_level_least_squares():
    g = np.random.default_rng(0)
    n, L = 3000, 5
    codes = g.integers(0, L, n)
    x = g.uniform(0, 10, n)
    B = np.c_[np.ones(n), x]
    beta = g.normal(0, 1, (L, 2))
    y = np.einsum("nk,nk->n", B, beta[codes]) + g.normal(0, 0.01, n)
    _, betas, counts = grouped_fit(B, y, codes, L, np.arange(n), shrink_rows=0.0)
    for k in range(L):
        m = codes == k
        ols, *_ = np.linalg.lstsq(B[m], y[m], rcond=None)
        np.testing.assert_allclose(betas[k], ols, atol=1e-6)
    assert counts.sum() == n


def test_change_point_scan_is_exact():
    g = np.random.default_rng(4)
    t = np.sort(g.uniform(0, 100, 4000))
    codes = (g.random(4000) < 0.5).astype(np.int64)
    tau = np.array([37.3, 61.8])
    y = np.where(t >= tau[codes], 0.2, 0.0) + g.normal(0, 0.02, 4000)
    got = scan_change_points(t, y, codes, 2, np.arange(4000))
    # a 0.2 m step in 2 cm noise is placed between the neighbouring samples (~0.05 s apart)
    np.testing.assert_allclose(got, tau, atol=0.2)


def test_region_fit_finds_a_box_and_an_ellipse():
    df = walk(5, n_epochs=1500, sessions=1)
    d = design(df)
    h = Hypothesis("offset", "region")
    rows = np.arange(len(df))
    box = (df.tag_x_m.between(3, 7) & df.tag_y_m.between(2, 6)).to_numpy()
    p = fit_hypothesis(h, d, np.where(box, 0.15, 0.0), rows)
    assert p["shape"] == "box" and p["anchor"] is None
    # noise-free: the edges sit between the path's samples, so every row is classified right
    np.testing.assert_allclose(p["box"], [3, 7, 2, 6], atol=0.2)
    np.testing.assert_allclose(predict_hypothesis(h, p, d), np.where(box, 0.15, 0.0), atol=1e-12)
    # an ellipse seen by one anchor, tag positions spread over the room
    g = np.random.default_rng(6)
    df = df.assign(tag_x_m=np.repeat(g.uniform(0.5, 14.5, len(df) // 4), 4), tag_y_m=np.repeat(g.uniform(0.5, 11.5, len(df) // 4), 4))
    d = design(df)
    ell = (((df.tag_x_m - 10) / 2.5) ** 2 + ((df.tag_y_m - 7) / 1.5) ** 2 <= 1) & (df.anchor_id == "A2")
    y = np.where(ell, -0.2, 0.0) + g.normal(0, NOISE, len(df))
    p = fit_hypothesis(h, d, y, rows)
    assert p["shape"] == "ellipse" and p["anchor"] == "A2"
    # the coordinate search settles within a few of its last steps (0.6^6 x 10 % of the room)
    np.testing.assert_allclose(p["ellipse"], [10, 7, 2.5, 1.5], atol=0.3)
    assert p["inside"] == pytest.approx(-0.2, abs=0.01)
    wrong = np.mean((predict_hypothesis(h, p, d) < -0.1) != ell.to_numpy())
    assert wrong < 0.005


def test_select_prefers_the_simpler_of_equals_and_names_rivals():
    df = walk(6)
    d = design(df)
    folds = folds_of(df)
    noise = np.random.default_rng(7).normal(0, NOISE, len(df))
    # a per-anchor offset: drift / step per anchor contain it and do no better -> not rivals
    y = df.anchor_id.map({"A0": 0.1, "A1": -0.1, "A2": 0.05, "A3": 0.0}).to_numpy() + noise
    scores = [cross_validate(h, d, y, folds) for h in enumerate_hypotheses(d)]
    sel = select(scores)
    assert sel["chosen"].hypothesis == Hypothesis("offset", "anchor_id") and not sel["rivals"]
    # two hypotheses with the same prediction and size: rivals (neither contains the other)
    a, b = Hypothesis("offset", "anchor_id"), Hypothesis("offset", "tag_id")
    sa = cross_validate(a, d, y, folds)
    sb = cross_validate(a, d, y, folds)
    sb.hypothesis = b
    sel = select([sa, sb])
    assert len(sel["rivals"]) == 1 and sel["alternatives"][0]["rival"]


def test_combination_of_two_effects_beats_the_composite():
    df = walk(8)
    d = design(df)
    folds = folds_of(df)
    y = (df.anchor_id.map({"A0": 0.1, "A1": -0.1, "A2": 0.05, "A3": 0.0}) + 0.3 * np.exp(-((df.rx_power_dbm + 60) / 4) ** 2)
         ).to_numpy() + np.random.default_rng(9).normal(0, NOISE, len(df))
    lv = next(h for h in enumerate_hypotheses(d) if h.key == "level(rx_power_dbm)@global")
    pair = cross_validate(Combination((Hypothesis("offset", "anchor_id"), lv)), d, y, folds)
    composite = cross_validate(next(h for h in enumerate_hypotheses(d) if h.key == "level(rx_power_dbm)@anchor_id"),
                               d, y, folds)
    assert pair.n_params < composite.n_params
    assert pair.cv_rmse_m <= 1.1 * NOISE
    assert select([pair, composite])["chosen"] is pair


def test_containment_rules():
    off_a, sc_a = Hypothesis("offset", "anchor_id"), Hypothesis("scale", "anchor_id", "true_distance_m")
    assert contains(Hypothesis("drift", "anchor_id", "time_s"), off_a)
    assert contains(Hypothesis("spatial", "anchor_id", "tag_x_m"), sc_a)
    assert contains(sc_a, off_a) and not contains(off_a, sc_a)  # a + k d contains the offset
    assert not contains(Hypothesis("anchor_position", "anchor_id"), off_a)
    assert contains(Hypothesis("smooth", "global", "time_s"), Hypothesis("step", "global", "time_s"))
    assert contains(Hypothesis("spatial", "global", "tag_x_m"), Hypothesis("offset", "region"))
    assert contains(Combination((off_a, sc_a)), sc_a)


def test_encompassing_test_tells_a_step_from_a_drift():
    df = walk(10)
    d = design(df)
    rows = np.arange(len(df))
    y = np.where(df.time_s.to_numpy() % 1000 > 30.0, 0.08, 0.0) + np.random.default_rng(11).normal(0, NOISE, len(df))
    step, drift = Hypothesis("step", "global", "time_in_session_s"), Hypothesis("drift", "global", "time_in_session_s",
                                                                                (("t_ref_s", 0.0),))
    ev = encompassing_test(step, fit_hypothesis(step, d, y, rows), drift, fit_hypothesis(drift, d, y, rows), d, y, rows)
    assert ev[f"F({step.key} | {drift.key})"]["p_value"] < 1e-6  # the step adds to the drift
    assert ev[f"F({drift.key} | {step.key})"]["p_value"] > 1e-3  # the drift adds nothing to the step


def test_a_scale_of_the_simulated_error_runs_in_the_simulator():
    """The loop from the simulator may fit ``scale(simulated_error_m)``: the simulator hands every
    link's own channel-and-detector error to the effects, so the written model runs there."""
    from uwbml.sim.config import SimulationConfig
    from uwbml.sim.simulator import simulate_links

    n = 40
    lb = LinkBatch.from_positions(np.tile([0, 0, 2.0], (n, 1)), np.c_[np.linspace(2, 12, n), np.zeros(n), np.ones(n)],
                                  condition=np.array(["concrete"] * n))
    spec = {"name": "scoped_bias", "params": {"mechanism": "scale", "covariate": "simulated_error_m", "default": [0.0, -0.5]}}
    cfg = SimulationConfig(devices=("dw1000",), effects=(spec,), store_cir=False)
    tab = simulate_links(lb, "dw1000", rng=3, config=cfg).table.to_pandas()
    np.testing.assert_allclose(tab["truth_scoped_bias_m"], -0.5 * tab["truth_toa_error_m"], atol=1e-12)
    np.testing.assert_allclose(tab["measured_distance_m"] - tab["true_distance_m"], 0.5 * tab["truth_toa_error_m"],
                               atol=1e-9)


def test_scores_without_predictions_recompute_them_bit_exact_and_the_basis_cache_is_bounded(monkeypatch):
    import uwbml.diagnosis.hypotheses as H

    df = walk(6)
    d = design(df)
    folds = folds_of(df)
    y = df.anchor_id.map({"A0": 0.1, "A1": -0.1, "A2": 0.05, "A3": 0.0}).to_numpy() + 0.01 * np.sin(np.arange(len(df)))
    lv = next(h for h in enumerate_hypotheses(d) if h.key == "level(rx_power_dbm)@global")
    for h in (lv, Combination((Hypothesis("offset", "anchor_id"), lv))):
        kept = cross_validate(h, d, y, folds)
        lazy = cross_validate(h, d, y, folds, keep_oos=False)
        assert lazy._oos is None and lazy.cv_rmse_m == kept.cv_rmse_m
        np.testing.assert_array_equal(lazy.oos, kept.oos)  # recomputed: the same bits
        assert lazy.recompute is None  # once
    # the cache evicts least recently used bases beyond its budget and recomputes them identically
    monkeypatch.setattr(H, "BASIS_CACHE_BYTES", 1)
    d2 = design(df)
    hyps = [h for h in enumerate_hypotheses(d2) if h.mechanism != "step"][:6]
    first = [h.basis(d2).copy() for h in hyps]
    assert len(d2._cache) == 1 and d2._cache_bytes == next(iter(d2._cache.values())).nbytes
    for h, b in zip(hyps, first, strict=True):
        np.testing.assert_array_equal(h.basis(d2), b)
