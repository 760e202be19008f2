"""The one solver core (uwbml.localization.solve) against the four solvers it replaced.

Each ported wrapper must give what the pre-refactor code gave (tests/_legacy_solvers.py,
verbatim copies at commit d42d238) on random batches that cover every branch: noisy and
noiseless rows, masks, NaN ranges, too few anchors, degenerate geometry, far starts that
do not converge, per-epoch anchors, weights, height offsets, invalid TDOA equations.
Tolerances: statuses / ok flags / convergence flags must be equal.  P4 (undamped, every step
taken) and P6 (the same operations in the same order) agree to 1e-9 m.  De Preter's
Levenberg-Marquardt accepts a step when the float64 cost does not grow, which fixes the
position only to about sqrt(eps) x 15 m ~ 2e-7 m: the pre-refactor solver itself moves by
3.2e-7 m (3-D) and 4.3e-8 m (2-D) when the same anchors are passed in reverse order
(measured on these batches), so its comparison uses 1e-6 m.
"""

from __future__ import annotations

import _legacy_solvers as legacy
import numpy as np
import pytest

from uwbml.envs.anchor_selection import _fix_single
from uwbml.envs.tdoa_scheduling import tdoa_gauss_newton
from uwbml.localization import gauss_newton, localize
from uwbml.localization.solve import (
    DEPRETER_LM,
    P4,
    Damping,
    RangeResiduals,
    TdoaResiduals,
    solve,
    solve_ranges_one,
)
from uwbml.mitigation.calibration.bias_model import locate_lm

ATOL = 1e-9
LM_ATOL = 1e-6  # see the module docstring


def _range_batch(rng, n_rows, n_anchors, dim, *, per_epoch=False):
    anchors = rng.uniform(0, 20, (n_anchors, dim))
    if per_epoch:
        anchors = anchors + rng.normal(0, 0.3, (n_rows, n_anchors, dim))
    tags = rng.uniform(2, 18, (n_rows, dim))
    a = anchors if anchors.ndim == 3 else anchors[None]
    d = np.linalg.norm(a - tags[:, None], axis=-1)
    d = d + rng.normal(0, 0.1, d.shape) + (rng.random(d.shape) < 0.2) * rng.exponential(0.8, d.shape)
    d[rng.random(d.shape) < 0.08] = np.nan
    mask = rng.random(d.shape) < 0.85
    return anchors, d, mask


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("per_epoch", [False, True])
def test_gauss_newton_matches_the_pre_refactor_solver(dim, per_epoch):
    rng = np.random.default_rng(10 + dim + 5 * per_epoch)
    anchors, d, mask = _range_batch(rng, 3000, 6, dim, per_epoch=per_epoch)
    for kw in ({}, {"c": 0.0}, {"range_std_m": rng.uniform(0.05, 0.5, 6)}, {"max_iter": 2, "tol_m": 1e-6},
               {"x0": rng.uniform(-40, 40, (3000, dim)), "max_iter": 1}, {"allow_underdetermined": True}):
        new = gauss_newton(anchors, d, mask, **kw)
        old = legacy.gauss_newton(anchors, d, mask, **kw)
        np.testing.assert_array_equal(new.status, old.status)
        np.testing.assert_array_equal(new.iterations, old.iterations)
        np.testing.assert_allclose(new.position, old.position, atol=ATOL, rtol=0)
        np.testing.assert_allclose(new.residuals, old.residuals, atol=ATOL, rtol=0)
        assert len(set(new.status)) >= 2, kw  # the batch exercises more than one outcome


def test_gauss_newton_keeps_every_status():
    rng = np.random.default_rng(3)
    anchors, d, mask = _range_batch(rng, 4000, 5, 3)
    anchors[:, 2] = rng.uniform(0, 2.5, 5)
    anchors[1:3] = anchors[0] + np.array([[1.0, 0, 0], [2.0, 0, 0]])  # three collinear anchors
    sol = gauss_newton(anchors, d, mask)
    old = legacy.gauss_newton(anchors, d, mask)
    np.testing.assert_array_equal(sol.status, old.status)
    np.testing.assert_allclose(sol.position, old.position, atol=ATOL, rtol=0)
    assert set(sol.status) == {"ok", "too_few_anchors", "nan_range", "degenerate", "not_converged"}


def test_env_single_epoch_fix_matches_the_pre_refactor_copy_and_localize():
    rng = np.random.default_rng(4)
    anchors = rng.uniform(0, 20, (8, 3))
    x_r = np.median(anchors, axis=0)
    seen = set()
    for _ in range(400):
        tag = rng.uniform(2, 18, 3)
        d = np.linalg.norm(anchors - tag, axis=1) + rng.normal(0, 0.2, 8)
        d[rng.random(8) < 0.1] = np.nan
        sel = rng.random(8) < 0.6
        got = sel & np.isfinite(d)
        n_nan = int((sel & ~np.isfinite(d)).sum())
        pos, status = _fix_single(anchors, d, got, x_r, n_nan)
        pos0, status0 = legacy._fix_single(anchors, d, got, x_r, n_nan)
        ref = localize(anchors, d[None], sel, reg_point=x_r)
        seen.add(status)
        assert status == status0 == ref.status[0]
        if pos is None:
            assert pos0 is None
        else:
            np.testing.assert_allclose(pos, pos0, atol=ATOL, rtol=0)
            np.testing.assert_allclose(pos, ref.position[0], atol=ATOL, rtol=0)
    assert {"ok", "too_few_anchors"} <= seen


def _tdoa_batch(rng, n_rows, n_eq):
    anchors = rng.uniform(0, 12, (10, 3))
    anchors[:, 2] = rng.uniform(0.5, 3.0, 10)
    tags = rng.uniform(1, 11, (n_rows, 3))
    ref = rng.integers(0, 10, (n_rows, n_eq))
    resp = (ref + rng.integers(1, 10, (n_rows, n_eq))) % 10
    r = np.linalg.norm(anchors[None] - tags[:, None], axis=-1)
    rows = np.arange(n_rows)[:, None]
    tdoa = r[rows, resp] - r[rows, ref] + rng.normal(0, 0.1, (n_rows, n_eq))
    valid = rng.random((n_rows, n_eq)) < 0.8
    tdoa[~valid] = np.nan
    return anchors, ref, resp, tdoa, valid


@pytest.mark.parametrize("margin", [2.0, None])
def test_tdoa_gauss_newton_matches_the_pre_refactor_solver(margin):
    rng = np.random.default_rng(5)
    anchors, ref, resp, tdoa, valid = _tdoa_batch(rng, 3000, 9)
    x0 = anchors.mean(axis=0)
    for kw in ({}, {"n_iter": 4}, {"damping": 1e-1}):
        x, ok, res = tdoa_gauss_newton(anchors, ref, resp, tdoa, valid, x0, margin_m=margin, **kw)
        x1, ok1, res1 = legacy.tdoa_gauss_newton(anchors, ref, resp, tdoa, valid, x0, margin_m=margin, **kw)
        np.testing.assert_array_equal(ok, ok1)
        assert 0 < ok.sum() < ok.size
        np.testing.assert_allclose(x, x1, atol=ATOL, rtol=0)
        np.testing.assert_allclose(res, res1, atol=ATOL, rtol=0)


@pytest.mark.parametrize("dim, dz", [(2, True), (2, False), (3, False)])
def test_locate_lm_matches_the_pre_refactor_solver(dim, dz):
    rng = np.random.default_rng(6 + dim)
    A = rng.uniform(0, 15, (5, dim))
    T = rng.uniform(1, 14, (2000, dim))
    dzv = rng.uniform(-1.5, 1.5, 5) if dz else None
    R = np.sqrt(((T[:, None] - A[None]) ** 2).sum(-1) + (0 if dzv is None else dzv**2))
    R = R + rng.normal(0, 0.05, R.shape)
    R[rng.random(R.shape) < 0.25] = np.nan
    for kw in ({}, {"max_iter": 5}, {"tol_m": 1e-4, "mu0": 1e-1}):
        x, conv = locate_lm(A, R, dz_m=dzv, **kw)
        x1, conv1 = legacy.locate_lm(A, R, dz_m=dzv, **kw)
        # the one deliberate change: exactly dim ranges are never "converged" (mirror fix)
        np.testing.assert_array_equal(conv, conv1 & (np.isfinite(R).sum(1) > dim))
        np.testing.assert_allclose(x, x1, atol=LM_ATOL, rtol=0)
        assert np.isnan(x).any() and (conv.any() or kw == {"max_iter": 5})


def test_undamped_core_takes_every_step_and_marks_singular_rows():
    # two anchors on a line with no prior: the normal matrix is singular -> singular, not a raise
    anchors = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    ranges = np.array([[5.0, 5.0, 11.18], [5.0, 5.0, np.nan]])
    w = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 0.0]])
    x0 = np.array([[5.0, 0.0], [5.0, 0.0]])
    it = solve(RangeResiduals(anchors, ranges, w), x0, max_iter=5)
    assert it.singular.tolist() == [False, True]
    assert it.iterations[0] >= 1 and it.iterations[1] == 0
    np.testing.assert_array_equal(it.x[1], x0[1])  # a singular row keeps its last iterate


def test_damped_core_never_increases_the_cost():
    rng = np.random.default_rng(8)
    anchors, ref, resp, tdoa, valid = _tdoa_batch(rng, 500, 9)
    model = TdoaResiduals(anchors, ref, resp, tdoa, valid.astype(float))
    x0 = np.broadcast_to(anchors.mean(axis=0), (500, 3)).copy()
    prev = solve(model, x0, damping=Damping(), max_iter=0).cost
    for k in range(1, 8):
        cost = solve(model, x0, damping=Damping(), max_iter=k, fixed_iter=True).cost
        assert np.all(cost <= prev + 1e-12)
        prev = cost


def test_range_model_bias_offset_is_the_corrected_range():
    rng = np.random.default_rng(9)
    A = rng.uniform(0, 10, (5, 2))
    T = rng.uniform(1, 9, (50, 2))
    bias = rng.uniform(0.1, 0.4, (50, 5))
    R = np.linalg.norm(T[:, None] - A[None], axis=-1) + bias
    w = np.ones_like(R)
    x0 = np.broadcast_to(A.mean(0), (50, 2)).copy()
    it = solve(RangeResiduals(A, R, w, offset=bias), x0, damping=DEPRETER_LM, tol_m=1e-12, max_iter=100)
    np.testing.assert_allclose(it.x, T, atol=1e-8)
    assert it.converged.all()


def test_fast_path_agrees_with_the_batched_core_in_2d_and_without_prior():
    rng = np.random.default_rng(11)
    A = rng.uniform(0, 10, (6, 2))
    for c in (0.1, 0.0):
        for _ in range(50):
            tag = rng.uniform(1, 9, 2)
            d = np.linalg.norm(A - tag, axis=1) + rng.normal(0, 0.05, 6)
            x, status = solve_ranges_one(A, d, np.median(A, 0), settings=type(P4)(c=c))
            ref = localize(A, d[None], c=c)
            assert status == ref.status[0]
            np.testing.assert_allclose(x, ref.position[0], atol=ATOL, rtol=0)


def test_damping_rejects_bad_settings():
    with pytest.raises(ValueError, match="scale"):
        Damping(scale="cholesky")
    with pytest.raises(ValueError, match="down"):
        Damping(down=2.0)


# ---- the two silently wrong answers the survey found, now reported (docs/design/localization_engine.md)
def test_tdoa_nan_measurement_marked_valid_is_not_used():
    rng = np.random.default_rng(12)
    anchors, ref, resp, tdoa, valid = _tdoa_batch(rng, 200, 9)
    valid[:] = True
    tdoa = np.where(np.isnan(tdoa), rng.normal(0, 1, tdoa.shape), tdoa)
    bad = tdoa.copy()
    bad[:, 0] = np.nan  # valid says use it; the value is missing
    x0 = anchors.mean(axis=0)
    x, ok, res = tdoa_gauss_newton(anchors, ref, resp, bad, valid, x0)
    # before: every step was rejected (NaN cost) and x0 came back with ok=True
    x_ref, ok_ref, _ = tdoa_gauss_newton(anchors, ref, resp, tdoa, valid & (np.arange(9) > 0), x0)
    np.testing.assert_array_equal(ok, ok_ref)
    np.testing.assert_allclose(x, x_ref, atol=ATOL, rtol=0)
    assert np.isnan(res[:, 0]).all()
    assert not np.any(np.all(x[ok] == x0, axis=1))
    _, ok_legacy, _ = legacy.tdoa_gauss_newton(anchors, ref, resp, bad, valid, x0)
    x_legacy = legacy.tdoa_gauss_newton(anchors, ref, resp, bad, valid, x0)[0]
    assert ok_legacy.all() and np.all(x_legacy == x0)  # the old answer this test guards against


def test_locate_lm_with_exactly_dim_ranges_is_not_converged():
    A = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 8.0]])
    T = np.array([[3.0, 4.0]])
    R = np.linalg.norm(T[:, None] - A[None], axis=-1)
    R[0, 2] = np.nan  # two circles: (3, 4) and its mirror (3, -4); the start (5, 0) lies on the line
    x, conv = locate_lm(A, R)
    _, conv_legacy = legacy.locate_lm(A, R)
    assert conv_legacy[0] and not conv[0]
    assert np.isfinite(x).all()  # kept as a start for a joint fit
    x3, conv3 = locate_lm(A, np.linalg.norm(T[:, None] - A[None], axis=-1))
    assert conv3[0] and np.allclose(x3, T, atol=1e-8)
