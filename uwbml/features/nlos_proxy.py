"""NLOS probability from what a tag measures, without ground truth (the env's ``nlos_prob``).

Moved here from :mod:`uwbml.envs.anchor_selection` (issue 17): it is a feature of a link,
not part of an environment.
"""

from __future__ import annotations

import numpy as np

__all__ = ["nlos_proxy"]

# gap in dB and |residual| in m at which each part says 0.5
_GAP_MID_DB, _GAP_SCALE_DB = 6.0, 1.5
_RES_MID_M, _RES_SCALE_M = 0.3, 0.1


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(x, -50.0, 50.0)))


def nlos_proxy(rx_power_dbm, fp_power_dbm, residual_m=None) -> np.ndarray:
    """NLOS probability from what a tag measures (no ground truth).

    ``p_power = sigmoid((rx - fp - 6 dB) / 1.5 dB)`` -- the received-minus-first-path
    power gap, about 0-3 dB in LOS and large when the direct path is attenuated
    (the 6 dB midpoint is the usual Decawave rule of thumb) -- combined, where the
    anchor's fix residual ``r`` is known (finite), with ``p_res = sigmoid((|r| -
    0.3 m) / 0.1 m)`` as ``1 - (1 - p_power)(1 - p_res)``.

    Parameters
    ----------
    rx_power_dbm, fp_power_dbm : array_like of shape (n,)
    residual_m : array_like of shape (n,), optional (NaN = unknown)

    Returns
    -------
    ndarray of shape (n,), in [0, 1]

    Examples
    --------
    >>> np.round(nlos_proxy([-80.0, -80.0], [-81.0, -95.0]), 3).tolist()
    [0.034, 0.998]
    """
    gap = np.asarray(rx_power_dbm, dtype=float) - np.asarray(fp_power_dbm, dtype=float)
    p = _sigmoid((gap - _GAP_MID_DB) / _GAP_SCALE_DB)
    if residual_m is not None:
        r = np.asarray(residual_m, dtype=float)
        p_res = _sigmoid((np.abs(r) - _RES_MID_M) / _RES_SCALE_M)
        p = np.where(np.isfinite(r), 1.0 - (1.0 - p) * (1.0 - p_res), p)
    return np.where(np.isfinite(p), p, 0.5)
