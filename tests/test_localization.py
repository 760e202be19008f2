"""Tests of uwbml.localization: multilateration, subset residuals (P4 eqs. 6-8), PEB."""

from __future__ import annotations

from math import comb

import numpy as np
import pytest

from uwbml.localization import (
    STATUS,
    anchor_subsets,
    gauss_newton,
    linear_ls,
    localize,
    position_error_bound,
    subset_residuals,
    weighted_subset_position,
)

#: Noiseless recovery: linear LS is exact up to rounding (~1e-13 m at 20 m
#: coordinates) and GN converges quadratically from there; 1e-6 m is the spec.
EXACT_TOL_M = 1e-6

SQUARE_2D = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
ROOM_3D = np.array(
    [[0.0, 0.0, 0.3], [9.0, 0.0, 2.8], [9.0, 20.0, 0.5], [0.0, 20.0, 2.5], [4.5, 10.0, 3.0]]
)


def _ranges(anchors, tags):
    return np.linalg.norm(tags[:, None, :] - anchors, axis=-1)


# --------------------------------------------------------------------------- exactness


@pytest.mark.parametrize("anchors", [SQUARE_2D, ROOM_3D], ids=["2d", "3d"])
def test_noiseless_ranges_recover_position_exactly(anchors):
    rng = np.random.default_rng(1)
    lo, hi = anchors.min(axis=0), anchors.max(axis=0)
    tags = lo + (hi - lo) * rng.random((200, anchors.shape[1]))
    d = _ranges(anchors, tags)
    pos, status = linear_ls(anchors, d)
    assert np.all(status == "ok")
    np.testing.assert_allclose(pos, tags, atol=EXACT_TOL_M, rtol=0)
    # c=0: the prior would bias the minimiser by ~cm (documented in gauss_newton)
    sol = localize(anchors, d, c=0.0)
    assert np.all(sol.status == "ok")
    np.testing.assert_allclose(sol.position, tags, atol=EXACT_TOL_M, rtol=0)
    np.testing.assert_allclose(sol.residuals, 0.0, atol=EXACT_TOL_M)


def test_default_regularisation_bias_is_small_and_points_to_reg_point():
    tag = np.array([[2.0, 3.0]])
    sol = localize(SQUARE_2D, _ranges(SQUARE_2D, tag))  # c = 0.1, W = I
    assert sol.status[0] == "ok"
    bias = sol.position[0] - tag[0]
    x_r = np.median(SQUARE_2D, axis=0)
    # bias ~ c^2 (x_r - x) / lambda(J^T J) ~ 0.01 * 4.2 / 2 = 2 cm, towards x_r
    assert 1e-3 < np.linalg.norm(bias) < 0.05
    assert bias @ (x_r - tag[0]) > 0


def test_dims_localises_in_plane_with_3d_anchors():
    tags = np.array([[3.0, 7.0], [6.0, 15.0]])
    d = _ranges(ROOM_3D[:, :2], tags)
    sol = localize(ROOM_3D, d, dims=2, c=0.0)
    np.testing.assert_allclose(sol.position, tags, atol=EXACT_TOL_M)


# --------------------------------------------------------------------------- statistics


def test_gauss_newton_rmse_matches_position_error_bound():
    rng = np.random.default_rng(7)
    sigma = 0.05
    tag = np.array([3.0, 12.0])
    anchors = np.array([[0.0, 0.0], [9.0, 0.0], [9.0, 20.0], [0.0, 20.0], [4.5, 10.0]])
    n_epochs = 4000
    d = _ranges(anchors, tag[None]) + rng.normal(0.0, sigma, (n_epochs, len(anchors)))
    sol = localize(anchors, d, range_std_m=sigma)
    assert np.all(sol.status == "ok")
    rmse = np.sqrt(np.mean(np.sum((sol.position - tag) ** 2, axis=1)))
    peb = position_error_bound(anchors, tag[None], sigma)[0]
    # ML is efficient at this SNR (sigma / distance < 1e-2, nonlinearity bias
    # O(sigma^2 / d) ~ 1e-4 m; prior weight c^2 sigma^2 ~ 2.5e-5 of the data's).
    # The MSE of 4000 2-D errors has relative s.d. <= 1/sqrt(4000) = 1.6 %, so
    # RMSE has ~0.8 %; a 5 % band is > 5 s.d. yet far tighter than the 15 % spec.
    np.testing.assert_allclose(rmse, peb, rtol=0.05)


def test_peb_closed_form_and_singular_geometry():
    sigma = np.array([0.1, 0.1, 0.2, 0.2])
    peb = position_error_bound(SQUARE_2D, [[5.0, 5.0]], sigma)
    # centre of a square: u u^T averages to I/2 per anchor
    fim = 0.5 * np.sum(1 / sigma**2)
    np.testing.assert_allclose(peb, [np.sqrt(2 / fim)], rtol=1e-12)
    # two anchors and a tag on their line: no information across it
    two = SQUARE_2D[:2]
    assert np.isinf(position_error_bound(two, [[5.0, 0.0]], 0.1)[0])
    masked = position_error_bound(SQUARE_2D, [[5.0, 0.0]], 0.1, mask=[True, True, False, False])
    assert np.isinf(masked[0])


# --------------------------------------------------------------------------- regularisation


def test_regularisation_closed_form_with_one_anchor():
    # minimise (5 - |x|)^2 + c^2 |x - x_r|^2, x_r = (10, 0): x = (r, 0) with
    # (r - 5) = c^2 (10 - r)  =>  r = (5 + 10 c^2) / (1 + c^2)
    c = 0.1
    sol = gauss_newton(
        np.array([[0.0, 0.0]]),
        np.array([[5.0]]),
        reg_point=[10.0, 0.0],
        c=c,
        tol_m=1e-9,
        max_iter=50,
        allow_underdetermined=True,
    )
    r = (5 + 10 * c**2) / (1 + c**2)
    np.testing.assert_allclose(sol.position[0], [r, 0.0], atol=1e-7)


def test_regularisation_resolves_mirror_ambiguity_towards_reg_point():
    anchors = SQUARE_2D[:2]  # two anchors: circles meet at (5, 3) and (5, -3)
    d = _ranges(anchors, np.array([[5.0, 3.0]]))
    kw = dict(c=0.1, allow_underdetermined=True, max_iter=30, tol_m=1e-8)
    below = gauss_newton(anchors, d, reg_point=[5.0, -8.0], **kw)
    above = gauss_newton(anchors, d, reg_point=[5.0, 8.0], **kw)
    assert below.position[0, 1] < -2.9 and above.position[0, 1] > 2.9
    # without the opt-in the row is flagged, not silently placed by the prior
    assert gauss_newton(anchors, d).status[0] == "too_few_anchors"


# --------------------------------------------------------------------------- bad input


def test_bad_rows_get_status_and_nan_position_without_raising():
    anchors = np.vstack([SQUARE_2D, [[5.0, 5.0]]])
    tag = np.array([3.0, 4.0])
    d = np.repeat(_ranges(anchors, tag[None]), 5, axis=0)
    mask = np.ones_like(d, dtype=bool)
    mask[0, 2:] = False  # 2 anchors left: too few
    mask[1] = [True, False, True, False, True]  # (0,0), (10,10), (5,5): collinear
    d[2, [0, 1, 2]] = np.nan  # 2 finite left although 5 selected: nan_range
    d[3, 0] = np.nan  # 4 left: masked, counted, still ok
    sol = localize(anchors, d, mask, c=0.0)
    assert sol.status.tolist() == ["too_few_anchors", "degenerate", "nan_range", "ok", "ok"]
    assert set(sol.status) <= set(STATUS)
    assert np.all(np.isnan(sol.position[:3]))
    np.testing.assert_allclose(sol.position[3:], [tag, tag], atol=EXACT_TOL_M)
    assert sol.n_nan.tolist() == [0, 0, 3, 1, 0]
    assert sol.n_used.tolist() == [2, 3, 2, 4, 5]
    assert np.isnan(sol.residuals[3, 0]) and np.isnan(sol.residuals[0]).all()


def test_collinear_3d_is_coplanar_degenerate():
    flat = ROOM_3D.copy()
    flat[:, 2] = 1.0  # all anchors at one height: mirror ambiguity in z
    d = _ranges(flat, np.array([[3.0, 4.0, 0.5]]))
    pos, status = linear_ls(flat, d)
    assert status[0] == "degenerate" and np.isnan(pos).all()
    assert localize(flat, d).status[0] == "degenerate"


def test_not_converged_keeps_last_iterate():
    d = _ranges(SQUARE_2D, np.array([[3.0, 4.0]]))
    sol = gauss_newton(SQUARE_2D, d, x0=[40.0, -30.0], max_iter=1)
    assert sol.status[0] == "not_converged"
    assert np.isfinite(sol.position).all() and sol.iterations[0] == 1


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(anchors=np.zeros(4), ranges=np.zeros((1, 4))), "anchors must have shape"),
        (dict(anchors=np.zeros((4, 4)), ranges=np.zeros((1, 4))), "2 or 3 coordinates"),
        (dict(anchors=SQUARE_2D, ranges=np.zeros(4)), r"ranges must have shape \(B, N\)"),
        (dict(anchors=SQUARE_2D, ranges=np.zeros((2, 3))), "ranges must have shape"),
        (dict(anchors=np.zeros((3, 4, 2)), ranges=np.zeros((2, 4))), "per-epoch anchors"),
        (dict(anchors=SQUARE_2D, ranges=np.zeros((2, 4)), mask=np.ones((2, 3), bool)), "mask"),
        (dict(anchors=SQUARE_2D, ranges=np.zeros((2, 4)), mask=np.ones((2, 4))), "boolean"),
        (dict(anchors=SQUARE_2D * np.nan, ranges=np.zeros((1, 4))), "anchors must be finite"),
        (dict(anchors=SQUARE_2D, ranges=np.zeros((1, 4)), x0=[1.0]), "x0 must have shape"),
        (dict(anchors=SQUARE_2D, ranges=np.zeros((1, 4)), c=-1.0), "c must be"),
        (dict(anchors=SQUARE_2D, ranges=np.zeros((1, 4)), range_std_m=0.0), "range_std_m"),
        (dict(anchors=SQUARE_2D, ranges=np.zeros((1, 4)), reg_point=[1, 2, 3]), "reg_point"),
    ],
)
def test_malformed_arguments_raise_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gauss_newton(**kwargs)


def test_other_argument_errors():
    with pytest.raises(ValueError, match="dims must be"):
        localize(SQUARE_2D, np.zeros((1, 4)), dims=3)
    with pytest.raises(ValueError, match="positions must have shape"):
        position_error_bound(SQUARE_2D, np.zeros(2), 0.1)
    with pytest.raises(ValueError, match="n_anchors"):
        anchor_subsets(40, 3)
    with pytest.raises(ValueError, match="subsets must be"):
        subset_residuals(SQUARE_2D, np.zeros((1, 4)), subsets=np.ones((2, 3), bool))


# --------------------------------------------------------------------------- batching


def test_batched_call_equals_row_by_row():
    rng = np.random.default_rng(3)
    n_rows = 40
    anchors = SQUARE_2D + rng.normal(0, 0.5, (n_rows, 4, 2))  # per-epoch anchors
    tags = 10 * rng.random((n_rows, 2))
    d = np.einsum("bnd,bnd->bn", anchors - tags[:, None], anchors - tags[:, None]) ** 0.5
    d += rng.normal(0, 0.1, d.shape)
    mask = rng.random((n_rows, 4)) > 0.15
    batch = localize(anchors, d, mask)
    for b in range(n_rows):
        one = localize(anchors[b], d[b : b + 1], mask[b : b + 1])
        assert one.status[0] == batch.status[b]
        assert one.iterations[0] == batch.iterations[b]
        np.testing.assert_allclose(one.position[0], batch.position[b], rtol=0, atol=1e-12)
        np.testing.assert_allclose(one.residuals[0], batch.residuals[b], rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- subsets


@pytest.mark.parametrize(("n", "dim"), [(4, 2), (7, 2), (9, 3)])
def test_subset_count(n, dim):
    subsets = anchor_subsets(n, dim + 1)
    assert subsets.shape == (sum(comb(n, k) for k in range(dim + 1, n + 1)), n)
    assert len({row.tobytes() for row in subsets}) == subsets.shape[0]
    assert subsets.sum(axis=1).min() == dim + 1


def test_subset_residuals_hand_checked_example():
    # 4 anchors, tag (3, 4), anchor 0 ranges 1 m long (NLOS-like bias)
    tag = np.array([3.0, 4.0])
    d = _ranges(SQUARE_2D, tag[None]) + np.array([1.0, 0.0, 0.0, 0.0])
    res = subset_residuals(SQUARE_2D, d, c=0.0)
    assert res.subsets.shape == (5, 4)
    assert np.all(res.status == "ok")
    # subset {1, 2, 3} does not contain the biased anchor: exact fit, R_S = 0
    clean = np.flatnonzero((res.subsets == [False, True, True, True]).all(axis=1))[0]
    np.testing.assert_allclose(res.position[0, clean], tag, atol=EXACT_TOL_M)
    assert res.subset_residual[0, clean] < EXACT_TOL_M**2
    # eq. (6)/(7) on the full set from an independent localisation
    full = localize(SQUARE_2D, d, c=0.0)
    r = d[0] - np.linalg.norm(SQUARE_2D - full.position[0], axis=1)
    np.testing.assert_allclose(res.residuals[0, -1], r, atol=1e-9)
    np.testing.assert_allclose(res.subset_residual[0, -1], np.mean(r**2), atol=1e-12)
    # eq. (8) by an explicit loop over the subsets containing each anchor
    for i in range(4):
        rows = [s for s in range(5) if res.subsets[s, i]]
        assert res.anchor_n_subsets[0, i] == len(rows) == 4
        np.testing.assert_allclose(
            res.anchor_residual[0, i], np.mean([res.residuals[0, s, i] for s in rows]), atol=1e-12
        )
    assert np.argmax(res.anchor_residual[0]) == 0
    assert res.anchor_residual[0, 0] > 0.3  # a 1 m bias shows through strongly
    # residual weighting: the exact subset dominates, so the position is ~ the truth
    np.testing.assert_allclose(weighted_subset_position(res)[0], tag, atol=1e-3)
    # excluding that subset moves the estimate away
    allowed = np.ones(5, bool)
    allowed[clean] = False
    assert np.linalg.norm(weighted_subset_position(res, allowed)[0] - tag) > 0.05


def test_subset_residuals_batched_over_epochs_and_nan():
    rng = np.random.default_rng(5)
    anchors = np.vstack([SQUARE_2D, [[5.0, 12.0]]])
    tags = 10 * rng.random((6, 2))
    d = _ranges(anchors, tags) + rng.normal(0, 0.05, (6, 5))
    d[2, 4] = np.nan
    res = subset_residuals(anchors, d, max_rows=7)  # several chunks
    assert res.position.shape == (6, 16, 2) and res.residuals.shape == (6, 16, 5)
    for e in (0, 2):  # equals a per-epoch localisation with each subset mask
        sol = localize(anchors, np.repeat(d[e : e + 1], 16, axis=0), res.subsets)
        ok = res.usable[e]
        np.testing.assert_allclose(res.position[e, ok], sol.position[ok], atol=1e-12)
    # the NaN anchor: its subsets are flagged, R_i NaN, other anchors still analysed
    assert np.all(res.status[2, res.subsets[:, 4]] == "nan_range")
    assert np.isnan(res.anchor_residual[2, 4]) and np.isfinite(res.anchor_residual[2, :4]).all()
    assert res.anchor_n_subsets[2, :4].tolist() == [4, 4, 4, 4]
    # no three of these anchors are collinear: every other subset counts
    assert res.usable[[0, 1, 3, 4, 5]].all()
