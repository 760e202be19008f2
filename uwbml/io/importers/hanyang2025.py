"""Importers for the Hanyang 2025 outdoor UWB dataset (static and dynamic measurements).

Layout (``<data root>/hanyang2025/CARD.md``)::

    Static_measurements/{LOS,NLOS}/height_<H>cm/<D>m.csv

One file per anchor height ``H`` (cm) and horizontal anchor-tag distance ``D``
(m).  The module is DW1000-family (device ``dw1000``); the files hold no CIRs.

Geometry rule (CARD.md): the anchor stands at the origin at height ``H / 100``
m, the tag is fixed at 1.00 m height, ``D`` m away along +x::

    anchor = (0, 0, H / 100),   tag = (D, 0, 1.00)
    true_distance_m = sqrt(D**2 + ((H - 100) / 100)**2)

Row mapping: ``Distance`` -> ``measured_distance_m``; ``timestamp`` (Unix s) ->
``time_s``; ``RSSI(dBm)`` / ``RSSI_fp(dBm)`` -> ``rx_power_dbm`` /
``fp_power_dbm``; ``Standard Noise`` -> ``noise_std``; the folder gives ``los``
and ``condition`` (``los`` / ``nlos``); ``anchor_id`` as a string; every other
field (first-path amplitudes, ``Rx Preamble Count``, ``maxNoise``, ``Max Growth
CIR``, the raw TWR durations ``rtd_init`` / ``rtd_resp`` and timestamps in DW
time units, frame counters, channel) goes into ``diag`` under its name in the
file.  ``session`` is ``static/<LOS|NLOS>/height_<H>cm/<D>m``; each range is
its own ``epoch`` (0, 1, ... within the session, in file order): the files
hold one anchor, so there is nothing to group.

Skipped lines, all counted in ``ImportResult.counts``:

* ``summary_lines_dropped``: the per-file statistics lines (``Distance Mean,...``,
  ``Distance Std,...``, ...) that the recording tool appends;
* ``skipped["blank_line"]``: empty lines or lines with every field empty;
* with ``errors="skip"`` only, ``skipped["wrong_field_count"]`` and
  ``skipped["non_numeric_field"]``: corrupted lines.  The shared copy has a
  handful (serial-log fragments such as ``anchor_id: 12`` in a numeric field,
  a line of NUL bytes), so reading it whole needs ``errors="skip"``.  With the
  default ``errors="raise"`` such a line raises
  :class:`~uwbml.errors.DataValidationError` naming the file and line.

Files that hold only a header are counted in ``counts["header_only_files"]``.

Dynamic runs (:func:`read_hanyang2025_dynamic`),
``Dynamic_measurements/{LOS,NLOS}/Trajectory_<T>/Case_<N>/``: ``A<id>.csv``
holds the ranges to one anchor (anchor position in the anchor frame) and
``trajectory.csv`` the RTK ground truth in its own frame.  Each range is joined
to the trajectory by linear interpolation at its ``field.stamp``; ranges outside
the trajectory's time span, or inside a trajectory gap longer than
``max_gap_s``, are skipped and counted.  The RTK frame is mapped to the anchor
frame by a rigid transform fitted per session (:func:`fit_trajectory_frame`):
yaw about z, translation in x, y, z, with or without a mirror of y, chosen by
the robust (soft-L1) range residual.  On the shared copy the fit gives no
mirror, a yaw of about -1 degree, about 0.1 m of horizontal offset and about
1 m of height offset (the RTK z starts at 0, the tag rides about 1 m higher),
with a median absolute range residual near 0.1 m.  The fitted parameters are
returned in ``counts["frames"]``.  Caveat: because the frame is fitted to the
measured ranges, a range offset common to all anchors is partly absorbed into
the fitted translation (mostly ``tz_m``); residual analysis on these rows sees
less constant bias than the static files show.  Ranges sharing one ranging cycle (stamps
less than ``epoch_gap_s`` apart, each anchor once) share an ``epoch``.
"""

from __future__ import annotations

import csv
import math
import os
import re
import sys
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd

from ...errors import ConfigError, DataValidationError, InvalidValueError
from ...paths import data_root
from ..schema import validated_table
from .csv_map import numeric_cells
from .result import ImportResult, validated_at

__all__ = [
    "read_hanyang2025_static",
    "read_hanyang2025_dynamic",
    "fit_trajectory_frame",
    "STATIC_COLUMNS",
    "TAG_HEIGHT_M",
    "DEVICE",
]

DATASET = "hanyang2025"
DEVICE = "dw1000"
#: tag height above ground, metres (CARD.md)
TAG_HEIGHT_M = 1.0

#: the header of every static file, in order
STATIC_COLUMNS: tuple[str, ...] = (
    "timestamp",
    "Transmission #",
    "Reception #",
    "maxNoise",
    "Distance",
    "Channel",
    "FirstPathAmp1",
    "FirstPathAmp2",
    "FirstPathAmp3",
    "Max Growth CIR",
    "Rx Preamble Count",
    "Standard Noise",
    "RSSI(dBm)",
    "RSSI_fp(dBm)",
    "rtd_init",
    "rtd_resp",
    "resp_rx_ts",
    "poll_tx_ts",
    "resp_tx_ts",
    "poll_rx_ts",
    "anchor_id",
)
_CONTRACT_FIELDS = {
    "timestamp",
    "Distance",
    "RSSI(dBm)",
    "RSSI_fp(dBm)",
    "Standard Noise",
    "anchor_id",
}
#: fields kept as native diagnostics, under their names in the file
DIAG_FIELDS: tuple[str, ...] = tuple(c for c in STATIC_COLUMNS if c not in _CONTRACT_FIELDS)

_SUMMARY_RE = re.compile(r"^\s*(Distance|RSSI\(dBm\)|RSSI_fp\(dBm\))\s+(Mean|Std)\s*$")
_HEIGHT_RE = re.compile(r"^height_(\d+(?:\.\d+)?)cm$")
_DIST_RE = re.compile(r"^(\d+(?:\.\d+)?)m\.csv$")
_CONDITIONS = {"LOS": ("los", True), "NLOS": ("nlos", False)}


def _static_dir(root: str | os.PathLike | None) -> Path:
    base = Path(root) if root is not None else data_root() / DATASET
    for cand in (base / "Static_measurements", base):
        if any((cand / c).is_dir() for c in _CONDITIONS):
            return cand
    raise ConfigError(
        f"{base}: no Static_measurements/LOS or Static_measurements/NLOS folder; pass the "
        "hanyang2025 dataset folder (the one holding CARD.md) as root"
    )


def _geometry(path: Path) -> tuple[str, bool, float, float]:
    """(condition, los, anchor height m, horizontal distance m) from the file path."""
    cond = path.parent.parent.name
    h = _HEIGHT_RE.match(path.parent.name)
    d = _DIST_RE.match(path.name)
    if cond not in _CONDITIONS or h is None or d is None:
        raise DataValidationError(
            f"{path}: path does not follow {{LOS,NLOS}}/height_<H>cm/<D>m.csv, so the geometry "
            "is unknown"
        )
    condition, los = _CONDITIONS[cond]
    return condition, los, float(h.group(1)) / 100.0, float(d.group(1))


def _read_static_file(path: Path, errors: str, counts: dict) -> pd.DataFrame | None:
    """Parse one static file; update ``counts``; None for a header-only file."""
    condition, los, anchor_z, horiz = _geometry(path)
    with path.open(newline="", encoding="utf-8", errors="replace") as fh:
        lines = list(csv.reader(fh))
    if not lines:
        raise DataValidationError(f"{path}, line 1: empty file (no header)")
    header = [c.strip() for c in lines[0]]
    missing = [c for c in STATIC_COLUMNS if c not in header]
    if missing:
        raise DataValidationError(
            f"{path}, line 1: header lacks column{'s' if len(missing) > 1 else ''} "
            f"{', '.join(map(repr, missing))}"
        )
    pos = [header.index(c) for c in STATIC_COLUMNS]
    rows: list[list[float]] = []
    skipped = counts["skipped"]
    for lineno, fields in enumerate(lines[1:], start=2):
        if not fields or all(not f.strip() for f in fields):
            skipped["blank_line"] = skipped.get("blank_line", 0) + 1
            continue
        if _SUMMARY_RE.match(fields[0]):
            counts["summary_lines_dropped"] += 1
            continue
        if len(fields) != len(header):
            if errors == "skip":
                skipped["wrong_field_count"] = skipped.get("wrong_field_count", 0) + 1
                continue
            raise DataValidationError(
                f"{path}, line {lineno}: {len(fields)} fields, the header has {len(header)}"
            )
        try:
            values = [float(fields[p]) for p in pos]
            if not all(math.isfinite(v) for v in values):
                raise InvalidValueError("not finite")
        except ValueError:
            if errors == "skip":
                skipped["non_numeric_field"] = skipped.get("non_numeric_field", 0) + 1
                continue
            bad = next(
                c for c, p in zip(STATIC_COLUMNS, pos, strict=True) if not _finite(fields[p])
            )
            raise DataValidationError(
                f"{path}, line {lineno}: field {bad!r} is {fields[header.index(bad)][:40]!r}, "
                "not a finite number (pass errors='skip' to count and skip such lines)"
            ) from None
        rows.append(values)
    if not rows:
        counts["header_only_files"] += 1
        return None
    arr = np.asarray(rows, dtype=np.float64)
    col = {c: arr[:, i] for i, c in enumerate(STATIC_COLUMNS)}
    n = len(arr)
    rel = path.relative_to(path.parent.parent.parent).with_suffix("")
    frame = pd.DataFrame(
        {
            "dataset": DATASET,
            "session": f"static/{rel.as_posix()}",
            "epoch": np.arange(n, dtype=np.int64),
            "time_s": col["timestamp"],
            "device": DEVICE,
            "anchor_id": [_id(v) for v in col["anchor_id"]],
            "anchor_x_m": 0.0,
            "anchor_y_m": 0.0,
            "anchor_z_m": anchor_z,
            "measured_distance_m": col["Distance"],
            "tag_x_m": horiz,
            "tag_y_m": 0.0,
            "tag_z_m": TAG_HEIGHT_M,
            # CARD.md: sqrt(D**2 + ((H - 100) / 100)**2)
            "true_distance_m": math.hypot(horiz, anchor_z - TAG_HEIGHT_M),
            "los": los,
            "condition": condition,
            "rx_power_dbm": col["RSSI(dBm)"].astype(np.float32),
            "fp_power_dbm": col["RSSI_fp(dBm)"].astype(np.float32),
            "noise_std": col["Standard Noise"].astype(np.float32),
        }
    )
    diag = np.column_stack([col[c] for c in DIAG_FIELDS])
    frame["diag"] = [dict(zip(DIAG_FIELDS, r.tolist(), strict=True)) for r in diag]
    validated_table(frame, source=str(path))  # a bad value is named against this CSV (issue 16)
    return frame


def _finite(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def _id(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(float(value))


def read_hanyang2025_static(
    root: str | os.PathLike | None = None,
    *,
    errors: Literal["raise", "skip"] = "raise",
    progress: bool = False,
) -> ImportResult:
    """Read every static measurement file of the Hanyang 2025 dataset.

    Parameters
    ----------
    root : str or path-like, optional
        The dataset folder (holding ``Static_measurements/``), or the
        ``Static_measurements`` folder itself.  Default:
        ``uwbml.paths.data_root() / "hanyang2025"``.
    errors : {"raise", "skip"}, default "raise"
        What to do with a corrupted line (wrong number of fields, a field
        that is not a finite number): raise, or skip it and count it in
        ``counts["skipped"]``.
    progress : bool, default False
        Print one line per folder (height) to stderr.

    Returns
    -------
    ImportResult
        ``frame``: one row per range, data-contract columns (no CIR columns),
        sessions in sorted path order.  ``counts``: ``files``,
        ``header_only_files``, ``rows`` (rows in ``frame``),
        ``summary_lines_dropped`` and ``skipped`` ({reason: lines}).

    Raises
    ------
    ConfigError
        ``root`` (or the data root) has no LOS/NLOS static folders, or
        ``errors`` is not "raise" / "skip".
    DataValidationError
        A file path that does not encode the geometry, a header without an
        expected column, or (``errors="raise"``) a corrupted line; the
        message names the file and line.
    """
    if errors not in ("raise", "skip"):
        raise ConfigError(f"errors must be 'raise' or 'skip', got {errors!r}")
    static = _static_dir(root)
    files, ignored = [], {}
    # every file under the static folder is read or ignored with a reason (issue 16)
    for p in sorted(q for q in static.rglob("*") if q.is_file()):
        rel = p.relative_to(static)
        parts = rel.parts
        if len(parts) != 3 or parts[0] not in _CONDITIONS:
            why = ("condition_folder_case_differs" if parts[0].upper() in _CONDITIONS and parts[0] not in _CONDITIONS
                   else "not_under_LOS_or_NLOS/height_<H>cm/")
        elif not _HEIGHT_RE.match(parts[1]):
            why = "folder_not_height_<H>cm"
        elif not _DIST_RE.match(parts[2]):
            why = "name_not_<D>m.csv"
        else:
            files.append(p)
            continue
        ignored.setdefault(why, []).append(str(rel))
    if not files:
        raise ConfigError(f"{static}: no height_<H>cm/<D>m.csv files under LOS/ or NLOS/")
    if ignored and progress:
        print(f"hanyang2025: ignored files {ignored}", file=sys.stderr)
    counts: dict = {
        "files_ignored": ignored,
        "files": len(files),
        "header_only_files": 0,
        "rows": 0,
        "summary_lines_dropped": 0,
        "skipped": {},
    }
    frames = []
    for i, path in enumerate(files):
        if progress and (i == 0 or path.parent != files[i - 1].parent):
            print(f"hanyang2025: {path.parent.relative_to(static)}", file=sys.stderr)
        frame = _read_static_file(path, errors, counts)
        if frame is not None:
            frames.append(frame)
    if not frames:
        raise DataValidationError(f"{static}: every file holds only a header; no measurements")
    frame = pd.concat(frames, ignore_index=True)
    counts["rows"] = len(frame)
    validated_table(frame, source=str(static))
    return ImportResult(frame=frame, counts=counts)


# ---- dynamic runs --------------------------------------------------------------
_RANGE_COLUMNS = ("field.stamp", "field.id", "field.x", "field.y", "field.z")
_RANGE_VALUES = ("field.distanceFromTag", "field.rssi", "field.rssi_fp")
_TRAJ_COLUMNS = ("timestamp", "x", "y", "z")
_ANCHOR_FILE_RE = re.compile(r"^A\d+\.csv$")


def _apply_frame(points: np.ndarray, yaw_rad: float, t: np.ndarray, mirror: bool) -> np.ndarray:
    x, y, z = points[:, 0], points[:, 1] * (-1.0 if mirror else 1.0), points[:, 2]
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.column_stack([c * x - s * y + t[0], s * x + c * y + t[1], z + t[2]])


def fit_trajectory_frame(
    traj_xyz_m: np.ndarray,
    anchor_xyz_m: np.ndarray,
    measured_distance_m: np.ndarray,
    *,
    f_scale_m: float = 0.3,
) -> dict[str, float | bool]:
    """Fit the rigid transform from the trajectory frame to the anchor frame.

    Model: ``tag = Rz(yaw) @ diag(1, +-1, 1) @ p + t`` for each trajectory point
    ``p``; the parameters minimise the soft-L1 loss (scale ``f_scale_m``) of
    ``|tag - anchor| - measured``, so NLOS outliers pull little.  Both mirror
    choices are fitted and the one with the lower cost is kept.

    Parameters
    ----------
    traj_xyz_m : ndarray of shape (n, 3)
        Trajectory positions at the range times, metres, trajectory frame.
    anchor_xyz_m : ndarray of shape (n, 3)
        Anchor positions, metres, anchor frame.
    measured_distance_m : ndarray of shape (n,)
        Measured ranges, metres.
    f_scale_m : float, default 0.3
        Residual scale of the robust loss, metres.

    Returns
    -------
    dict
        ``yaw_rad``, ``tx_m``, ``ty_m``, ``tz_m``, ``mirror_y`` and
        ``median_abs_residual_m``.
    """
    from scipy.optimize import least_squares

    def residual(p: np.ndarray, mirror: bool) -> np.ndarray:
        tag = _apply_frame(traj_xyz_m, p[0], p[1:], mirror)
        return np.linalg.norm(tag - anchor_xyz_m, axis=1) - measured_distance_m

    best = None
    for mirror in (False, True):
        sol = least_squares(
            residual, np.zeros(4), args=(mirror,), loss="soft_l1", f_scale=f_scale_m
        )
        if best is None or sol.cost < best[0].cost:
            best = (sol, mirror)
    sol, mirror = best
    return {
        "yaw_rad": float(sol.x[0]),
        "tx_m": float(sol.x[1]),
        "ty_m": float(sol.x[2]),
        "tz_m": float(sol.x[3]),
        "mirror_y": bool(mirror),
        "median_abs_residual_m": float(np.median(np.abs(sol.fun))),
    }


def _read_numeric_csv(path: Path, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    try:
        raw = pd.read_csv(path, dtype=str, keep_default_na=False, na_values=[""])
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise DataValidationError(f"{path}: cannot parse as CSV ({exc})") from None
    missing = [c for c in columns if c not in raw.columns]
    if missing:
        raise DataValidationError(
            f"{path}, line 1: header lacks column{'s' if len(missing) > 1 else ''} "
            f"{', '.join(map(repr, missing))}"
        )
    out = {}
    for c in columns:
        v = numeric_cells(raw[c], path, c)
        if np.isnan(v).any():
            i = int(np.argmax(np.isnan(v)))
            raise DataValidationError(f"{path}: column {c!r}, line {i + 2}: empty value")
        out[c] = v
    return out


def _read_dynamic_case(
    case: Path, rel: str, max_gap_s: float, epoch_gap_s: float, counts: dict
) -> pd.DataFrame:
    condition, los = _CONDITIONS[rel.split("/")[0]]
    traj_path = case / "trajectory.csv"
    if not traj_path.is_file():
        raise DataValidationError(f"{case}: no trajectory.csv, so the ranges have no ground truth")
    tr = _read_numeric_csv(traj_path, _TRAJ_COLUMNS)
    order = np.argsort(tr["timestamp"], kind="stable")
    tt = tr["timestamp"][order] / 1e9
    txyz = np.column_stack([tr[c][order] for c in "xyz"])
    files = sorted(p for p in case.glob("A*.csv") if _ANCHOR_FILE_RE.match(p.name))
    if not files:
        raise DataValidationError(f"{case}: no A<id>.csv range files")
    parts = [_read_numeric_csv(p, _RANGE_COLUMNS + _RANGE_VALUES) for p in files]
    r = {c: np.concatenate([p[c] for p in parts]) for c in _RANGE_COLUMNS + _RANGE_VALUES}
    # where each range came from (file index, 1-based line), carried through the reordering
    r["_file"] = np.concatenate([np.full(len(p["field.stamp"]), j) for j, p in enumerate(parts)])
    r["_line"] = np.concatenate([np.arange(len(p["field.stamp"])) + 2 for p in parts])
    counts["ranges"] += len(r["field.stamp"])
    t = r["field.stamp"] / 1e9
    skipped = counts["skipped"]
    k = np.searchsorted(tt, t)
    outside = (t < tt[0]) | (t > tt[-1])
    kk = np.clip(k, 1, len(tt) - 1)
    gap = ~outside & (tt[kk] - tt[kk - 1] > max_gap_s)
    for reason, mask in (("outside_trajectory", outside), ("trajectory_gap", gap)):
        if mask.any():
            skipped[reason] = skipped.get(reason, 0) + int(mask.sum())
    keep = ~(outside | gap)
    r = {c: v[keep] for c, v in r.items()}
    t = t[keep]
    order = np.lexsort((r["field.id"], t))
    r = {c: v[order] for c, v in r.items()}
    t = t[order]
    p = np.column_stack([np.interp(t, tt, txyz[:, j]) for j in range(3)])
    anchors = np.column_stack([r["field.x"], r["field.y"], r["field.z"]])
    frame_fit = fit_trajectory_frame(p, anchors, r["field.distanceFromTag"])
    counts["frames"][rel] = frame_fit
    tag = _apply_frame(
        p,
        frame_fit["yaw_rad"],
        np.array([frame_fit["tx_m"], frame_fit["ty_m"], frame_fit["tz_m"]]),
        frame_fit["mirror_y"],
    )
    ids = np.array([_id(v) for v in r["field.id"]], dtype=object)
    power = {}
    for c in ("field.rssi", "field.rssi_fp"):
        bad = ~np.isfinite(r[c])  # the logger writes -inf for a failed level reading
        counts["power_not_finite"] += int(bad.sum())
        power[c] = np.where(bad, np.nan, r[c]).astype(np.float32)
    # a new epoch when the stamps jump or an anchor repeats within the cycle
    epoch = np.zeros(len(t), dtype=np.int64)
    seen: set = set()
    for i in range(1, len(t)):
        new = t[i] - t[i - 1] > epoch_gap_s or ids[i] in seen
        if new:
            seen = set()
        seen.add(ids[i])
        epoch[i] = epoch[i - 1] + new
    frame = pd.DataFrame(
        {
            "dataset": DATASET,
            "session": f"dynamic/{rel}",
            "epoch": epoch,
            "time_s": t,
            "device": DEVICE,
            "anchor_id": ids,
            "anchor_x_m": anchors[:, 0],
            "anchor_y_m": anchors[:, 1],
            "anchor_z_m": anchors[:, 2],
            "measured_distance_m": r["field.distanceFromTag"],
            "tag_x_m": tag[:, 0],
            "tag_y_m": tag[:, 1],
            "tag_z_m": tag[:, 2],
            "true_distance_m": np.linalg.norm(tag - anchors, axis=1),
            "los": los,
            "condition": condition,
            "rx_power_dbm": power["field.rssi"],
            "fp_power_dbm": power["field.rssi_fp"],
        }
    )
    src, line = r["_file"], r["_line"]
    return validated_at(frame, str(case), lambda i: f"{files[int(src[i])]}, line {int(line[i])}")


def _dynamic_files(dyn: Path) -> dict[str, list[str]]:
    """Files under ``Dynamic_measurements`` the reader does not use, by reason (issue 16)."""
    ignored: dict[str, list[str]] = {}
    for p in sorted(q for q in dyn.rglob("*") if q.is_file()):
        parts = p.relative_to(dyn).parts
        if len(parts) != 4 or parts[0] not in _CONDITIONS:
            why = ("condition_folder_case_differs" if parts[0].upper() in _CONDITIONS and parts[0] not in _CONDITIONS
                   else "not_under_LOS_or_NLOS/Trajectory_*/Case_*/")
        elif not (parts[1].startswith("Trajectory_") and parts[2].startswith("Case_")):
            why = "not_under_LOS_or_NLOS/Trajectory_*/Case_*/"
        elif parts[3] == "trajectory.csv" or _ANCHOR_FILE_RE.match(parts[3]):
            continue
        else:
            why = "not_trajectory.csv_or_A<id>.csv"
        ignored.setdefault(why, []).append("/".join(parts))
    return ignored


def read_hanyang2025_dynamic(
    root: str | os.PathLike | None = None,
    *,
    max_gap_s: float = 0.5,
    epoch_gap_s: float = 0.03,
    progress: bool = False,
) -> ImportResult:
    """Read the dynamic runs, with ground truth from the RTK trajectory.

    Parameters
    ----------
    root : str or path-like, optional
        The dataset folder (holding ``Dynamic_measurements/``) or the
        ``Dynamic_measurements`` folder itself.  Default:
        ``uwbml.paths.data_root() / "hanyang2025"``.
    max_gap_s : float, default 0.5
        Ranges that fall between two trajectory samples further apart than
        this (seconds) are skipped (``skipped["trajectory_gap"]``).
    epoch_gap_s : float, default 0.03
        Ranges less than this apart (seconds) belong to one ranging cycle.
    progress : bool, default False
        Print one line per session to stderr.

    Returns
    -------
    ImportResult
        ``frame``: one row per range joined to the trajectory; ``counts``:
        ``files_ignored`` ({reason: files under ``Dynamic_measurements`` not read}),
        ``sessions``, ``ranges`` (read), ``rows`` (kept),
        ``power_not_finite`` (RSSI values of -inf stored as null), ``skipped``
        ({reason: ranges}) and ``frames`` ({session: fitted transform, see
        :func:`fit_trajectory_frame`}).

    Raises
    ------
    ConfigError
        No ``{LOS,NLOS}/Trajectory_*/Case_*`` folder under ``root``.
    DataValidationError
        A case without ``trajectory.csv`` or range files, a missing column or
        a non-numeric field (the message names the file, column and line).
    """
    base = Path(root) if root is not None else data_root() / DATASET
    dyn = base / "Dynamic_measurements" if (base / "Dynamic_measurements").is_dir() else base
    cases = sorted(p for c in _CONDITIONS for p in (dyn / c).glob("Trajectory_*/Case_*"))
    cases = [p for p in cases if p.is_dir()]
    if not cases:
        raise ConfigError(
            f"{base}: no Dynamic_measurements/{{LOS,NLOS}}/Trajectory_*/Case_* folders; pass the "
            "hanyang2025 dataset folder (the one holding CARD.md) as root"
        )
    counts: dict = {
        "files_ignored": _dynamic_files(dyn),
        "sessions": len(cases),
        "ranges": 0,
        "rows": 0,
        "power_not_finite": 0,
        "skipped": {},
        "frames": {},
    }
    frames = []
    for case in cases:
        rel = case.relative_to(dyn).as_posix()
        if progress:
            print(f"hanyang2025: {rel}", file=sys.stderr)
        frames.append(_read_dynamic_case(case, rel, max_gap_s, epoch_gap_s, counts))
    frame = pd.concat(frames, ignore_index=True)  # each case checked on its own (errors name file and line)
    frame.attrs.clear()
    counts["rows"] = len(frame)
    if counts["files_ignored"] and progress:
        print(f"hanyang2025: ignored files {counts['files_ignored']}", file=sys.stderr)
    return ImportResult(frame=frame, counts=counts)
