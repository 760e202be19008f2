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


def test_self_learning_detector_learns_from_residuals_only():
    """An initial phase with a synthetic CIR feature that separates LOS from NLOS only noisily;
    the detector never sees the truth, yet classifies a fresh phase and locates better than
    no mitigation.  Measured (seeds 1/2): 95.8 % balanced accuracy with the residual
    features, 61.9 % with the noisy CIR feature alone; mean error 0.031 m vs 0.209 m
    unmitigated.  The 85 % band leaves room for seed-to-seed spread of a few points."""
    from uwbml.mitigation.self_learning import SelfLearningNlos

    def phase(seed):
        tags, ranges, nlos = epochs(n=400, k_nlos=2, seed=seed)
        g = np.random.default_rng(seed + 100)
        feat = (nlos + g.normal(0, 1.0, nlos.shape))[:, :, None]
        return tags, ranges, nlos, feat

    det = SelfLearningNlos(ANCHORS, h=0.07).fit(*phase(1)[1:2], phase(1)[3])
    assert det.fit_info_["labelled_ranges"] > 0
    tags, ranges, nlos, feat = phase(2)
    pred = det.predict(ranges, feat)
    bal = 0.5 * (np.mean(pred[nlos]) + np.mean(~pred[~nlos]))
    assert bal > 0.85
    pos, status = det.locate(ranges, feat)
    assert np.mean(err(pos, tags)) < np.mean(err(no_mitigation(ANCHORS, ranges)[0], tags))


def test_self_learning_detector_errors():
    import pytest

    from uwbml.mitigation.self_learning import SelfLearningNlos

    with pytest.raises(ValueError, match="shape"):
        SelfLearningNlos(np.zeros((4,)))
    det = SelfLearningNlos(ANCHORS)
    with pytest.raises(RuntimeError, match="fit"):
        det.predict(np.zeros((2, 8)), np.zeros((2, 8, 1)))
    with pytest.raises(ValueError, match="features must have shape"):
        det.fit(np.ones((2, 8)), np.zeros((2, 7, 1)))
    tags, ranges, nlos = epochs(n=50, k_nlos=0)
    with pytest.raises(ValueError, match="one class"):
        det.fit(ranges, np.zeros(ranges.shape + (1,)))
