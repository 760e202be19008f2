"""Open-world cases made of real measurements: a shared dataset plus one generated effect.

:func:`inject_real` adds one effect of :mod:`uwbml.diagnosis.open_world` (``anchor_scale``,
``time_step`` or ``time_drift``) to a shared measured dataset (Hanyang 2025 static,
subsampled to at most :data:`REAL_MAX_ROWS` rows; Kolakowski 2018 without its CIR columns).
Its noise is not known, so ``noise_m`` is NaN: the reference is the loop's final RMSE on the
clean frame (:func:`real_frame`), passed to :func:`~uwbml.diagnosis.open_world_check.check_case`
as ``reference_m``, with the clean report's steps as ``background``.
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import numpy as np
import pandas as pd

from uwbml.paths import data_root

from ..errors import InvalidValueError
from .open_world_core import (
    _DRIFT_ACCEPT,
    _STEP_ACCEPT,
    OpenWorldCase,
    _anchor_scale,
    _codes,
    _component,
    _finish,
    _rms,
    _scale_text,
)

__all__ = ["REAL_AMPLITUDE_RATIO", "REAL_CASES", "REAL_MAX_ROWS", "inject_real", "real_frame"]

#: injected RMS of a real-data case, in units of the clean residual's robust spread
REAL_AMPLITUDE_RATIO = (1.2, 2.0)
#: most rows of a real frame
REAL_MAX_ROWS = 10_000

# ---- real data with an injected effect ------------------------------------------------
#: (dataset, effect) pairs of :func:`inject_real`
#: (dataset, effect) pairs run by the tests.  Hanyang 2025 has one anchor and its clean
#: residual already depends on the distance in a nonlinear way, so an injected range scale
#: there (``inject_real("hanyang2025", "anchor_scale", ...)``, still available) is not
#: identifiable: clean ``g(d)`` plus ``k d`` is just another smooth of the distance.
REAL_CASES: tuple[tuple[str, str], ...] = (
    ("hanyang2025", "time_step"),
    ("hanyang2025", "time_drift"),
    ("kolakowski2018", "anchor_scale"),
    ("kolakowski2018", "time_step"),
)
_REAL_DATASETS = ("hanyang2025", "kolakowski2018")
_REAL_EFFECTS = ("anchor_scale", "time_step", "time_drift")


@lru_cache(maxsize=4)
def _load_real(dataset: str, root: str) -> pd.DataFrame | None:
    from uwbml.io.importers import read_hanyang2025_static, read_kolakowski2018

    folder = Path(root) / dataset
    if not folder.is_dir():
        return None
    if dataset == "hanyang2025":
        frame = read_hanyang2025_static(folder, errors="skip").frame
    else:
        frame = read_kolakowski2018(folder).frame.drop(columns=["cir_re", "cir_im"])
    # deterministic subsample: every k-th range of each session (in time order), so that
    # every geometry and the whole of each session's time span stay represented
    frame = frame.sort_values(["session", "time_s"], kind="stable")
    k = math.ceil(len(frame) / REAL_MAX_ROWS)
    frame = frame[frame.groupby("session", sort=False).cumcount().to_numpy() % k == 0]
    return frame.reset_index(drop=True)


def _check_real(dataset: str, effect: str | None = None) -> None:
    if dataset not in _REAL_DATASETS:
        raise InvalidValueError(
            f"unknown real dataset {dataset!r}; choose one of {', '.join(_REAL_DATASETS)}"
        )
    if effect is not None and effect not in _REAL_EFFECTS:
        raise InvalidValueError(
            f"unknown injected effect {effect!r}; choose one of {', '.join(_REAL_EFFECTS)}"
        )


def real_frame(dataset: str, root: str | Path | None = None) -> pd.DataFrame | None:
    """A shared measured dataset as the clean frame of the real-data cases.

    Parameters
    ----------
    dataset : {"hanyang2025", "kolakowski2018"}
        Hanyang 2025 static ranges (``errors="skip"``), subsampled to at most
        :data:`REAL_MAX_ROWS` rows (every k-th range of each session); Kolakowski 2018
        without ``cir_re`` / ``cir_im``.
    root : path, optional
        Data root; default :func:`uwbml.paths.data_root` (``required=False``).

    Returns
    -------
    pandas.DataFrame or None
        A copy (the parsed files are cached); None when the data root or the dataset's
        folder is absent.
    """
    _check_real(dataset)
    root = data_root(required=False) if root is None else Path(root)
    if root is None:
        return None
    frame = _load_real(dataset, str(root))
    return None if frame is None else frame.copy()


def inject_real(
    dataset: str, effect: str, seed: int, *, root: str | Path | None = None
) -> OpenWorldCase | None:
    """A shared measured dataset with one generated effect added to its measured ranges.

    Parameters
    ----------
    dataset : {"hanyang2025", "kolakowski2018"}
        See :func:`real_frame`.
    effect : {"anchor_scale", "time_step", "time_drift"}
        ``anchor_scale``: per-anchor range scale ``k_a * d`` (centred as in the
        ``anchor_scale`` family when there are several anchors; Hanyang has one, so it is a
        global scale there, confounded with its clean distance structure: see
        :data:`REAL_CASES`).  ``time_step``: every range steps at a time since its
        session's start drawn in 30-70 % of the median session length.  ``time_drift``:
        every range drifts as ``b * (time since its session's start)`` (warm-up).
    seed : int
        Draws the effect's parameters (sign, size, scales, change time).
    root : path, optional
        Data root.

    Returns
    -------
    OpenWorldCase or None
        ``noise_m`` is NaN: the reference is the loop's final RMSE on :func:`real_frame`
        (pass it to :func:`check_case` as ``reference_m``, with that report's steps as
        ``background``).  The injected RMS over all rows is 1.2-2x the clean residual's
        robust spread (1.4826 MAD of measured - true).  None when the data are absent.
    """
    _check_real(dataset, effect)
    clean = real_frame(dataset, root)
    if clean is None:
        return None
    gen = np.random.default_rng(seed)
    resid = clean["measured_distance_m"].to_numpy(float) - clean["true_distance_m"].to_numpy(float)
    spread = 1.4826 * float(np.median(np.abs(resid - np.median(resid))))
    rms = float(gen.uniform(*REAL_AMPLITUDE_RATIO)) * spread
    measured = clean["measured_distance_m"].to_numpy(float)
    if effect == "anchor_scale":
        several = clean["anchor_id"].nunique() > 1
        off, _ = _anchor_scale(gen, clean, rms, centre=several)
        accept = [("scale", "anchor_id")] + ([] if several else [("scale", "global")])
        off = off if (measured + off).min() >= 0 else -off  # keep every range >= 0
        a, ids = _codes(clean["anchor_id"])
        d = clean["true_distance_m"].to_numpy(float)
        k = np.bincount(a, off * d, len(ids)) / np.bincount(a, d**2, len(ids))
        effects = [_component(off, accept, _scale_text(ids, k))]
    else:
        t = pd.to_numeric(clean["time_s"]).to_numpy(float)
        t_in = t - clean.groupby("session")["time_s"].transform("min").to_numpy(float)
        span = float(np.median(clean.groupby("session")["time_s"].agg(np.ptp)))
        sign = float(gen.choice([-1.0, 1.0]))
        t0 = float(gen.uniform(0.3, 0.7)) * span
        on = t_in > t0
        shape = (
            np.where(on, 1.0 / math.sqrt(on.mean()), 0.0)
            if effect == "time_step"
            else t_in / _rms(t_in)
        )
        if (measured - rms * shape).min() < 0:  # keep every range >= 0
            sign = 1.0
        off = sign * rms * shape
        if effect == "time_step":
            text = f"every range steps by {off.max() + off.min():+.3f} m at {t0:.1f} s after its session's start"
            effects = [_component(off, _STEP_ACCEPT, text)]
        else:
            text = f"every range drifts by {1e3 * sign * rms / _rms(t_in):+.2f} mm/s from its session's start"
            effects = [_component(off, _DRIFT_ACCEPT, text)]
    desc = (
        f"real {dataset} ({len(clean)} rows, clean robust spread {spread:.3f} m) with an "
        f"injected {effect}"
    )
    return _finish(
        f"real-{dataset}-{effect}-{seed}",
        f"real:{dataset}",
        seed,
        clean,
        math.nan,
        effects,
        gen,
        desc,
    )


