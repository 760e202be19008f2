"""Importer for the Hanyang 2025 outdoor UWB dataset (static measurements).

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
"""

from __future__ import annotations

import csv
import math
import os
import re
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd

from ...errors import ConfigError, DataValidationError
from ...paths import data_root
from ..schema import validated_table
from .csv_map import ImportResult

__all__ = ["read_hanyang2025_static", "STATIC_COLUMNS", "TAG_HEIGHT_M", "DEVICE"]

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
_CONTRACT_FIELDS = {"timestamp", "Distance", "RSSI(dBm)", "RSSI_fp(dBm)", "Standard Noise", "anchor_id"}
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
                raise ValueError("not finite")
        except ValueError:
            if errors == "skip":
                skipped["non_numeric_field"] = skipped.get("non_numeric_field", 0) + 1
                continue
            bad = next(c for c, p in zip(STATIC_COLUMNS, pos, strict=True) if not _finite(fields[p]))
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
    files = sorted(p for c in _CONDITIONS for p in (static / c).glob("height_*cm/*m.csv"))
    if not files:
        raise ConfigError(f"{static}: no height_<H>cm/<D>m.csv files under LOS/ or NLOS/")
    counts: dict = {
        "files": len(files),
        "header_only_files": 0,
        "rows": 0,
        "summary_lines_dropped": 0,
        "skipped": {},
    }
    frames = [f for p in files if (f := _read_static_file(p, errors, counts)) is not None]
    if not frames:
        raise DataValidationError(f"{static}: every file holds only a header; no measurements")
    frame = pd.concat(frames, ignore_index=True)
    counts["rows"] = len(frame)
    validated_table(frame, source=str(static))
    return ImportResult(frame=frame, counts=counts)
