"""The link budget of a range relative to its chip's LOS calibration (dB beyond free space).

A material on the direct path attenuates it, and that attenuation is a property of the
channel, not of the chip; but it is invisible in a CIR shape normalised to its own noise
floor or peak, and a raw power is in chip units.  The LOS rows at known distances that
calibrate the antenna delay also give each chip's LOS link budget (:func:`los_link_budget`),
and a range's first-path / peak loss beyond free space relative to it
(:func:`link_loss_columns`) is comparable across chips.

Used by :class:`uwbml.features.representation.AgnosticLinkFeatures` (the exportable
representation, with the antenna-delay offset) and by
:class:`uwbml.features.link_budget_features.LinkBudgetFeatures` (any base representation plus these
columns: the cross-platform harness's ``augment: link_budget``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["MIN_DISTANCE_M", "link_loss_columns", "los_link_budget"]

#: measured distances are floored here before the free-space term (m): a range of 0 or less
#: (a wrapped or failed ranging) must not give -inf dB
MIN_DISTANCE_M = 0.1


def los_link_budget(fp_snr_db: np.ndarray, peak_snr_db: np.ndarray, true_distance_m: np.ndarray,
                    device: np.ndarray, devices=None) -> dict[str, dict[str, float]]:
    """Per-device LOS link budget: ``{"fp": median(fp_snr_db + 20 log10 d_true), "peak": ...}`` (dB).

    All arrays are of the LOS calibration rows (shape (n,)); ``devices`` (default: the
    sorted distinct ``device`` values) orders the result.
    """
    dev = np.asarray(device).astype(str)
    pl = 20.0 * np.log10(np.asarray(true_distance_m, dtype=float))
    fp = np.asarray(fp_snr_db, dtype=float) + pl
    pk = np.asarray(peak_snr_db, dtype=float) + pl
    out = {}
    for d in (sorted(set(dev)) if devices is None else devices):
        m = dev == str(d)
        out[str(d)] = {"fp": float(np.median(fp[m])), "peak": float(np.median(pk[m]))}
    return out


def link_loss_columns(fp_snr_db: np.ndarray, peak_snr_db: np.ndarray, measured_distance_m: np.ndarray,
                      budget_fp_db: np.ndarray, budget_peak_db: np.ndarray) -> np.ndarray:
    """``[d, fp_loss_db, peak_loss_db]`` per row, shape (n, 3): ``d`` the measured distance floored
    at :data:`MIN_DISTANCE_M`, ``fp_loss_db = budget_fp - (fp_snr_db + 20 log10 d)`` (about 0 in
    LOS, the obstruction's attenuation otherwise), ``peak_loss_db`` likewise."""
    d = np.maximum(np.asarray(measured_distance_m, dtype=float), MIN_DISTANCE_M)
    pl = 20 * np.log10(d)
    return np.c_[d, budget_fp_db - (fp_snr_db + pl), budget_peak_db - (peak_snr_db + pl)]
