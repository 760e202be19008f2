"""Tests of uwbml.diagnosis.structure: ranking covariates that explain the residual."""

from __future__ import annotations

import time

import numpy as np
import pandas as pd
import pytest
from conftest import require_data
from sklearn.model_selection import KFold

from uwbml.diagnosis import rank_covariates
from uwbml.diagnosis.structure import MIN_R2, _codes, _oos_r2, _oos_r2_many, _variants

NOISE_STD_M = 0.05
ANCHOR_OFFSET_M = {"A0": 0.15, "A1": -0.15, "A2": 0.05, "A3": -0.05}
N_SESSIONS = 12
ROWS_PER_SESSION = 400
SESSION_OFFSET_STD_M = 0.3


def _synthetic(seed: int = 7, *, session_offset: bool = False) -> pd.DataFrame:
    """Residual = level-dependent bias(rx_power_dbm) + anchor offset + noise.

    The level bias spans +-0.2 m (a dip around -85 dBm), the anchor offsets +-0.15 m
    and the white noise 0.05 m, so each true covariate alone carries ~30-60 % of the
    residual variance while the noise covariates carry none.
    """
    rng = np.random.default_rng(seed)
    n = N_SESSIONS * ROWS_PER_SESSION
    session = np.repeat([f"s{i:02d}" for i in range(N_SESSIONS)], ROWS_PER_SESSION)
    anchor = rng.choice(list(ANCHOR_OFFSET_M), size=n)
    rx = rng.uniform(-100.0, -70.0, size=n)
    true = rng.uniform(1.0, 30.0, size=n)
    err = (
        0.2 * np.cos(2 * np.pi * (rx + 85.0) / 30.0)
        + pd.Series(anchor).map(ANCHOR_OFFSET_M).to_numpy()
    )
    err += rng.normal(0.0, NOISE_STD_M, size=n)
    if session_offset:
        err += np.repeat(rng.normal(0.0, SESSION_OFFSET_STD_M, N_SESSIONS), ROWS_PER_SESSION)
    return pd.DataFrame(
        {
            "session": session,
            "anchor_id": anchor,
            "true_distance_m": true,
            "measured_distance_m": true + err,
            "rx_power_dbm": rx,
            "noise_num": rng.normal(size=n),
            "noise_cat": rng.choice(list("abcdefgh"), size=n),
            "row_index": np.arange(n, dtype=float),
        }
    )


def test_true_covariates_rank_top_and_noise_does_not_explain():
    out = rank_covariates(_synthetic(), rng=0)
    assert list(out.columns) == [
        "covariate", "kind", "r2_oos", "null_mean", "null_p95", "p_value", "n_rows", "explains"
    ]  # fmt: skip
    assert set(out["covariate"].iloc[:2]) == {"rx_power_dbm", "anchor_id"}
    flagged = out.set_index("covariate")
    assert flagged.loc["rx_power_dbm", "explains"] and flagged.loc["anchor_id", "explains"]
    assert flagged.loc["rx_power_dbm", "kind"] == "numeric"
    assert flagged.loc["anchor_id", "kind"] == "categorical"
    # analytic shares: var(level bias) = 0.02, var(anchor) = 0.0125, noise 0.0025;
    # total 0.035 -> 0.57 and 0.36.  +-0.1 covers binning loss and sampling error.
    assert flagged.loc["rx_power_dbm", "r2_oos"] == pytest.approx(0.57, abs=0.1)
    assert flagged.loc["anchor_id", "r2_oos"] == pytest.approx(0.36, abs=0.1)
    for noise in ("noise_num", "noise_cat", "true_distance_m", "row_index", "session"):
        assert not flagged.loc[noise, "explains"], noise
        assert flagged.loc[noise, "r2_oos"] < MIN_R2, noise
    assert flagged.loc["rx_power_dbm", "p_value"] == 0.0
    assert out["r2_oos"].is_monotonic_decreasing
    assert out.attrs["groups"] == "session"
    assert "measured_distance_m" in out.attrs["excluded"]
    assert "range_error_m" not in set(out["covariate"])


def test_deterministic_for_fixed_rng_and_subsample():
    df = _synthetic()
    a = rank_covariates(df, rng=3, max_rows=1500, n_permutations=5)
    b = rank_covariates(df, rng=3, max_rows=1500, n_permutations=5)
    pd.testing.assert_frame_equal(a, b)
    assert a.attrs["n_rows"] == 1500


def test_row_identifier_does_not_explain_under_group_cv():
    # a strong per-session offset: a row index tells sessions apart, so under
    # random-row CV it would "explain" the offset; grouped by session it cannot
    df = _synthetic(session_offset=True)
    out = rank_covariates(df, rng=0).set_index("covariate")
    assert not out.loc["row_index", "explains"]
    assert out.loc["row_index", "r2_oos"] < MIN_R2

    # the same binned model under plain random KFold (what must not be used) is fooled
    y = df["measured_distance_m"].to_numpy() - df["true_distance_m"].to_numpy()
    folds = []
    for tr, te in KFold(5, shuffle=True, random_state=0).split(y):
        train = np.zeros(len(y), dtype=bool)
        train[tr] = True
        folds.append((train, te))
    codes = [_codes(df["row_index"], "numeric", train) for train, _ in folds]
    assert _oos_r2(codes, y, folds, None) > 0.3


def test_single_session_falls_back_to_tag_geometry():
    rng = np.random.default_rng(1)
    n = 2000
    tag_z = rng.choice([0.5, 1.0, 1.5, 2.0, 2.5], size=n)
    tag_x = rng.choice(np.arange(10.0), size=n)
    true = np.hypot(tag_x - 0.0, 3.0)
    err = 0.3 * (tag_z - 1.5) + rng.normal(0, NOISE_STD_M, n)
    df = pd.DataFrame(
        {
            "session": "only",
            "anchor_id": "A0",
            "anchor_x_m": 0.0,
            "anchor_y_m": 3.0,
            "anchor_z_m": 1.0,
            "tag_x_m": tag_x,
            "tag_y_m": 0.0,
            "tag_z_m": tag_z,
            "true_distance_m": true,
            "measured_distance_m": true + err,
        }
    )
    out = rank_covariates(df, n_permutations=5)
    assert out.attrs["groups"] == "tag geometry"
    assert out["covariate"].iloc[0] in {"tag_z_m", "height_diff_m", "elevation_deg"}
    assert out["explains"].iloc[0]


def test_missing_residual_raises():
    df = _synthetic().drop(columns="measured_distance_m")
    with pytest.raises(ValueError, match="residual column 'range_error_m' is not in the frame"):
        rank_covariates(df)


def test_all_nan_residual_raises():
    df = _synthetic().assign(true_distance_m=np.nan)
    with pytest.raises(ValueError, match="is all NaN"):
        rank_covariates(df)


def test_fewer_than_two_groups_raises():
    df = pd.DataFrame(
        {
            "session": "one",
            "anchor_id": "A0",
            "true_distance_m": 5.0,
            "measured_distance_m": 5.0 + np.random.default_rng(0).normal(0, 0.1, 50),
            "rx_power_dbm": np.linspace(-90, -80, 50),
        }
    )
    with pytest.raises(ValueError, match="at least 2 cross-validation groups"):
        rank_covariates(df)


def test_bad_parameters_raise():
    with pytest.raises(ValueError, match="n_splits >= 2"):
        rank_covariates(_synthetic(), n_splits=1)


# ---- the published Kolakowski 2018 data -------------------------------------------
def test_kolakowski2018_smoke():
    require_data("kolakowski2018", what="Kolakowski 2018 data")
    from uwbml.io.importers import read_kolakowski2018

    start = time.perf_counter()
    df = read_kolakowski2018().frame
    out = rank_covariates(df, max_rows=2000, n_permutations=10, rng=0)
    assert time.perf_counter() - start < 20.0
    top3 = set(out["covariate"].iloc[:3])
    assert top3 & {"condition", "power_diff_db"}, out.head()
    assert out["explains"].iloc[0]
    # the DW1000 logs carry copies of the measured range; they must not be candidates
    assert {"diag.Dist", "diag.DistScal", "diag.ToF"} <= set(out.attrs["excluded"])


# ---- structure beyond one covariate (issue 13, item 1) ----------------------------------


def _walk_frame(seed: int = 3):
    """A tag walking through a 15 x 12 m room, 4 anchors, 4 sessions: see test_diagnosis_hypotheses."""
    from test_diagnosis_hypotheses import walk

    return walk(seed, n_epochs=400, sessions=4)


def _ranked(df, offset):
    from uwbml.diagnosis import rank_structure

    return rank_structure(df.assign(measured_distance_m=df.measured_distance_m + offset), groups=None, rng=0,
                          n_permutations=20).set_index(["structure", "covariate", "by"])


def test_interaction_only_effect_ranks_above_noise():
    df = _walk_frame()
    # per-anchor range scale with opposite signs, about each anchor's mean distance: neither the
    # anchor alone (mean 0 per anchor) nor the distance alone (opposite trends) explains it
    k = df.anchor_id.map({"A0": 0.02, "A1": -0.02, "A2": 0.02, "A3": -0.02}).to_numpy()
    d = df.true_distance_m.to_numpy()
    r = _ranked(df, k * (d - df.groupby("anchor_id").true_distance_m.transform("mean").to_numpy()))
    inter = r.loc[("interaction", "true_distance_m", "anchor_id")]
    assert inter["explains"] and inter["r2_oos"] > 0.3
    assert inter["gain_over_parts"] > 0.2
    assert r.loc[("covariate", "true_distance_m", ""), "r2_oos"] < inter["r2_oos"] - 0.2
    # nothing explains on pure noise (20 permutations: a null row passes its 95th percentile with
    # probability ~5 %, and must also beat its parts)
    null = _ranked(df, 0.0)
    assert not null[null["explains"]].index.get_level_values(0).isin(["interaction", "spatial"]).any()


def test_spatial_and_change_point_structure():
    df = _walk_frame(4)
    # tag positions spread over the room (a walk visits a region at a few times only, which a
    # change point in time then explains as well)
    g = np.random.default_rng(5)
    m = len(df) // 4
    df = df.assign(tag_x_m=np.repeat(g.uniform(0.5, 14.5, m), 4), tag_y_m=np.repeat(g.uniform(0.5, 11.5, m), 4))
    disc = ((df.tag_x_m - 5) ** 2 + (df.tag_y_m - 4) ** 2 < 4.0).to_numpy()
    assert 0.05 < disc.mean() < 0.5
    r = _ranked(df, np.where(disc, 0.1, 0.0))
    sp = r.loc[("spatial", "tag_x_m,tag_y_m", "")]
    assert sp["explains"] and sp["r2_oos"] > 0.3 and sp["gain_over_parts"] > 0.05
    # one anchor's delay changes 20 s into every session: a change point per anchor in session time
    t_in = df.time_s.to_numpy() % 1000.0
    r = _ranked(df, np.where((df.anchor_id == "A2").to_numpy() & (t_in > 20.0), 0.12, 0.0))
    cp = r.loc[("change_point", "time_in_session_s", "anchor_id")]
    assert cp["explains"] and cp["gain_over_parts"] > 0.05


def test_permutation_nulls_at_once_equal_one_by_one_bit_for_bit():
    # the batched null (_oos_r2_many) must give each permutation exactly _oos_r2's value
    rng = np.random.default_rng(3)
    n = 1500
    c = rng.integers(0, 9, n)
    y = rng.normal(size=n) + 0.3 * (c == 2)
    folds = []
    for tr, te in KFold(5, shuffle=True, random_state=0).split(y):
        train = np.zeros(n, bool)
        train[tr] = True
        folds.append((train, te))
    codes = [(c, 11) for _ in folds]  # two codes never used: empty bins
    perms = [rng.permutation(n) for _ in range(20)]
    one_by_one = [_oos_r2(codes, y, folds, None)] + [_oos_r2(codes, y, folds, p) for p in perms]
    at_once = _oos_r2_many(_variants(codes, perms), y, folds)
    assert at_once.tolist() == one_by_one
    assert one_by_one[0] > np.quantile(one_by_one[1:], 0.95)  # the code-2 offset is found, the nulls are not
