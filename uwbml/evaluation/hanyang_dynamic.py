"""Position accuracy on the Hanyang 2025 dynamic runs, against the authors' LS and ESKF.

Each dynamic run (``Dynamic_measurements/{LOS,NLOS}/Trajectory_<T>/Case_<N>/``,
CARD.md) holds the ranges of one tag to four anchors, an RTK ground-truth
trajectory and the dataset authors' own position outputs ``LS.csv`` (least
squares) and ``ESKF.csv`` (error-state Kalman filter).  This module localises
the tag with the :mod:`uwbml.localization` engine and the
:mod:`uwbml.mitigation.nlos` baselines, and scores every method, ours and the
authors', with one function (:func:`position_metrics`) against one truth
(:func:`truth_at`).

Choices
-------
Epochs (:func:`form_epochs`)
    The four anchors range one after another (a few ms apart, about 10 Hz per
    anchor), so there is no common timestamp.  Every range of a *reference
    anchor* (default: the one with the most ranges in the run) opens an epoch
    at its time; every other anchor contributes its range *nearest in time*
    (found with ``np.searchsorted``), if that range is at most ``max_dt_s``
    (default 0.05 s, half a ranging cycle) away.  Epochs in which any anchor
    has no such range are dropped and counted (``n_dropped_stale``, and per
    anchor), never silently.  At walking speed (about 1 m/s) the few-ms offset
    inside a cycle moves the tag by millimetres, which is ignored.  A looser
    tolerance keeps more epochs but mixes cycles: with ``max_dt_s = 0.2`` the
    ``none`` RMSE on the full runs grows from 1.1-3.3 m to 2.9-6.1 m.  The
    authors' LS / ESKF rows are scored at all their own output times inside
    our epochs' time span, so they include epochs that we drop.
Frame and truth (:func:`truth_at`)
    The RTK trajectory lives in its own frame; the importer fits the rigid
    transform into the anchor frame per run
    (:func:`~uwbml.io.importers.hanyang2025.fit_trajectory_frame`: yaw, x/y/z
    offset, optional y mirror).  The same transform, applied to the
    trajectory linearly interpolated at any time, is the truth for our epochs
    and for the authors' LS / ESKF rows.  The authors' outputs are in the
    anchor frame (they start within about 0.1 m of the transformed truth), so
    they are compared without any further fitting.  Caveat: the frame is
    fitted to the measured ranges, which favours range-based estimates
    (ours and the authors' LS alike) by absorbing a common range offset.
Dimension (:func:`choose_dims`)
    The anchors stand at two or three heights (0.5 m to 1.97 m), so 3-D is
    determined (the four anchors are not coplanar) and the authors' LS and
    ESKF outputs carry a varying ``z``, i.e. they solve in 3-D: the primary
    comparison is 3-D (``dims = 3``, ``rmse_m`` the 3-D error), with the
    horizontal error of every method in ``rmse_h_m``.  With four anchors in
    3-D there is only one anchor subset of size ``D + 1``, so ``chen`` equals
    ``none`` and ``los_only`` / ``p4`` fall back to all anchors as soon as one
    anchor is flagged; the ``*_2d`` methods therefore also localise
    horizontally, with the ranges projected onto the horizontal plane for an
    assumed tag height ``tag_height_m`` (1.0 m, CARD.md; a constant, not the
    truth), where three-anchor subsets exist.
NLOS flag (:func:`power_nlos_flag`)
    There are no CIRs; a range is flagged NLOS when the total received power
    exceeds the first-path power by more than ``threshold_db`` (6 dB; DW1000
    User Manual sec. 4.7: a difference above 6 dB suggests NLOS, above 10 dB
    likely NLOS).  A range without a finite power reading is not flagged.
PEB
    Cramer-Rao bound (:func:`~uwbml.localization.position_error_bound`) at the
    true positions, with one LOS range standard deviation for all runs: the
    robust standard deviation (1.4826 x MAD) of ``measured - true`` range over
    the ranges of the LOS runs in the evaluated windows (``range_std_source``
    in the rows says so).  It bounds a single-epoch unbiased estimator; the
    ESKF, which uses a motion model, is not bound by it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import ConfigError, DataValidationError, InvalidValueError
from ..localization import localize, position_error_bound
from ..mitigation.nlos import chen_weighted, los_only, p4_mitigation
from ..paths import data_root

__all__ = [
    "Epochs",
    "form_epochs",
    "power_nlos_flag",
    "choose_dims",
    "truth_at",
    "position_metrics",
    "hanyang_dynamic_comparison",
    "NLOS_POWER_THRESHOLD_DB",
    "QUICK_SECONDS",
]

#: rx - first-path power above which a range is flagged NLOS, dB (DW1000 UM 4.7)
NLOS_POWER_THRESHOLD_DB = 6.0
#: length of each run's evaluated window in quick mode, seconds
QUICK_SECONDS = 30.0
#: robust standard deviation of a normal sample from its median absolute deviation
_MAD_TO_STD = 1.4826
_AUTHOR_FILES = ("LS", "ESKF")


# ---- epochs ----------------------------------------------------------------------
@dataclass(frozen=True)
class Epochs:
    """Ranges grouped into localisation epochs (see :func:`form_epochs`).

    Attributes
    ----------
    time_s : ndarray of shape (E,)
        Epoch times (the reference anchor's range times), seconds.
    rows : ndarray of shape (E, N), int
        Index into the input arrays of the range each anchor contributes.
    reference : int
        The reference anchor (column of ``rows``).
    n_candidates : int
        Reference ranges, i.e. epochs before dropping.
    n_dropped_stale : int
        Epochs dropped because some anchor had no range within ``max_dt_s``.
    stale_by_anchor : ndarray of shape (N,), int
        For each anchor, the candidate epochs in which it was missing or stale
        (an epoch can count for several anchors).
    """

    time_s: np.ndarray
    rows: np.ndarray
    reference: int
    n_candidates: int
    n_dropped_stale: int
    stale_by_anchor: np.ndarray


def form_epochs(
    time_s,
    anchor_index,
    n_anchors: int,
    *,
    reference: int | None = None,
    max_dt_s: float = 0.05,
) -> Epochs:
    """Group sequential ranges into epochs around a reference anchor's ranges.

    Every range of anchor ``reference`` opens an epoch at its time ``t``; each
    other anchor contributes its range nearest to ``t`` if ``|dt| <= max_dt_s``.
    Epochs where an anchor has no such range are dropped and counted.

    Parameters
    ----------
    time_s : array_like of shape (R,)
        Range times, seconds (any order).
    anchor_index : array_like of int, shape (R,)
        Anchor of each range, ``0 .. n_anchors - 1``.
    n_anchors : int
        Number of anchors ``N``.
    reference : int, optional
        Reference anchor; default the anchor with the most ranges (lowest index
        on ties).
    max_dt_s : float, default 0.05
        Largest time offset of a contributing range from the epoch time, seconds.

    Returns
    -------
    Epochs

    Raises
    ------
    ValueError
        Mismatched shapes, non-finite times, an anchor index outside
        ``0 .. n_anchors - 1``, a bad ``reference`` or a non-positive ``max_dt_s``.

    Examples
    --------
    >>> ep = form_epochs([0.0, 0.01, 0.1, 0.3], [0, 1, 0, 1], 2, reference=0)
    >>> ep.rows.tolist(), ep.n_dropped_stale
    ([[0, 1]], 1)
    """
    t = np.asarray(time_s, dtype=float)
    a = np.asarray(anchor_index)
    if t.ndim != 1 or a.shape != t.shape:
        raise InvalidValueError(
            f"time_s and anchor_index must be 1-D of equal length, got shapes {t.shape} "
            f"and {a.shape}"
        )
    if not np.all(np.isfinite(t)):
        raise InvalidValueError("time_s must be finite; drop ranges without a timestamp first")
    if int(n_anchors) != n_anchors or n_anchors < 1:
        raise InvalidValueError(f"n_anchors must be a positive integer, got {n_anchors!r}")
    if a.size and (not np.issubdtype(a.dtype, np.integer) or a.min() < 0 or a.max() >= n_anchors):
        raise InvalidValueError(f"anchor_index must hold integers in 0..{n_anchors - 1}")
    if not (np.isfinite(max_dt_s) and max_dt_s > 0):
        raise InvalidValueError(f"max_dt_s must be > 0 seconds, got {max_dt_s!r}")
    counts = np.bincount(a, minlength=n_anchors)
    if reference is None:
        reference = int(np.argmax(counts))
    if int(reference) != reference or not 0 <= reference < n_anchors:
        raise InvalidValueError(
            f"reference must be an anchor index in 0..{n_anchors - 1}, got {reference!r}"
        )
    ref_rows = np.flatnonzero(a == reference)
    ref_rows = ref_rows[np.argsort(t[ref_rows], kind="stable")]
    t_ep = t[ref_rows]
    rows = np.full((len(t_ep), n_anchors), -1, dtype=np.int64)
    rows[:, reference] = ref_rows
    for j in range(n_anchors):
        if j == reference or counts[j] == 0:
            continue
        idx = np.flatnonzero(a == j)
        idx = idx[np.argsort(t[idx], kind="stable")]
        tj = t[idx]
        k = np.searchsorted(tj, t_ep)
        lo = np.clip(k - 1, 0, len(tj) - 1)
        hi = np.clip(k, 0, len(tj) - 1)
        pick = np.where(np.abs(tj[hi] - t_ep) < np.abs(tj[lo] - t_ep), hi, lo)
        near = np.abs(tj[pick] - t_ep) <= max_dt_s
        rows[near, j] = idx[pick[near]]
    missing = rows < 0
    keep = ~missing.any(axis=1)
    return Epochs(
        time_s=t_ep[keep],
        rows=rows[keep],
        reference=int(reference),
        n_candidates=len(t_ep),
        n_dropped_stale=int((~keep).sum()),
        stale_by_anchor=missing.sum(axis=0),
    )


# ---- flags, dimension, truth, metrics ----------------------------------------------
def power_nlos_flag(rx_power_dbm, fp_power_dbm, threshold_db: float = NLOS_POWER_THRESHOLD_DB):
    """NLOS flag from the received minus first-path power (DW1000 User Manual 4.7).

    Parameters
    ----------
    rx_power_dbm, fp_power_dbm : array_like, same shape
        Total received and first-path power, dBm.
    threshold_db : float, default :data:`NLOS_POWER_THRESHOLD_DB`
        Flag where ``rx - fp > threshold_db``.

    Returns
    -------
    ndarray of bool
        True = NLOS; False where either power is not finite (no evidence).
    """
    diff = np.asarray(rx_power_dbm, dtype=float) - np.asarray(fp_power_dbm, dtype=float)
    with np.errstate(invalid="ignore"):
        return np.isfinite(diff) & (diff > threshold_db)


def choose_dims(anchors, *, min_height_ratio: float = 0.1) -> int:
    """2 or 3: whether the anchors' heights spread enough to solve for height.

    Parameters
    ----------
    anchors : array_like of shape (N, 3)
        Anchor positions, metres.
    min_height_ratio : float, default 0.1
        3-D needs the smallest principal spread of the anchors (the standard
        deviation across their best-fit plane) to be at least this fraction of
        the largest one; otherwise 3-D is ill-conditioned (coplanar or
        equal-height anchors) and 2-D is chosen.

    Returns
    -------
    int
    """
    a = np.asarray(anchors, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3 or len(a) < 3:
        raise InvalidValueError(f"anchors must have shape (N >= 3, 3), got {a.shape}")
    sv = np.linalg.svd(a - a.mean(axis=0), compute_uv=False)
    return 3 if len(a) >= 4 and sv[-1] >= min_height_ratio * sv[0] else 2


def _frame_transform(points: np.ndarray, frame: dict) -> np.ndarray:
    # the model of fit_trajectory_frame: tag = Rz(yaw) diag(1, +-1, 1) p + t
    x = points[:, 0]
    y = points[:, 1] * (-1.0 if frame["mirror_y"] else 1.0)
    c, s = np.cos(frame["yaw_rad"]), np.sin(frame["yaw_rad"])
    return np.column_stack(
        [
            c * x - s * y + frame["tx_m"],
            s * x + c * y + frame["ty_m"],
            points[:, 2] + frame["tz_m"],
        ]
    )


def truth_at(case_dir, frame: dict, time_s, *, max_gap_s: float = 0.5):
    """RTK ground truth in the anchor frame at arbitrary times.

    Parameters
    ----------
    case_dir : str or path-like
        A run folder holding ``trajectory.csv`` (``timestamp`` ns, ``x, y, z``).
    frame : dict
        Fitted transform of the run (``counts["frames"][run]`` of
        :func:`~uwbml.io.importers.hanyang2025.read_hanyang2025_dynamic`).
    time_s : array_like of shape (M,)
        Times, seconds (Unix).
    max_gap_s : float, default 0.5
        Times outside the trajectory, or between samples further apart than
        this, get NaN (the importer's rule).

    Returns
    -------
    ndarray of shape (M, 3)
        Metres, anchor frame; NaN rows where there is no truth.
    """
    path = Path(case_dir) / "trajectory.csv"
    if not path.is_file():
        raise DataValidationError(f"{case_dir}: no trajectory.csv, so there is no ground truth")
    tr = pd.read_csv(path, usecols=["timestamp", "x", "y", "z"]).sort_values("timestamp")
    tt = tr["timestamp"].to_numpy(float) / 1e9
    p = tr[["x", "y", "z"]].to_numpy(float)
    t = np.asarray(time_s, dtype=float)
    k = np.clip(np.searchsorted(tt, t), 1, len(tt) - 1)
    bad = (t < tt[0]) | (t > tt[-1]) | (tt[k] - tt[k - 1] > max_gap_s)
    out = _frame_transform(np.column_stack([np.interp(t, tt, p[:, j]) for j in range(3)]), frame)
    out[bad] = np.nan
    return out


def position_metrics(estimate, truth, dims: int) -> dict:
    """Error statistics of estimated positions, in ``dims`` and horizontally.

    Parameters
    ----------
    estimate, truth : array_like of shape (M, >= dims)
        Positions, metres.  Rows where either is not finite are counted in
        ``n_failed`` and left out of the statistics.
    dims : {2, 3}
        Coordinates in which the error is measured (``rmse_m``, ``mean_m``,
        ``p95_m``); ``rmse_h_m`` always uses x, y.

    Returns
    -------
    dict
        ``rmse_m``, ``mean_m``, ``p95_m``, ``rmse_h_m`` (metres, NaN if no
        finite row), ``n_epochs`` (rows scored) and ``n_failed``.
    """
    est = np.asarray(estimate, dtype=float)[:, :dims]
    tru = np.asarray(truth, dtype=float)[:, :dims]
    ok = np.isfinite(est).all(axis=1) & np.isfinite(tru).all(axis=1)
    err = np.linalg.norm(est[ok] - tru[ok], axis=1)
    err_h = np.linalg.norm(est[ok, :2] - tru[ok, :2], axis=1)
    nan = float("nan")
    return {
        "rmse_m": float(np.sqrt(np.mean(err**2))) if ok.any() else nan,
        "mean_m": float(err.mean()) if ok.any() else nan,
        "p95_m": float(np.percentile(err, 95)) if ok.any() else nan,
        "rmse_h_m": float(np.sqrt(np.mean(err_h**2))) if ok.any() else nan,
        "n_epochs": int(ok.sum()),
        "n_failed": int((~ok).sum()),
    }


# ---- the comparison --------------------------------------------------------------
def _dataset_dir(root) -> Path | None:
    if root is not None:
        base = Path(root)
    else:
        dr = data_root(required=False)
        if dr is None:
            return None
        base = dr / "hanyang2025"
    for cand in (base, base / "hanyang2025"):
        if (cand / "Dynamic_measurements").is_dir():
            return cand
    return None


def _read_author_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    tab = pd.read_csv(path)
    missing = [c for c in ("timestamp", "x", "y", "z") if c not in tab.columns]
    if missing:
        raise DataValidationError(f"{path}, line 1: header lacks {', '.join(map(repr, missing))}")
    return tab["timestamp"].to_numpy(float) / 1e9, tab[["x", "y", "z"]].to_numpy(float)


def _run_methods(anchors, ranges, nlos, dims) -> dict[str, np.ndarray]:
    """Positions (E, dims) of every method on one run's epochs."""
    a = anchors[:, :dims]
    return {
        # regularised GN, c = 0.1, reg point = anchor median (P4 sec. III-A)
        "none": localize(a, ranges).position,
        "chen": chen_weighted(a, ranges)[0],
        "los_only_powerflag": los_only(a, ranges, nlos)[0],
        "p4_powerflag": p4_mitigation(a, ranges, nlos)[0],
    }


def _horizontal_ranges(anchors, ranges, tag_height_m) -> np.ndarray:
    dz2 = (anchors[:, 2] - tag_height_m) ** 2
    # a range shorter than the height difference projects to 0 (it is too short)
    return np.sqrt(np.maximum(ranges**2 - dz2[None, :], 0.0))


def _evaluate_run(
    run: str,
    case_dir: Path,
    table: pd.DataFrame,
    frame: dict,
    *,
    window_s: float | None,
    max_dt_s: float,
    threshold_db: float,
    tag_height_m: float,
) -> tuple[list[dict], dict]:
    ids = sorted(table["anchor_id"].unique(), key=lambda s: (len(s), s))
    anchor_index = table["anchor_id"].map({k: i for i, k in enumerate(ids)}).to_numpy()
    t = table["time_s"].to_numpy(float)
    if window_s is not None:
        keep = t <= t.min() + window_s
        table, t, anchor_index = table[keep], t[keep], anchor_index[keep]
    pos_cols = ["anchor_x_m", "anchor_y_m", "anchor_z_m"]
    layout = table.groupby("anchor_id")[pos_cols].agg(["min", "max"])
    if not np.allclose(layout.xs("min", axis=1, level=1), layout.xs("max", axis=1, level=1)):
        raise DataValidationError(f"{run}: an anchor moves during the run; expected a fixed layout")
    anchors = table.groupby("anchor_id")[pos_cols].first().loc[ids].to_numpy(float)
    ep = form_epochs(t, anchor_index, len(ids), max_dt_s=max_dt_s)
    ranges = table["measured_distance_m"].to_numpy(float)[ep.rows]
    nlos = power_nlos_flag(
        table["rx_power_dbm"].to_numpy(float)[ep.rows],
        table["fp_power_dbm"].to_numpy(float)[ep.rows],
        threshold_db,
    )
    truth = truth_at(case_dir, frame, ep.time_s)
    dims = choose_dims(anchors)
    common = {
        "run": run,
        "condition": str(table["condition"].iloc[0]),
        "reference_anchor": ids[ep.reference],
        "n_dropped_stale": ep.n_dropped_stale,
        "nlos_flag_rate": float(nlos.mean()) if nlos.size else float("nan"),
    }
    rows: list[dict] = []
    peb_truth = {d: truth[:, :d] for d in (2, 3)}
    for variant, d, a, r in (
        ("", dims, anchors, ranges),
        ("_2d", 2, anchors, _horizontal_ranges(anchors, ranges, tag_height_m)),
    ):
        if variant == "_2d" and dims == 2:
            continue
        for method, pos in _run_methods(a, r, nlos, d).items():
            rows.append(
                {**common, "method": method + variant, "dims": d}
                | position_metrics(pos, peb_truth[d], d)
            )
    t0, t1 = float(ep.time_s.min()), float(ep.time_s.max())
    for name in _AUTHOR_FILES:
        path = case_dir / f"{name}.csv"
        if not path.is_file():
            continue
        ta, pa = _read_author_file(path)
        inside = (ta >= t0) & (ta <= t1)  # only while our epochs exist (same window)
        author_dims = 3 if np.nanstd(pa[inside, 2]) > 1e-6 else 2
        rows.append(
            {**common, "method": name, "dims": dims, "author_dims": author_dims}
            | position_metrics(pa[inside], truth_at(case_dir, frame, ta[inside]), dims)
        )
    err = table["measured_distance_m"].to_numpy(float) - table["true_distance_m"].to_numpy(float)
    geometry = {"anchors": anchors, "dims": dims, "truth": truth, "range_error_m": err}
    return rows, geometry


def hanyang_dynamic_comparison(
    root: str | os.PathLike | None = None,
    *,
    quick: bool = False,
    max_dt_s: float = 0.05,
    threshold_db: float = NLOS_POWER_THRESHOLD_DB,
    tag_height_m: float = 1.0,
) -> list[dict]:
    """Position RMSE on every Hanyang 2025 dynamic run: our methods and the authors'.

    Parameters
    ----------
    root : str or path-like, optional
        The ``hanyang2025`` dataset folder (holding ``Dynamic_measurements/``);
        default ``uwbml.paths.data_root() / "hanyang2025"``.
    quick : bool, default False
        Evaluate only the first :data:`QUICK_SECONDS` of each run.
    max_dt_s : float, default 0.05
        Epoch formation tolerance, see :func:`form_epochs`.
    threshold_db : float, default :data:`NLOS_POWER_THRESHOLD_DB`
        NLOS power-difference threshold, see :func:`power_nlos_flag`.
    tag_height_m : float, default 1.0
        Assumed tag height of the ``*_2d`` methods, metres.

    Returns
    -------
    list of dict
        One row per (run, method), runs in path order.  Keys: ``run``
        (``"LOS/Trajectory_A/Case_1"``...), ``condition``, ``method`` (``none``,
        ``chen``, ``los_only_powerflag``, ``p4_powerflag``, the same with
        ``_2d``, ``LS``, ``ESKF``), ``dims`` (dimension of ``rmse_m`` /
        ``mean_m`` / ``p95_m``), ``rmse_m``, ``mean_m``, ``p95_m``,
        ``rmse_h_m`` (horizontal), ``n_epochs``, ``n_failed``, ``peb_m`` (mean
        PEB in ``dims`` over our epochs of the run, the same for every method
        of a run, metres), ``range_std_m`` and
        ``range_std_source`` (the LOS range std used for the PEB),
        ``n_dropped_stale``, ``reference_anchor``, ``nlos_flag_rate`` and, for
        the authors' rows, ``author_dims`` (3 when their ``z`` varies).
        Empty when the dataset is absent (a warning says where it was sought).

    Raises
    ------
    DataValidationError
        Malformed files (from the importer or the authors' outputs).
    """
    import warnings

    from ..io.importers.hanyang2025 import read_hanyang2025_dynamic

    base = _dataset_dir(root)
    if base is None:
        warnings.warn(
            f"hanyang2025 dynamic runs not found under {root or 'the data root'}; "
            "set UWBML_DATA or pass root (the folder holding CARD.md); returning []",
            stacklevel=2,
        )
        return []
    if not (np.isfinite(tag_height_m) and np.isfinite(threshold_db)):
        raise ConfigError("tag_height_m and threshold_db must be finite")
    res = read_hanyang2025_dynamic(base)
    frame = res.frame
    dyn = base / "Dynamic_measurements"
    rows: list[dict] = []
    geometry: dict[str, dict] = {}
    for session, table in frame.groupby("session", sort=True):
        run = session.removeprefix("dynamic/")
        r, g = _evaluate_run(
            run,
            dyn / run,
            table,
            res.counts["frames"][run],
            window_s=QUICK_SECONDS if quick else None,
            max_dt_s=max_dt_s,
            threshold_db=threshold_db,
            tag_height_m=tag_height_m,
        )
        rows += r
        geometry[run] = g
    los_err = [g["range_error_m"] for run, g in geometry.items() if run.startswith("LOS/")]
    if los_err:
        e = np.concatenate(los_err)
        sigma = float(_MAD_TO_STD * np.median(np.abs(e - np.median(e))))
        source = "1.4826*MAD of measured-true range, LOS dynamic runs (evaluated windows)"
    else:
        sigma, source = float("nan"), "no LOS run present"
    peb = {
        (run, d): float(
            np.nanmean(position_error_bound(g["anchors"][:, :d], g["truth"][:, :d], sigma))
        )
        for run, g in geometry.items()
        for d in (2, 3)
    }
    for row in rows:
        row["peb_m"] = peb[(row["run"], row["dims"])]
        row["range_std_m"] = sigma
        row["range_std_source"] = source
    return rows

