"""Small synthetic contract tables for tests and examples (not a simulator).

:func:`make_frame` builds a DataFrame that follows the data contract, with CIRs
of the right length, type and period for each device profile, so tests of any
layer can start from valid data and break one thing at a time.  The values are
plausible but not physical: use :mod:`uwbml.sim` for simulated measurements.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from ..devices import get_device
from ..errors import InvalidValueError
from ..rng import RNGLike, as_generator

__all__ = ["make_frame"]

_SPEED_OF_LIGHT_M_S = 299_792_458.0


def make_frame(
    n_epochs: int = 3,
    *,
    devices: Sequence[str] = ("dw1000", "3db"),
    n_anchors: int = 4,
    cir: bool = True,
    rng: RNGLike = 0,
) -> pd.DataFrame:
    """Build a contract-valid DataFrame of ``n_epochs * len(devices) * n_anchors`` rows.

    Each device ranges a tag against the same anchors (one session per device).
    CIRs have the profile's default buffer length (``cir_taps``), a noise floor
    and one pulse at the first-path index; ``cir_im`` is None for real-valued
    devices.  Float columns are float64, so writing them exercises the casts.

    Parameters
    ----------
    n_epochs : int, default 3
        Tag positions per device.
    devices : sequence of str, default ("dw1000", "3db")
        Device profile ids.
    n_anchors : int, default 4
        Anchors on a 10 m x 8 m rectangle at 2.5 m height.
    cir : bool, default True
        Include ``cir_re`` / ``cir_im`` / ``cir_period_ns`` / ``fp_index``.
    rng : Generator, int or None, default 0
        Random state (see :func:`uwbml.rng.as_generator`).

    Returns
    -------
    pandas.DataFrame
    """
    if n_epochs < 1 or n_anchors < 1:
        raise InvalidValueError(f"n_epochs and n_anchors must be >= 1, got {n_epochs} and {n_anchors}")
    gen = as_generator(rng)
    corners = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 8.0], [0.0, 8.0]])
    anchors = np.column_stack(
        [
            corners[np.arange(n_anchors) % 4] + 0.5 * (np.arange(n_anchors) // 4)[:, None],
            np.full(n_anchors, 2.5),
        ]
    )
    parts = []
    for device_id in devices:
        profile = get_device(device_id)
        tags = np.column_stack(
            [gen.uniform(1, 9, n_epochs), gen.uniform(1, 7, n_epochs), np.full(n_epochs, 1.2)]
        )
        epoch = np.repeat(np.arange(n_epochs), n_anchors)
        a = np.tile(np.arange(n_anchors), n_epochs)
        true_d = np.linalg.norm(anchors[a] - tags[epoch], axis=1)
        los = gen.random(len(a)) < 0.7
        bias = np.where(los, 0.0, gen.uniform(0.1, 0.8, len(a)))
        frame = pd.DataFrame(
            {
                "dataset": "sim",
                "session": f"{device_id}-s0",
                "epoch": epoch.astype(np.int64),
                "time_s": epoch * 0.1 + a * 0.01,
                "device": device_id,
                "anchor_id": [f"a{i}" for i in a],
                "anchor_x_m": anchors[a, 0],
                "anchor_y_m": anchors[a, 1],
                "anchor_z_m": anchors[a, 2],
                "measured_distance_m": true_d + bias + gen.normal(0.0, 0.05, len(a)),
                "tag_id": "t0",
                "tag_x_m": tags[epoch, 0],
                "tag_y_m": tags[epoch, 1],
                "tag_z_m": tags[epoch, 2],
                "true_distance_m": true_d,
                "los": los,
                "condition": np.where(los, "los", "drywall"),
                "rx_power_dbm": -80.0 - 20 * np.log10(true_d) - 3.0 * ~los,
                "fp_power_dbm": -82.0 - 20 * np.log10(true_d) - 8.0 * ~los,
                "noise_std": np.full(len(a), 0.01),
                "diag": [
                    {"std_noise": 0.01, "max_growth_cir": float(g)}
                    for g in gen.uniform(500, 900, len(a))
                ],
                "truth_fp_index": np.zeros(len(a)),
            }
        )
        if cir:
            n_taps = profile.cir_taps
            lo, hi = profile.toa.first_path_index
            fp = gen.uniform(lo, hi, len(a))
            taps = np.arange(n_taps)
            pulse = np.exp(-0.5 * ((taps[None, :] - fp[:, None]) / 1.5) ** 2)
            re = pulse + gen.normal(0.0, 0.01, (len(a), n_taps))
            im = (
                0.5 * pulse + gen.normal(0.0, 0.01, (len(a), n_taps))
                if profile.cir_complex
                else None
            )
            frame["cir_re"] = list(re)
            frame["cir_im"] = list(im) if im is not None else [None] * len(a)
            frame["cir_period_ns"] = profile.cir_period_ns
            frame["fp_index"] = fp + gen.normal(0.0, 0.3, len(a))
            frame["truth_fp_index"] = fp
        parts.append(frame)
    return pd.concat(parts, ignore_index=True)
