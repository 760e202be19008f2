"""The one-slot TDOA fast path (uwbml.localization.solve.tdoa_fix_one) against tdoa_gauss_newton, bit for bit.

``tdoa_fix_one`` replays the batched Levenberg iteration on Python floats; where numpy's
reductions round the way it assumes (``scalar_tdoa_exact``, true on the x86-64 wheels) its
fix must equal ``tdoa_gauss_newton``'s exactly, including the rejected slots.
"""

from __future__ import annotations

import numpy as np
import pytest

from uwbml.localization.solve import scalar_tdoa_exact, tdoa_fix_one
from uwbml.localization.tdoa import tdoa_gauss_newton
from uwbml.sim.tdoa_slots import default_anchor_layout


def _case(rng: np.random.Generator):
    n = int(rng.integers(5, 17))
    anchors = default_anchor_layout(n) if rng.random() < 0.7 else rng.uniform(0.0, 8.0, (n, 3))
    m = int(rng.integers(1, 4)) * int(rng.integers(1, n))  # window x responses
    init, resp = rng.integers(0, n, m), rng.integers(0, n, m)
    tag = rng.uniform(anchors.min(axis=0), anchors.max(axis=0))
    d = np.linalg.norm(tag - anchors, axis=1)
    tdoa = d[resp] - d[init] + rng.normal(0.0, rng.choice([0.01, 0.1, 1.0]), m)
    valid = rng.random(m) < rng.choice([1.0, 0.8, 0.3])
    if rng.random() < 0.1:
        tdoa[rng.integers(m)] = np.nan  # a lost message is no equation
    return anchors, init, resp, tdoa, valid


def test_scalar_kernels_are_checked():
    assert isinstance(scalar_tdoa_exact(), bool)


@pytest.mark.skipif(not scalar_tdoa_exact(), reason="this numpy build rounds its reductions differently; "
                    "the environment uses tdoa_gauss_newton there")
def test_fast_path_equals_tdoa_gauss_newton_bit_for_bit():
    rng = np.random.default_rng(0)
    n_ok = 0
    for _ in range(1500):
        anchors, init, resp, tdoa, valid = _case(rng)
        x0 = anchors.mean(axis=0)
        x, ok, _ = tdoa_gauss_newton(anchors, init[None], resp[None], tdoa[None], valid[None], x0)
        fast = tdoa_fix_one(anchors, init, resp, tdoa, valid, x0)
        if ok[0]:
            n_ok += 1
            assert fast is not None
            np.testing.assert_array_equal(fast, x[0])
        else:
            assert fast is None
    assert 300 < n_ok < 1500  # both accepted and rejected slots were compared
