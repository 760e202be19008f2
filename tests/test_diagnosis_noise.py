"""The noise floor estimated from the measurements themselves (uwbml.diagnosis.noise)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from uwbml.diagnosis.noise import MAX_GAP_FACTOR, noise_floor


def static_links(sigma=0.03, n=2000, seed=0, bias=None) -> pd.DataFrame:
    """4 static links (tag fixed per session), 10 Hz, a constant systematic error per link."""
    g = np.random.default_rng(seed)
    rows = []
    for s in range(2):
        for a in range(2):
            t = np.arange(n // 4) * 0.1
            off = 0.2 * (s - a) if bias is None else bias
            rows.append(pd.DataFrame(dict(session=f"s{s}", anchor_id=f"A{a}", tag_id="T", device="dw1000", time_s=t,
                                          true_distance_m=5.0 + s + a, measured_distance_m=5.0 + s + a + off
                                          + g.normal(0, sigma, t.size))))
    return pd.concat(rows, ignore_index=True)


def test_consecutive_differences_recover_the_noise_and_ignore_the_offsets():
    nf = noise_floor(static_links())
    # 1996 pairs: the variance estimate has a relative SE of sqrt(2 / 1996) = 3 %, the std 1.6 %;
    # 6 % is more than 3 standard errors.  The per-link offsets (up to 0.2 m) cancel.
    assert nf["method"] == "consecutive differences" and nf["n_pairs"] == 1996
    assert nf["noise_floor_m"] == pytest.approx(0.03, rel=0.06)
    assert nf["robust_m"] == pytest.approx(0.03, rel=0.1)


def test_slow_systematic_change_hardly_counts_and_gaps_are_skipped():
    df = static_links(seed=1)
    # a drift of 0.5 m over 50 s moves 1 mm between consecutive ranges: 0.1 % of the variance
    df["measured_distance_m"] += 0.01 * df["time_s"]
    # a restart after a pause: one jump of 1 m per link, after a gap of 100 intervals
    late = df["time_s"] > 25.0
    df.loc[late, "time_s"] += 10.0
    df.loc[late, "measured_distance_m"] += 1.0
    nf = noise_floor(df)
    assert nf["n_pairs"] == 1996 - 4  # the four pairs across the pause (> MAX_GAP_FACTOR intervals)
    assert MAX_GAP_FACTOR < 100
    assert nf["noise_floor_m"] == pytest.approx(0.03, rel=0.06)


def test_repeats_of_the_same_geometry_without_time():
    df = static_links(sigma=0.05, seed=2).drop(columns=["time_s"])
    df["tag_x_m"], df["tag_y_m"] = df["true_distance_m"], 0.0
    nf = noise_floor(df)
    assert nf["method"] == "repeats of the same geometry"
    assert nf["noise_floor_m"] == pytest.approx(0.05, rel=0.06)


def test_too_few_pairs_is_nan_not_a_guess():
    nf = noise_floor(static_links(n=20))  # 16 pairs, and 16 degrees of freedom of repeats
    assert np.isnan(nf["noise_floor_m"]) and nf["method"] == "repeats of the same geometry"
    with pytest.raises(ValueError, match="shape"):
        noise_floor(static_links(), residual=np.zeros(3))
