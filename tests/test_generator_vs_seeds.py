"""The generator's statistics against the seeds' measurements (frozen configs, fixed seeds).

Thesis Table 3.3 (P2): ranging error after P2's linear calibration on the P2 line.
Bands (issue 2): mean within 0.05 m, std within a factor 1.5.  Repeats of a static
link share its channel, so the sample is effectively the 10 distances x 100 positions:
the standard error of the simulated mean is 0.3 m / sqrt(1000) = 1 cm in the widest
case (human body) and < 0.5 cm in LOS, so the bands test the model, not the dice.

Which checks validate and which only confirm a fit (markers ``fit_target`` / ``held_out``;
``pytest -m held_out tests/test_generator_vs_seeds.py`` runs the validation alone):

* fit targets (experiments/calibrate_obstacles.py fitted the obstacle, processing-gain and
  detector parameters to thesis Table 3.3 and the office K-factor to P3 Table 3's peaks, delays
  and spreads): the Table 3.3 means and spreads, NLOS above LOS, the P3 Table 3 CIR statistics
  and their ordering, and the Table 3.3 spread band over 30 further seeds (late detections);
* held out (never fitted): the 3db's NLOS rows of Table 3.3 predicted by a fit on the DW1000's rows
  only (configs/calibration/table33_holdout.json; means carry over, spreads do not), the 3db's
  error quantiles against P2 Table VII's distributions (LOS and every IQR agree; the NLOS medians
  do not, because Table VII's larger campaign has half of Table 3.3's bias), devices
  differing in one scene (metal, TDSR: not in the fit), the
  P3 Table 3 CIR energy, the P3 Table 2 obstacle medians, and P3's "half of the NLOS errors
  under 15 cm".  Agreement there is evidence; on the fit targets it is only a consistency check.
"""

from __future__ import annotations

import numpy as np
import pytest

from uwbml.evaluation.campaigns import error_stats, p2_errors
from uwbml.evaluation.reference import THESIS_TABLE_3_3

CASES = [(dev, cond) for dev in ("dw1000", "3db") for cond in ("los", "drywall", "concrete", "human")]

#: known shortfall, kept visible: behind drywall the thesis measured ranges *shorter* than in
#: LOS after calibration (DW1000 -0.01 m, 3db -0.04 m). No mechanism of the model shortens a
#: range behind a slab (excess delay >= 0, weaker signal -> later leading edge), and the extra
#: spread behind drywall (DW1000 0.09 m vs 0.05 m in LOS) comes from the slab's excess-delay
#: spread, which lifts the mean: the calibration fits the drywall spread only, and both chips
#: land at about +0.06 m.
MEAN_SHORTFALL = {
    ("dw1000", "drywall"): "no mechanism for the negative drywall bias of Table 3.3 (sim ~+0.06 m)",
    ("3db", "drywall"): "no mechanism for the negative drywall bias of Table 3.3 (sim ~+0.06 m)",
}


@pytest.fixture(scope="module")
def p2_stats():
    out = {}
    for i, (dev, cond) in enumerate(CASES):
        out[dev, cond] = error_stats(p2_errors(dev, cond, seed=500 + i, n_positions=100, repeats=2))
    return out


def _cases(shortfall):
    return [pytest.param(*c, marks=pytest.mark.xfail(reason=shortfall[c], strict=True)) if c in shortfall else c for c in CASES]


@pytest.mark.fit_target
@pytest.mark.parametrize(("dev", "cond"), _cases(MEAN_SHORTFALL))
def test_mean_error_matches_thesis_table_3_3(p2_stats, dev, cond):
    mean = p2_stats[dev, cond][0]
    ref_mean = THESIS_TABLE_3_3[dev][cond][0]
    assert abs(mean - ref_mean) <= 0.05, f"{dev} {cond}: mean {mean:.3f} vs thesis {ref_mean:.2f}"


@pytest.mark.fit_target
@pytest.mark.parametrize(("dev", "cond"), CASES)
def test_error_spread_matches_thesis_table_3_3(p2_stats, dev, cond):
    std = p2_stats[dev, cond][1]
    ref_std = THESIS_TABLE_3_3[dev][cond][1]
    assert ref_std / 1.5 <= std <= ref_std * 1.5, f"{dev} {cond}: std {std:.3f} vs thesis {ref_std:.2f}"


@pytest.mark.fit_target
def test_nlos_errors_exceed_los_and_hard_nlos_is_positive(p2_stats):
    for dev in ("dw1000", "3db"):
        assert p2_stats[dev, "concrete"][0] > p2_stats[dev, "los"][0] + 0.3
        assert p2_stats[dev, "human"][0] > p2_stats[dev, "los"][0] + 0.2
        assert p2_stats[dev, "human"][1] > p2_stats[dev, "los"][1]


@pytest.mark.held_out
def test_same_scene_different_devices_give_different_errors():
    """P3 Table 2 spirit: identical links, different chips, different error distributions."""
    from scipy.stats import ks_2samp

    # the same 1000 independent links (one measurement each) through each chip
    errs = {dev: p2_errors(dev, "metal", seed=900, n_positions=100, repeats=1, calibrate=False) for dev in ("dw1000", "3db", "tdsr")}
    for a, b in (("dw1000", "3db"), ("dw1000", "tdsr"), ("3db", "tdsr")):
        # p < 1e-3 on 1000 vs 1000 samples: the distributions differ, not just the draws
        assert ks_2samp(errs[a], errs[b]).pvalue < 1e-3, (a, b)


# ---- Table 3.3 split by device: fit the obstacles on the DW1000, predict the 3db -----------------
#: what a DW1000-only fit does not carry over to the 3db (measured on the record's parameters)
HOLDOUT_SHORTFALL = {
    ("drywall", "mean"): "no mechanism for the negative drywall bias (the DW1000 fit is spread-only there): "
                         "3db +0.18 m vs -0.04",
    ("concrete", "std"): "the 3db's NLOS spread is set by its detection threshold, which only 3db NLOS rows "
                         "constrain: 0.090-0.092 m over 5 seeds vs the band's 0.093 (Table 3.3: 0.14)",
    ("human", "std"): "the same: 3db behind a body 0.16 m vs the band's 0.21 (Table 3.3: 0.32)",
}


@pytest.fixture(scope="module")
def holdout_3db():
    """3db NLOS errors with the parameters of the held-out fit (configs/calibration/table33_holdout.json:
    `python experiments/calibrate_obstacles.py --out DIR --fit-devices dw1000 --start neutral
    --p3-fit-devices dw3000 3db --holdout-record`): materials fitted on the DW1000's rows of Table 3.3
    only and the K-factor on P3 Table 3's DW3000 and 3db rows, from
    neutral starts, the 3db's gain on its LOS row only and its threshold at the DW1000 manual's NTM."""
    import json

    from uwbml.channel.obstacles import Material, load_materials
    from uwbml.devices import get_device
    from uwbml.paths import config_dir

    rec = json.loads((config_dir("calibration") / "table33_holdout.json").read_text())
    assert rec["fit_devices"] == ["dw1000"] and rec["start"] == "neutral" and not rec["quick"]
    assert rec["p3_fit_devices"] == ["dw3000", "3db"]
    par = rec["parameters"]
    mats = dict(load_materials())
    mats.update({k: Material.model_validate(v) for k, v in par["materials"].items()})
    dev = get_device("3db")
    p = par["devices"]["3db"]
    dev = dev.model_copy(update={
        "link": dev.link.model_copy(update={"processing_gain_db": p["link.processing_gain_db"]}),
        "toa": dev.toa.model_copy(update={"noise_threshold_multiple": p["toa.noise_threshold_multiple"]})})
    # seeds the fit never used (it used 1000-1001 and its own evaluation 7000-7031)
    return {c: error_stats(p2_errors(dev, c, seed=800 + i, n_positions=300, repeats=2, materials=mats, k0_db=par["k0_db"]))
            for i, c in enumerate(("drywall", "concrete", "human"))}


def _holdout_cases():
    return [pytest.param(c, w, marks=pytest.mark.xfail(reason=HOLDOUT_SHORTFALL[c, w], strict=True))
            if (c, w) in HOLDOUT_SHORTFALL else (c, w) for c in ("drywall", "concrete", "human") for w in ("mean", "std")]


@pytest.mark.held_out
@pytest.mark.parametrize(("cond", "what"), _holdout_cases())
def test_3db_nlos_predicted_from_a_dw1000_only_fit(holdout_3db, cond, what):
    m, sd, _ = holdout_3db[cond]
    ref_m, ref_sd, _ = THESIS_TABLE_3_3["3db"][cond]
    if what == "mean":
        assert abs(m - ref_m) <= 0.05, f"3db {cond}: mean {m:.3f} vs thesis {ref_m:.2f}"
    else:
        assert ref_sd / 1.5 <= sd <= ref_sd * 1.5, f"3db {cond}: std {sd:.3f} vs thesis {ref_sd:.2f}"


# ---- P2 Table VII: the 3db error distributions of a larger campaign ----------------------------
#: bands fixed before the comparison: the median within 0.1 m (twice Table 3.3's mean band: Table VII
#: pools more locations and walls of 25.5-67.5 cm) and the IQR within Table 3.3's spread factor 1.5
VII_MEDIAN_BAND_M, VII_IQR_FACTOR = 0.1, 1.5
VII_SHORTFALL = {
    "drywall": "no mechanism for the negative drywall bias: simulated median +0.06 m vs Table VII -0.04",
    "concrete": "Table VII's pooled campaign has about half of Table 3.3's bias (its mean 0.28 m vs Table 3.3's "
                "0.46 for the same device), and the simulator is fitted to Table 3.3: median 0.46 vs 0.26 m",
    "human": "the same: Table VII mean 0.25 m vs Table 3.3's 0.55; simulated median 0.60 vs 0.18 m",
}


@pytest.fixture(scope="module")
def p2_3db_quantiles():
    return {c: np.quantile(p2_errors("3db", c, seed=820 + i, n_positions=300, repeats=2), [0.25, 0.5, 0.75])
            for i, c in enumerate(("los", "drywall", "concrete", "human"))}


def _vii_cases():
    out = []
    for c in ("los", "drywall", "concrete", "human"):
        out.append(pytest.param(c, "median", marks=pytest.mark.xfail(reason=VII_SHORTFALL[c], strict=True))
                   if c in VII_SHORTFALL else (c, "median"))
        out.append((c, "iqr"))
    return out


@pytest.mark.held_out
@pytest.mark.parametrize(("cond", "what"), _vii_cases())
def test_3db_errors_against_p2_table_vii(p2_3db_quantiles, cond, what):
    from uwbml.sim.empirical import error_distribution

    q25, q50, q75 = p2_3db_quantiles[cond]
    r25, r50, r75 = error_distribution(cond).ppf([0.25, 0.5, 0.75])
    if what == "median":
        assert abs(q50 - r50) <= VII_MEDIAN_BAND_M, f"{cond}: median {q50:.3f} vs Table VII {r50:.3f}"
    else:
        iqr, ref = q75 - q25, r75 - r25
        assert ref / VII_IQR_FACTOR <= iqr <= ref * VII_IQR_FACTOR, f"{cond}: IQR {iqr:.3f} vs Table VII {ref:.3f}"


# ---- P3 Table 3: CIR statistics ------------------------------------------------------------
P3_DEVICES = ("dw3000", "3db", "tdsr")


@pytest.fixture(scope="module")
def p3_stats():
    from uwbml.evaluation.campaigns import p3_cir_stats

    return {d: p3_cir_stats(d, seed=700 + i, n_positions=24, repeats=2) for i, d in enumerate(P3_DEVICES)}


@pytest.mark.fit_target
@pytest.mark.parametrize("stat", ["n_peaks", "first_last_ns", "med_ns", "rms_ns"])
def test_cir_statistics_within_factor_2_of_p3_table_3(p3_stats, stat):
    from uwbml.evaluation.reference import P3_TABLE_3

    for d in P3_DEVICES:
        sim, ref = p3_stats[d][stat], P3_TABLE_3[d][stat]
        assert ref / 2 <= sim <= ref * 2, f"{d} {stat}: {sim:.2f} vs P3 {ref}"


@pytest.mark.held_out
def test_tdsr_cir_statistics_from_a_k_factor_fitted_without_it():
    # the office K-factor of the held-out record was fitted on P3 Table 3's DW3000 and 3db rows only
    # (`--p3-fit-devices dw3000 3db`); the TDSR's row is predicted, within the same factor 2 as the fit
    # targets, on seeds the fit never used (it used 2000-2002)
    import json

    from uwbml.evaluation.campaigns import p3_cir_stats
    from uwbml.evaluation.reference import P3_TABLE_3
    from uwbml.paths import config_dir

    rec = json.loads((config_dir("calibration") / "table33_holdout.json").read_text())
    assert "tdsr" not in rec["p3_fit_devices"]
    st = p3_cir_stats("tdsr", seed=2700, n_positions=24, repeats=2, k0_db=rec["parameters"]["k0_db"])
    for stat in ("n_peaks", "first_last_ns", "med_ns", "rms_ns"):
        ref = P3_TABLE_3["tdsr"][stat]
        assert ref / 2 <= st[stat] <= ref * 2, f"tdsr {stat}: {st[stat]:.2f} vs P3 {ref}"


@pytest.mark.fit_target
def test_cir_statistics_ordering_matches_p3(p3_stats):
    s = p3_stats
    # RMS delay spread: P3 orders DW3000 > 3db > TDSR; the TDSR (17 ns after the TOA) is the
    # shortest in every delay statistic (its N_p, 3.4, ties the 3db's instead of P3's 2).  (First-to-last delay: P3 has 3db 24.4 > DW3000 11.2 ns;
    # the simulation puts them level, ~16 ns each, so no order is asserted between them.)
    assert s["dw3000"]["rms_ns"] > s["3db"]["rms_ns"] > s["tdsr"]["rms_ns"]
    for stat in ("first_last_ns", "med_ns", "rms_ns"):
        assert s["tdsr"][stat] == min(s[d][stat] for d in P3_DEVICES), stat
    assert 14 <= s["tdsr"]["effective_length_ns"] <= 20  # P3: ~17 ns
    assert 250 <= s["dw3000"]["effective_length_ns"] <= 300  # P3: 278 ns
    assert 115 <= s["3db"]["effective_length_ns"] <= 135  # P3: 125 ns


@pytest.mark.fit_target
@pytest.mark.xfail(strict=True, reason="the simulated 3db shows fewer significant peaks than the DW3000 (P3: 5 vs 3)")
def test_3db_has_the_most_significant_peaks(p3_stats):
    assert p3_stats["3db"]["n_peaks"] > p3_stats["dw3000"]["n_peaks"]


@pytest.mark.held_out
@pytest.mark.xfail(strict=True, reason="P3's energy is relative to the campaign's global maximum; ours is 10-30x lower")
def test_cir_energy_within_factor_2_of_p3(p3_stats):
    from uwbml.evaluation.reference import P3_TABLE_3

    for d in P3_DEVICES:
        assert P3_TABLE_3[d]["energy"] / 2 <= p3_stats[d]["energy"] <= P3_TABLE_3[d]["energy"] * 2


# ---- P3 sec. 5.1 / Table 2: mixed obstacles ---------------------------------------------------
@pytest.fixture(scope="module")
def p3_mixed_errors():
    from uwbml.evaluation.campaigns import p3_mixed_links
    from uwbml.sim.config import SimulationConfig
    from uwbml.sim.simulator import simulate_links

    t = simulate_links(p3_mixed_links(40, seed=3), "dw3000", 3, repeats=2, config=SimulationConfig(store_cir=False)).table.to_pandas()
    return t["condition"].to_numpy(), (t["measured_distance_m"] - t["true_distance_m"]).to_numpy()


@pytest.mark.held_out
def test_obstacle_medians_follow_p3_table_2(p3_mixed_errors):
    """DW3000 medians per obstacle (raw errors, as P3): pillar > TV/fridge > door ~ half wall.

    P3's medians come from one location per obstacle, so the band is wide: 0.2 m."""
    from uwbml.evaluation.reference import P3_TABLE_2

    cond, e = p3_mixed_errors
    med = {c: np.median(e[cond == c]) for c in np.unique(cond)}
    p3 = P3_TABLE_2["dw3000"]
    assert med["concrete"] > med["metal"] > max(med["wood"], med["drywall"])
    assert abs(med["concrete"] - p3["pillar"]) < 0.2
    assert abs(med["metal"] - 0.5 * (p3["tv_screen"] + p3["fridge"])) < 0.2
    assert abs(med["wood"] - p3["door"]) < 0.2
    assert abs(med["drywall"] - p3["half_wall"]) < 0.2
    assert abs(med["los"] - p3["los"]) < 0.1


@pytest.mark.xfail(
    strict=True,
    reason="P3 does not publish its obstacle shares; with the Table 2 obstacles at equal shares the "
    "DW3000 keeps 40 % of NLOS errors under 0.15 m (P3: >= 50 %); that needs >= ~55 % soft obstacles",
)
@pytest.mark.held_out
def test_half_of_p3_nlos_errors_under_15_cm(p3_mixed_errors):
    cond, e = p3_mixed_errors
    assert np.mean(np.abs(e[cond != "los"]) < 0.15) >= 0.5


@pytest.mark.fit_target
def test_no_seed_dependent_late_detections_behind_concrete():
    # issue 19: with a 60 ns back-search the 3db locked onto a late cluster stronger than the
    # wall-attenuated first path in 2 of 30 seeds (8-32 m errors, std out of the Table 3.3 band).
    # Over 30 seeds of the P2 concrete line (1000 links each, uncalibrated: the LOS calibration is a
    # near-unit line and does not change the spread), every seed's spread stays in the band
    # and no range is more than 1 m from its seed's median (measured: 100 ns std 0.135-0.146 m, worst
    # 0.74 m; 60 ns std 0.136-0.312 m, worst 8.90 m: the test fails on the old window)
    ref_std = THESIS_TABLE_3_3["3db"]["concrete"][1]
    stds, worst = [], []
    for seed in range(30):
        e = p2_errors("3db", "concrete", seed=3000 + seed, n_positions=100, repeats=1, calibrate=False)
        stds.append(float(np.std(e)))
        worst.append(float(np.max(np.abs(e - np.median(e)))))
    print(f"std {min(stds):.3f}-{max(stds):.3f} m, worst deviation {max(worst):.2f} m")
    assert ref_std / 1.5 <= min(stds) and max(stds) <= ref_std * 1.5
    assert max(worst) < 1.0
