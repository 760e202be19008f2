"""Importer for the eWINE "UWB LOS and NLOS Data Set" (DW1000, range-only, CIR magnitudes).

Source: K. Bregar, A. Hrovat, M. Mohorčič, Jožef Stefan Institute (SensorLab), eWINE
project: https://github.com/ewine-project/UWB-LOS-NLOS-Data-Set (``README.md``,
``code/uwb_dataset.py``).  Layout read here::

    ROOT/dataset/uwb_dataset_part<N>.csv     N = 1 .. 7 (ROOT may be the dataset/ folder)

Verified against the dataset's README (commits 892c41a, dc7186c of that repository)
----------------------------------------------------------------------------------
* Seven files, a header line, one measurement per line, 42 000 in all (21 000 LOS,
  21 000 NLOS) from 7 indoor locations with a DWM1000 on an SNPN-UWB board; one
  anchor and one tag, "without any reference positioning".  The samples were
  **randomised and then split into the seven files**: a file is not a location or
  a recording.
* Column order: NLOS (1 NLOS, 0 LOS), the measured range, FP_IDX, FP_AMP1-3,
  STDEV_NOISE, CIR_PWR, MAX_NOISE, RXPACC, CH, FRAME_LEN, PREAM_LEN, BITRATE, PRFR
  ("pulse repetition frequency rate in MHz") and 1016 CIR samples, "absolute value
  of channel impulse response ... with 1 nanosecond resolution".
* FP_IDX "can be accessed by first_path_index+15": an integer tap index into the
  CIR samples (15 columns precede them).
* "The CIR data still needs to be divided by number of acquired RX preamble samples
  (RX_PACC)."  (The README's own snippet divides by ``item[2]``, which in the column
  order above is FP_IDX; the text, not the snippet, is followed here.)

Assumed (not verifiable with the search tools: the CSV files themselves were not in
the index)
-----------------------------------------------------------------------------------
* The header names :data:`COLUMNS` (``NLOS, RANGE, FP_IDX, ..., PRFR, CIR0 ..
  CIR1015``), as given by the task and used by third-party code that reads the set;
  a file whose header lacks one is refused, naming it.
* ``RANGE`` is in metres.

Row mapping
-----------
``measured_distance_m`` = RANGE; ``los`` = (NLOS == 0), ``condition`` ``los`` /
``nlos``; ``fp_index`` = FP_IDX (taps); ``noise_std`` = STDEV_NOISE; ``cir_re`` =
CIR0..CIR1015 **as stored** (float32) and no ``cir_im``: a magnitude-only CIR
(:mod:`uwbml.io.schema`, "Magnitude-only CIRs"); ``cir_period_ns`` = the dw1000
profile's tap period (1.0016 ns, the README's "1 nanosecond").  The CIR is **not**
divided by RXPACC: the contract keeps a CIR in the chip's native accumulator units,
the same units as the undivided registers FP_AMPL1-3 / STD_NOISE / MAX_NOISE stored
beside it and as the dw1000 profile's ``cir_native_scale``; the README's
per-preamble CIR is ``cir_re / diag["RXPACC"]``.
``rx_power_dbm`` / ``fp_power_dbm`` are computed from the registers with the DW1000
User Manual 4.7.2 / 4.7.1 formulas (:func:`~.range_only.dw1000_rx_level_dbm`), A
chosen by PRFR (16 -> 113.77 dB, 64 -> 121.74 dB) and N = RXPACC (no SFD adjustment:
RXPACC_NOSAT is not published); a level whose logarithm is undefined (a zero
register) is null, and ``counts["level_not_finite"]`` counts such levels (up to two
per row).  ``diag`` holds the registers under the DW1000
names of :data:`uwbml.features.diagnostics.REGISTER_ALIASES` (``FP_AMPL1``,
``FP_AMPL2``, ``FP_AMPL3``, ``RXPACC``, ``STD_NOISE``, ``MAX_NOISE``, ``CIR_PWR``)
and CH, FRAME_LEN, PREAM_LEN, BITRATE, PRFR under their file names.

Range-only: ``time_s``, anchor and tag positions and ``true_distance_m`` are null
(never invented), ``anchor_id`` is ``"unknown"`` (one anchor, unnamed).  ``session``
is the file (``part1`` .. ``part7``), ``epoch`` the 0-based data line of the row in
its file (line - 2), so skipped lines leave gaps rather than renumbering.

Accounting (``ImportResult.counts``): ``files``, ``lines`` (data lines read),
``rows``, ``level_not_finite`` and ``skipped``: ``other_file`` (files beside the parts),
``blank_line`` and, with ``errors="skip"`` only, ``wrong_field_count``,
``non_numeric_field``, ``unknown_label`` (NLOS not 0/1), ``unknown_prf`` (PRFR not
16/64), ``negative_cir_sample`` (not a magnitude), ``fp_index_outside_cir``.  With the
default ``errors="raise"`` each of these raises
:class:`~uwbml.errors.DataValidationError` naming the file, the line and the column.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pandas as pd

from ...devices import get_device
from ...errors import ConfigError
from ...paths import data_root
from .range_only import (
    DW1000_A_DB,
    Errors,
    check_errors,
    dw1000_fp_level_dbm,
    dw1000_rx_level_dbm,
    finish,
    ignore_file,
    range_only_frame,
    read_delimited,
    read_each,
    reject_rows,
)
from .result import ImportResult

__all__ = ["COLUMNS", "DATASET", "DEVICE", "N_TAPS", "read_ewine"]

DATASET = "ewine"
DEVICE = "dw1000"
#: CIR samples per row (DW1000 accumulator, PRF 64)
N_TAPS = 1016
_META = (
    "NLOS",
    "RANGE",
    "FP_IDX",
    "FP_AMP1",
    "FP_AMP2",
    "FP_AMP3",
    "STDEV_NOISE",
    "CIR_PWR",
    "MAX_NOISE",
    "RXPACC",
    "CH",
    "FRAME_LEN",
    "PREAM_LEN",
    "BITRATE",
    "PRFR",
)
#: the header of every part file, in order
COLUMNS: tuple[str, ...] = _META + tuple(f"CIR{i}" for i in range(N_TAPS))
#: file column -> diag key (the DW1000 register names REGISTER_ALIASES looks for)
DIAG_NAMES = {
    "FP_AMP1": "FP_AMPL1",
    "FP_AMP2": "FP_AMPL2",
    "FP_AMP3": "FP_AMPL3",
    "RXPACC": "RXPACC",
    "STDEV_NOISE": "STD_NOISE",
    "MAX_NOISE": "MAX_NOISE",
    "CIR_PWR": "CIR_PWR",
    "CH": "CH",
    "FRAME_LEN": "FRAME_LEN",
    "PREAM_LEN": "PREAM_LEN",
    "BITRATE": "BITRATE",
    "PRFR": "PRFR",
}
_PART_RE = re.compile(r"^uwb_dataset_part(\d+)\.csv$")


def _part_files(folder: Path, counts: dict) -> list[Path]:
    parts = []
    for p in sorted(folder.iterdir()):
        if p.is_file() and _PART_RE.match(p.name):
            parts.append(p)
        elif p.is_file():
            why = "name_case_differs" if _PART_RE.match(p.name.lower()) else "other_file"
            ignore_file(counts, why, p.name)
        else:
            ignore_file(counts, "folder", p.name)
    return sorted(parts, key=lambda p: int(_PART_RE.match(p.name).group(1)))


def _read_part(path: Path, errors: str, counts: dict) -> pd.DataFrame | None:
    rows = read_delimited(path, numeric=COLUMNS, errors=errors, counts=counts)
    if not len(rows):
        return None
    v = rows.values
    cir = np.column_stack([v[f"CIR{i}"] for i in range(N_TAPS)])
    keep = np.ones(len(rows), dtype=bool)
    checks = (
        (
            ~np.isin(v["NLOS"], (0.0, 1.0)),
            "unknown_label",
            lambda i: f"column 'NLOS' is {v['NLOS'][i]:g}; expected 0 (LOS) or 1 (NLOS)",
        ),
        (
            ~np.isin(v["PRFR"], list(DW1000_A_DB)),
            "unknown_prf",
            lambda i: f"column 'PRFR' is {v['PRFR'][i]:g} MHz; the DW1000 PRF is 16 or 64",
        ),
        (
            (cir < 0).any(axis=1),
            "negative_cir_sample",
            lambda i: (
                f"column 'CIR{int(np.argmax(cir[i] < 0))}' is {cir[i][cir[i] < 0][0]:g}; the "
                "README stores the absolute value of the CIR, so no sample can be negative"
            ),
        ),
        (
            (v["FP_IDX"] < 0) | (v["FP_IDX"] > N_TAPS - 1),
            "fp_index_outside_cir",
            lambda i: f"column 'FP_IDX' is {v['FP_IDX'][i]:g}, outside the {N_TAPS}-tap CIR",
        ),
    )
    for bad, reason, message in checks:
        keep &= reject_rows(bad & keep, rows, reason, errors, counts, message)
    if not keep.any():
        return None
    v = {c: a[keep] for c, a in v.items()}
    cir = cir[keep].astype(np.float32)
    lines = rows.lines[keep]
    a_db = np.where(v["PRFR"] == 16.0, DW1000_A_DB[16], DW1000_A_DB[64])
    rx = dw1000_rx_level_dbm(v["CIR_PWR"], v["RXPACC"], a_db)
    fp = dw1000_fp_level_dbm(v["FP_AMP1"], v["FP_AMP2"], v["FP_AMP3"], v["RXPACC"], a_db)
    counts["level_not_finite"] += int(np.isnan(rx).sum() + np.isnan(fp).sum())
    los = v["NLOS"] == 0.0
    diag_cols = np.column_stack([v[c] for c in DIAG_NAMES])
    keys = list(DIAG_NAMES.values())
    n = len(lines)
    session = f"part{_PART_RE.match(path.name).group(1)}"
    return range_only_frame(
        DATASET,
        DEVICE,
        [session] * n,
        lines - 2,
        v["RANGE"],
        source=path,
        lines=lines,
        los=los,
        condition=np.where(los, "los", "nlos").astype(object),
        rx_power_dbm=rx.astype(np.float32),
        fp_power_dbm=fp.astype(np.float32),
        noise_std=v["STDEV_NOISE"].astype(np.float32),
        cir_re=list(cir),
        cir_period_ns=np.full(n, get_device(DEVICE).cir_period_ns, dtype=np.float32),
        fp_index=v["FP_IDX"].astype(np.float32),
        diag=[dict(zip(keys, r, strict=True)) for r in diag_cols.tolist()],
    )


def read_ewine(
    root: str | os.PathLike | None = None,
    *,
    errors: Errors = "raise",
    progress: bool = False,
) -> ImportResult:
    """Read the eWINE LOS/NLOS part files into range-only data-contract rows.

    Parameters
    ----------
    root : str or path-like, optional
        The dataset folder (holding ``dataset/``) or the ``dataset`` folder itself.
        Default: ``uwbml.paths.data_root() / "ewine"``.
    errors : {"raise", "skip"}, default "raise"
        What a malformed line does (module docstring, "Accounting").
    progress : bool, default False
        Print one line per file to stderr.

    Returns
    -------
    ImportResult
        ``frame``: one row per kept line, files in part order; ``cir_re`` float32 arrays
        of shape ``(1016,)`` (magnitudes), no ``cir_im``.  ``counts``: ``files``,
        ``lines``, ``rows``, ``level_not_finite``, ``skipped``.

    Raises
    ------
    ConfigError
        ``root`` does not exist or holds no ``uwb_dataset_part<N>.csv``, or ``errors``
        is not "raise" / "skip".
    DataValidationError
        A header without an expected column, or (``errors="raise"``) a malformed line;
        the message names the file, the line and the column.
    """
    check_errors(errors)
    base = Path(root) if root is not None else data_root() / DATASET
    folder = base / "dataset" if (base / "dataset").is_dir() else base
    if not folder.is_dir():
        raise ConfigError(f"{folder}: folder not found; pass the eWINE dataset folder as root")
    counts: dict = {"files": 0, "lines": 0, "rows": 0, "level_not_finite": 0, "skipped": {}}
    files = _part_files(folder, counts)
    if not files:
        raise ConfigError(
            f"{folder}: no uwb_dataset_part<N>.csv files; pass the eWINE dataset folder (the one "
            "holding dataset/) as root"
        )
    frames = read_each(files, lambda p: _read_part(p, errors, counts), counts, dataset=DATASET, progress=progress)
    return finish(frames, counts, folder, len(files), "part files")
