"""The empirical error mode: P2 TABLE VII distributions (uwbml.sim.empirical)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate

from uwbml.errors import ConfigError, SimulationError
from uwbml.sim import empirical as emp


@pytest.fixture(scope="module")
def table():
    return emp.load_error_table()


def test_table_holds_p2_table_vii(table):
    assert table.available == ["concrete", "drywall", "human", "los"]
    c = table.conditions
    assert (c["los"].gaussian.mean, c["los"].gaussian.std) == (0.004, 0.071)
    assert (c["drywall"].gaussian.mean, c["drywall"].gaussian.std) == (-0.043, 0.092)
    assert c["concrete"].burr.model_dump() == {"c": 9.64, "d": 0.98, "loc": -0.46, "scale": 0.72}
    assert c["concrete"].lognormal.model_dump() == {"s": 0.17, "loc": -0.53, "scale": 0.81}
    assert c["human"].burr.model_dump() == {"c": 32.84, "d": 0.24, "loc": -1.63, "scale": 1.66}
    assert c["human"].lognormal.model_dump() == {"s": 0.44, "loc": -0.30, "scale": 0.50}


def eq11(x, mu, sigma):
    return 1 / (sigma * np.sqrt(2 * np.pi)) * np.exp(-0.5 * ((x - mu) / sigma) ** 2)


def eq12(x, c, d, mu, sigma):
    """P2 eq. (12) as printed: c d y^(c-1) / (1 + y^c)^(d+1), y = (x - mu) / sigma."""
    y = (x - mu) / sigma
    return c * d * y ** (c - 1) / (1 + y**c) ** (d + 1)


def eq13(x, s, mu, sigma):
    """P2 eq. (13) as printed: exp(-ln^2((x - mu) / sigma) / (2 s^2)) / (s (x - mu) sqrt(2 pi))."""
    return np.exp(-(np.log((x - mu) / sigma) ** 2) / (2 * s**2)) / (
        s * (x - mu) * np.sqrt(2 * np.pi)
    )


@pytest.mark.parametrize("condition", ["concrete", "human"])
def test_scipy_parametrisation_matches_paper_pdfs(table, condition):
    fits = table.conditions[condition]
    b, ln = fits.burr, fits.lognormal
    x_b = b.loc + b.scale * np.linspace(0.05, 3.0, 200)
    # eq. (12) is the density of the standardised variable; scipy's includes the 1/sigma Jacobian
    np.testing.assert_allclose(
        emp.error_distribution(condition, family="burr").pdf(x_b) * b.scale,
        eq12(x_b, b.c, b.d, b.loc, b.scale),
        rtol=1e-10,
    )
    x_l = ln.loc + ln.scale * np.linspace(0.05, 4.0, 200)
    np.testing.assert_allclose(
        emp.error_distribution(condition, family="lognormal").pdf(x_l),
        eq13(x_l, ln.s, ln.loc, ln.scale),
        rtol=1e-10,
    )
    # and the scipy densities are normalised (so eq. (12) really needs the 1/sigma)
    for fam in ("burr", "lognormal"):
        dist = emp.error_distribution(condition, family=fam)
        total, _ = integrate.quad(dist.pdf, dist.support()[0], np.inf, limit=200)
        np.testing.assert_allclose(total, 1.0, rtol=1e-6)


def test_gaussian_matches_eq11(table):
    g = table.conditions["los"].gaussian
    x = np.linspace(-0.3, 0.3, 50)
    np.testing.assert_allclose(
        emp.error_distribution("los").pdf(x), eq11(x, g.mean, g.std), rtol=1e-12
    )


# Sample moments against the analytic ones.  With n draws, SE(mean) = sigma / sqrt(n) and
# SE(std) ~ sigma sqrt((kurtosis_excess + 2) / (4 n)) (delta method; the Burr XII fits have
# finite 4th moments since c d > 4: 9.4 for concrete, 7.9 for human).  Tolerance: 5 SE.
#
# For comparison only (different data: the P2 ranging experiment, thesis Table 3.3, 3db Access):
# concrete mean 0.46 m, std 0.14 m; human mean 0.55 m, std 0.32 m; LOS 0.02 / 0.07; drywall
# -0.04 / 0.08.  The TABLE VII fits to the augmented TABLE VI data give concrete Burr mean
# 0.276 m / std 0.143 m (log-normal 0.292 / 0.141) and human Burr 0.254 / 0.293 (log-normal
# 0.251 / 0.255): similar spreads, lower means than the single-room experiment.
N_DRAW = 200_000


@pytest.mark.parametrize(
    ("condition", "family"),
    [
        ("los", "burr"),
        ("drywall", "burr"),
        ("concrete", "burr"),
        ("concrete", "lognormal"),
        ("human", "burr"),
        ("human", "lognormal"),
    ],
)
def test_sample_moments_match_analytic(condition, family):
    dist = emp.error_distribution(condition, family=family)
    mean, var, kurt = (float(v) for v in dist.stats(moments="mvk"))
    sd = np.sqrt(var)
    x = emp.draw_range_errors(np.full(N_DRAW, condition), rng=2024, family=family)
    se_mean = sd / np.sqrt(N_DRAW)
    se_sd = sd * np.sqrt((kurt + 2) / (4 * N_DRAW))
    assert abs(x.mean() - mean) < 5 * se_mean
    assert abs(x.std() - sd) < 5 * se_sd


def test_draws_are_vectorised_by_condition():
    cond = np.array(["los", "human", "concrete", "drywall"] * 20000)
    x = emp.draw_range_errors(cond, rng=1)
    assert x.shape == cond.shape
    # concrete Burr XII has support x >= loc = -0.46 m; human x >= -1.63 m
    assert x[cond == "concrete"].min() >= -0.46 and x[cond == "human"].min() >= -1.63
    # each group's mean within 5 SE of its own distribution (SE = sd / sqrt(20000))
    for c in ("los", "human", "concrete", "drywall"):
        d = emp.error_distribution(c)
        assert abs(x[cond == c].mean() - d.mean()) < 5 * d.std() / np.sqrt(20000)
    np.testing.assert_array_equal(x, emp.draw_range_errors(cond, rng=1))


def test_lognormal_family_changes_only_hard_nlos():
    cond = np.array(["los", "concrete"])
    a = emp.draw_range_errors(cond, rng=np.random.default_rng(5), family="burr")
    b = emp.draw_range_errors(cond, rng=np.random.default_rng(5), family="lognormal")
    assert a[0] == b[0] and a[1] != b[1]


def test_errors():
    with pytest.raises(
        SimulationError,
        match="condition 'metal'.*available conditions: concrete, drywall, human, los",
    ):
        emp.draw_range_errors(["los", "metal"], rng=0)
    with pytest.raises(ValueError, match="family must be 'burr' or 'lognormal'"):
        emp.draw_range_errors(["los"], rng=0, family="weibull")


def test_custom_table(tmp_path):
    path = tmp_path / "t.yaml"
    path.write_text(
        "source: test\nconditions:\n  metal:\n    burr: {c: 5, d: 1, loc: 0, scale: 1}\n"
    )
    t = emp.load_error_table(path)
    with pytest.raises(SimulationError, match="no 'lognormal' fit"):
        emp.draw_range_errors(["metal"], rng=0, family="lognormal", table=t)
    assert emp.draw_range_errors(["metal"], rng=0, table=t).shape == (1,)
    bad = tmp_path / "bad.yaml"
    bad.write_text("source: test\nconditions:\n  metal: {}\n")
    with pytest.raises(ConfigError, match="at least one of gaussian, burr, lognormal"):
        emp.load_error_table(bad)
