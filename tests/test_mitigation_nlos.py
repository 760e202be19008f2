"""P4 Algorithm 1 and the baselines on hand-made epochs (uwbml.mitigation.nlos)."""

from __future__ import annotations

import numpy as np

from uwbml.evaluation.p4_data import p4_anchors
from uwbml.mitigation.nlos import chen_weighted, los_only, no_mitigation, p4_mitigation

ANCHORS = p4_anchors(8)


def epochs(n=300, bias=0.6, k_nlos=2, noise=0.02, seed=0):
    g = np.random.default_rng(seed)
    tags = np.c_[g.uniform(1, 8, n), g.uniform(1, 19, n)]
    true = np.linalg.norm(tags[:, None] - ANCHORS[None], axis=2)
    nlos = np.zeros_like(true, bool)
    for i in range(n):
        nlos[i, g.choice(len(ANCHORS), k_nlos, replace=False)] = True
    ranges = true + g.normal(0, noise, true.shape) + np.where(nlos, bias, 0.0)
    return tags, ranges, nlos


def err(pos, tags):
    return np.linalg.norm(pos - tags, axis=1)


def test_correct_labels_remove_the_nlos_bias():
    tags, ranges, nlos = epochs()
    e_none = err(no_mitigation(ANCHORS, ranges)[0], tags)
    pos, status = p4_mitigation(ANCHORS, ranges, nlos)
    e_p4 = err(pos, tags)
    assert (status == "los_correct").all()  # 6 LOS anchors of 8: the first branch everywhere
    # 2 cm range noise: the LOS-only fix is within a few cm; the bias (0.6 m on 2 of 8) costs ~0.2 m
    assert np.mean(e_p4) < 0.05 < 0.15 < np.mean(e_none)
    assert np.mean(err(los_only(ANCHORS, ranges, nlos)[0], tags)) < 0.05
    assert np.mean(err(chen_weighted(ANCHORS, ranges)[0], tags)) < np.mean(e_none)


def test_too_few_los_anchors_use_the_weighted_subsets():
    tags, ranges, nlos = epochs(n=60, k_nlos=6)  # 2 LOS anchors: not enough for a 2-D fix
    pos, status = p4_mitigation(ANCHORS, ranges, nlos)
    assert (status == "subset_weighted").all()
    assert np.isfinite(pos).all()
    pos_lo, st_lo = los_only(ANCHORS, ranges, nlos)
    assert (st_lo == "fallback_all").all() and np.isfinite(pos_lo).all()


def test_nan_range_and_wrong_labels_do_not_crash():
    tags, ranges, nlos = epochs(n=20)
    ranges[0, 0] = np.nan
    pos, status = p4_mitigation(ANCHORS, ranges, ~nlos)  # all labels wrong
    assert pos.shape == (20, 2) and len(status) == 20
    assert np.isfinite(pos[1:]).all()
