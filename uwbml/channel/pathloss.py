"""Path loss and shadowing (pure functions, SI units).

The direct path follows Friis free-space loss at the device's centre frequency;
the diffuse multipath energy relative to it follows the environment's path-loss
exponent (IEEE 802.15.4a report sec. II: PL(d) = PL0 + 10 n log10(d/d0)).  Using
Friis for PL0 avoids the unverified CM3-CM6 PL0 values of the MiXiM port (see
``../shared/reference/ieee802154a_sv_params.yaml``, path_loss caveat).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "SPEED_OF_LIGHT_M_S",
    "free_space_path_loss_db",
    "log_distance_path_loss_db",
    "multipath_to_direct_ratio_db",
]

SPEED_OF_LIGHT_M_S = 299_792_458.0


def free_space_path_loss_db(distance_m, centre_freq_hz: float) -> np.ndarray:
    """Friis free-space path loss ``20 log10(4 pi d f / c)`` in dB.

    >>> round(float(free_space_path_loss_db(1.0, 6.4896e9)), 2)
    48.68
    """
    d = np.maximum(np.asarray(distance_m, dtype=float), 1e-3)
    return 20.0 * np.log10(4.0 * np.pi * d * centre_freq_hz / SPEED_OF_LIGHT_M_S)


def log_distance_path_loss_db(distance_m, pl0_db: float, exponent: float, d0_m: float = 1.0) -> np.ndarray:
    """``PL0 + 10 n log10(d / d0)`` in dB (802.15.4a eq. (3), no shadowing)."""
    d = np.maximum(np.asarray(distance_m, dtype=float), 1e-3)
    return pl0_db + 10.0 * exponent * np.log10(d / d0_m)


def multipath_to_direct_ratio_db(distance_m, k0_db: float, exponent: float) -> np.ndarray:
    """Diffuse-to-direct energy ratio (dB) at distance ``d``.

    The direct path decays with exponent 2 (Friis) and the total with the
    environment's exponent ``n``, so the ratio of diffuse to direct energy
    changes as ``d^(2 - n)``; ``-k0_db`` is its value at 1 m (Rician K-factor
    ``k0_db`` at 1 m).
    """
    d = np.maximum(np.asarray(distance_m, dtype=float), 1e-3)
    return -k0_db + 10.0 * (2.0 - exponent) * np.log10(d)
