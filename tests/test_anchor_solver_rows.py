"""The anchor-selection solver fast paths: ``solve_ranges_rows`` row by row equals ``solve_ranges_one``,
and both equal the pre-issue-18 ``solve_ranges_one`` (tests/_legacy_anchor_selection.py) bit for bit."""

from __future__ import annotations

import _legacy_anchor_selection as legacy
import numpy as np

from uwbml.localization.solve import P4, P4Settings, solve_ranges_one, solve_ranges_rows


def _batch(rng: np.random.Generator):
    b, n = int(rng.integers(1, 40)), int(rng.integers(4, 17))
    anchors = rng.uniform(0.0, 10.0, (b, n, 3))
    if rng.random() < 0.2:
        anchors[..., 2] = 1.0  # coplanar: degenerate in 3-D
    tag = rng.uniform(0.0, 10.0, (b, 3))
    ranges = np.linalg.norm(anchors - tag[:, None], axis=2) + rng.normal(0.0, rng.choice([0.05, 0.3, 2.0]), (b, n))
    used = rng.random((b, n)) < rng.uniform(0.2, 1.0)
    return anchors, ranges, used, np.median(anchors, axis=1)


def test_rows_equal_the_one_epoch_path_and_the_old_code():
    rng = np.random.default_rng(1)
    seen = set()
    for _ in range(150):
        anchors, ranges, used, x_r = _batch(rng)
        x, status = solve_ranges_rows(anchors, ranges, used, x_r)
        for b in range(len(x)):
            u = used[b]
            if u.sum() < 4:
                assert status[b] == "" and np.isnan(x[b]).all()
                continue
            old, old_status = legacy.solve_ranges_one(anchors[b][u], ranges[b][u], x_r[b], settings=P4)
            new, new_status = solve_ranges_one(anchors[b][u], ranges[b][u], x_r[b])
            assert old_status == new_status == status[b]
            seen.add(str(status[b]))
            if old is None:
                assert new is None and np.isnan(x[b]).all()
            else:
                np.testing.assert_array_equal(new, old)
                np.testing.assert_array_equal(x[b], old)
    assert seen == {"ok", "degenerate", "not_converged"}


def test_unregularised_one_epoch_path_equals_the_old_code():
    rng = np.random.default_rng(2)
    settings = P4Settings(c=0.0)
    for _ in range(300):
        anchors, ranges, used, x_r = _batch(rng)
        u = np.ones(anchors.shape[1], dtype=bool)
        old = legacy.solve_ranges_one(anchors[0], ranges[0], x_r[0], settings=settings)
        new = solve_ranges_one(anchors[0][u], ranges[0][u], x_r[0], settings=settings)
        assert old[1] == new[1]
        if old[0] is not None:
            np.testing.assert_array_equal(new[0], old[0])
