"""Importer for the LOS / NLOS / multipath feature set of Sang et al. (DW1000, range-only).

Source: C. L. Sang, B. Steinhagen, J. D. Homburg, M. Adams, M. Hesse, U. Rückert,
"Identification of NLOS and Multi-Path Conditions in UWB Localization Using Machine
Learning Methods", Applied Sciences 10(11) 3980, 2020, doi:10.3390/app10113980
(CC BY 4.0); data: https://github.com/cliansang/Identification-of-NLOS-and-MP-in-UWB-using-ML
Layout read here: every ``*.txt`` / ``*.csv`` file under ROOT whose header is
:data:`COLUMNS`, e.g.::

    ROOT/uwb_raw_test_dataset_diff_scen/uwbTestDataSetDiffScenarios_balanced.txt
    ROOT/uwb_raw_test_dataset_diff_scen/uwbTestDataSetDiffScenarios_imbalanced.txt
    ROOT/uwb_raw_data/uwbFullDataSet.txt             (named by the repository's scripts)

Other ``.txt`` / ``.csv`` files (``ReadMe.txt``) are counted as ``not_a_data_file``.

Verified (``uwb_raw_test_dataset_diff_scen/ReadMe.txt`` and the stored test files,
commit dfb13ea)
-----------------------------------------------------------------------------------
* Comma-separated, header ``Dist,FP,FPAmp1,FPAmp2,FPAmp3,CIR,stdN,maxN,preamCnt,
  RSS_CIR,RSS_FP,powerDiff,Label``; ``Label`` 1 = LOS, 2 = NLOS, 3 = MP (multipath).
* The ReadMe describes RSS_CIR as "the estimated RX power level" and RSS_FP as "the
  estimated FP power level", but on the stored rows **the two are the other way
  round**: RSS_CIR equals the DW1000 first-path power of UM 4.7.1 computed from
  FPAmp1-3 and preamCnt, and RSS_FP the received level of UM 4.7.2 from CIR (the
  CIR_PWR register) and preamCnt, both with A = 121.74 dB (PRF 64) to 1e-6 dB
  (e.g. 2229, 2343, 2238, 321, 123 -> -91.644 / -87.298 dBm); ``powerDiff`` =
  RSS_FP - RSS_CIR = RX - FP.  The importer therefore does not trust the names: per
  file it recomputes both levels from the registers for A of PRF 16 and 64 and finds
  which column is which (``counts["level_columns"][file]``: ``as_named`` or
  ``swapped``; ``counts["prf_mhz"][file]``); a row that matches neither within 0.01
  dB is malformed (``level_disagrees_with_registers``).  The levels stored are the
  file's values under the names found.
* The FP level must not exceed the RX level by more than ``fp_excess_tol_db``
  (default 1 dB; the two estimates use different registers and are not tied
  exactly): a row that does is malformed (``fp_level_above_rx_level``).

Assumed
-------
* ``Dist`` is in metres (values 0.7-8 m in the test files).
* ``FP`` (the ReadMe: "the compound amplitudes of multiple harmonics in the FP
  signal") is the DW1000 FP_INDEX register in Q10.6: its values (46 000-52 000) are
  taps 720-810 / 64, where a PRF 64 first path lies; ``fp_index`` = FP / 64.
* ``MP`` rows: whether the direct path is present is not stated, so ``los`` is null
  and ``condition`` is ``multipath``.
* The files ``downSample_*`` / ``upsample_*`` / ``*_balanced`` named by the scripts
  are resamplings of the same measurements: every file found is read as its own
  session, and ``counts["duplicate_rows"]`` reports rows identical (all 13 fields)
  to an earlier row, so that pooled files can be judged; nothing is dropped for it.

Row mapping
-----------
``measured_distance_m`` = Dist; ``condition`` / ``los`` from Label (``los`` / True,
``nlos`` / False, ``multipath`` / null); ``rx_power_dbm`` / ``fp_power_dbm`` as
found above; ``noise_std`` = stdN; ``fp_index`` = FP / 64; ``diag``: ``FP_AMPL1-3``
(FPAmp1-3), ``CIR_PWR`` (CIR), ``STD_NOISE`` (stdN), ``MAX_NOISE`` (maxN), ``RXPACC``
(preamCnt), ``FP_INDEX`` (FP, raw) - the DW1000 names of
:data:`uwbml.features.diagnostics.REGISTER_ALIASES`.  powerDiff is derived and not
stored.  Range-only: no time, no positions, no true distance, ``anchor_id``
``"unknown"``; ``session`` = the file's path under ROOT without suffix; ``epoch`` =
the 0-based data line.

Accounting: ``files``, ``lines``, ``rows``, ``duplicate_rows``, ``level_columns``,
``prf_mhz``, ``skipped``: ``not_a_data_file``, ``blank_line`` and, with
``errors="skip"`` only, ``wrong_field_count``, ``non_numeric_field``,
``unknown_label``, ``negative_distance``, ``fp_index_outside_cir``,
``level_disagrees_with_registers``, ``fp_level_above_rx_level``; with
``errors="raise"`` (default) these raise :class:`~uwbml.errors.DataValidationError`
naming the file, the line and the column.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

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

__all__ = ["COLUMNS", "DATASET", "DEVICE", "LABELS", "read_cliansang"]

DATASET = "cliansang"
DEVICE = "dw1000"
#: the header of every data file, in order
COLUMNS: tuple[str, ...] = (
    "Dist",
    "FP",
    "FPAmp1",
    "FPAmp2",
    "FPAmp3",
    "CIR",
    "stdN",
    "maxN",
    "preamCnt",
    "RSS_CIR",
    "RSS_FP",
    "powerDiff",
    "Label",
)
#: Label -> (condition, los); MP: the direct path's presence is not stated
LABELS = {1.0: ("los", True), 2.0: ("nlos", False), 3.0: ("multipath", None)}
#: file column -> diag key
DIAG_NAMES = {
    "FPAmp1": "FP_AMPL1",
    "FPAmp2": "FP_AMPL2",
    "FPAmp3": "FP_AMPL3",
    "CIR": "CIR_PWR",
    "stdN": "STD_NOISE",
    "maxN": "MAX_NOISE",
    "preamCnt": "RXPACC",
    "FP": "FP_INDEX",
}
#: agreement of a level column with the level recomputed from the registers, dB
LEVEL_TOL_DB = 0.01
_LAST_TAP = 1015


def _data_files(root: Path, counts: dict) -> list[Path]:
    found = []
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root)
        if not p.is_file():
            continue  # folders: their files are listed one by one
        name = rel.as_posix()
        if any(part.startswith(".") for part in rel.parts):
            ignore_file(counts, "hidden", name)  # .git and the like
        elif p.suffix not in (".txt", ".csv"):
            ignore_file(counts, "extension_case_differs" if p.suffix.lower() in (".txt", ".csv") else
                        "not_txt_or_csv", name)
        else:
            with p.open(encoding="utf-8-sig", errors="replace") as fh:
                first = fh.readline()
            if tuple(h.strip() for h in first.strip().split(",")) == COLUMNS:
                found.append(p)
            else:
                ignore_file(counts, "not_a_data_file", name)
    return found


def _levels(v: dict, tol_db: float) -> tuple[int, str, np.ndarray]:
    """(PRF MHz, 'as_named' | 'swapped', rows that agree) reproducing most rows."""
    best = None
    for prf, a_db in DW1000_A_DB.items():
        rx = dw1000_rx_level_dbm(v["CIR"], v["preamCnt"], a_db)
        fp = dw1000_fp_level_dbm(v["FPAmp1"], v["FPAmp2"], v["FPAmp3"], v["preamCnt"], a_db)
        for names, (rx_col, fp_col) in (
            ("as_named", ("RSS_CIR", "RSS_FP")),
            ("swapped", ("RSS_FP", "RSS_CIR")),
        ):
            ok = (np.abs(v[rx_col] - rx) <= tol_db) & (np.abs(v[fp_col] - fp) <= tol_db)
            if best is None or ok.sum() > best[2].sum():
                best = (prf, names, ok)
    return best


def _read_file(path: Path, root: Path, errors: str, fp_excess_tol_db: float, counts: dict):
    rows = read_delimited(path, numeric=COLUMNS, errors=errors, counts=counts)
    if not len(rows):
        return None
    v = rows.values
    keep = np.ones(len(rows), dtype=bool)
    checks = [
        (
            ~np.isin(v["Label"], list(LABELS)),
            "unknown_label",
            lambda i: f"column 'Label' is {v['Label'][i]:g}; expected 1 (LOS), 2 (NLOS) or 3 (MP)",
        ),
        (
            v["Dist"] < 0,
            "negative_distance",
            lambda i: f"column 'Dist' is {v['Dist'][i]:g}; a range cannot be negative",
        ),
        (
            (v["FP"] < 0) | (v["FP"] / 64.0 > _LAST_TAP),
            "fp_index_outside_cir",
            lambda i: f"column 'FP' is {v['FP'][i]:g}; as Q10.6 that is outside the 1016-tap CIR",
        ),
    ]
    for bad, reason, message in checks:
        keep &= reject_rows(bad & keep, rows, reason, errors, counts, message)
    prf, names, agree = _levels({c: a[keep] for c, a in v.items()}, LEVEL_TOL_DB)
    agree_all = np.zeros(len(rows), dtype=bool)
    agree_all[np.flatnonzero(keep)] = agree
    rx_col, fp_col = ("RSS_CIR", "RSS_FP") if names == "as_named" else ("RSS_FP", "RSS_CIR")
    keep &= reject_rows(
        ~agree_all & keep,
        rows,
        "level_disagrees_with_registers",
        errors,
        counts,
        lambda i: (
            f"columns 'RSS_CIR' / 'RSS_FP' are {v['RSS_CIR'][i]:.3f} / {v['RSS_FP'][i]:.3f} dBm, "
            f"which the registers (DW1000 UM 4.7.1/4.7.2, PRF {prf}) do not reproduce within "
            f"{LEVEL_TOL_DB} dB; the file's other rows hold RX in {rx_col!r} and FP in {fp_col!r}"
        ),
    )
    excess = v[fp_col] - v[rx_col] > fp_excess_tol_db
    keep &= reject_rows(
        excess & keep,
        rows,
        "fp_level_above_rx_level",
        errors,
        counts,
        lambda i: (
            f"the first-path level ({fp_col!r}, {v[fp_col][i]:.2f} dBm) exceeds the received "
            f"level ({rx_col!r}, {v[rx_col][i]:.2f} dBm) by more than {fp_excess_tol_db:g} dB"
        ),
    )
    if not keep.any():
        return None
    counts["level_columns"][path.name] = names
    counts["prf_mhz"][path.name] = prf
    v = {c: a[keep] for c, a in v.items()}
    lines = rows.lines[keep]
    n = len(lines)
    label = [LABELS[x] for x in v["Label"].tolist()]
    diag_cols = np.column_stack([v[c] for c in DIAG_NAMES])
    keys = list(DIAG_NAMES.values())
    frame = range_only_frame(
        DATASET,
        DEVICE,
        [path.relative_to(root).with_suffix("").as_posix()] * n,
        lines - 2,
        v["Dist"],
        source=path,
        lines=lines,
        los=pd.array([c[1] for c in label], dtype="boolean"),
        condition=np.array([c[0] for c in label], dtype=object),
        rx_power_dbm=v[rx_col].astype(np.float32),
        fp_power_dbm=v[fp_col].astype(np.float32),
        noise_std=v["stdN"].astype(np.float32),
        fp_index=(v["FP"] / 64.0).astype(np.float32),
        diag=[dict(zip(keys, r, strict=True)) for r in diag_cols.tolist()],
    )
    return frame, np.column_stack([v[c] for c in COLUMNS])


def read_cliansang(
    root: str | os.PathLike | None = None,
    *,
    errors: Errors = "raise",
    fp_excess_tol_db: float = 1.0,
    progress: bool = False,
) -> ImportResult:
    """Read every data file of the Sang et al. LOS/NLOS/MP set into range-only rows.

    Parameters
    ----------
    root : str or path-like, optional
        The repository folder (searched recursively).  Default:
        ``uwbml.paths.data_root() / "cliansang"``.
    errors : {"raise", "skip"}, default "raise"
        What a malformed line does (module docstring, "Accounting").
    fp_excess_tol_db : float, default 1.0
        How far (dB) the first-path level may exceed the received level.
    progress : bool, default False
        Print one line per file to stderr.

    Returns
    -------
    ImportResult
        ``frame``: one row per kept line, files in path order.  ``counts``: ``files``,
        ``lines``, ``rows``, ``duplicate_rows``, ``level_columns`` and ``prf_mhz``
        ({file: what was found}), ``skipped``.

    Raises
    ------
    ConfigError
        ``root`` missing or without a data file, bad ``errors`` or tolerance.
    DataValidationError
        (``errors="raise"``) a malformed line; the message names file, line, column.
    """
    check_errors(errors)
    if not fp_excess_tol_db >= 0:
        raise ConfigError(f"fp_excess_tol_db must be >= 0 dB, got {fp_excess_tol_db!r}")
    base = Path(root) if root is not None else data_root() / DATASET
    if not base.is_dir():
        raise ConfigError(f"{base}: folder not found; pass the cliansang dataset folder as root")
    counts: dict = {
        "files": 0,
        "lines": 0,
        "rows": 0,
        "duplicate_rows": 0,
        "level_columns": {},
        "prf_mhz": {},
        "skipped": {},
    }
    files = _data_files(base, counts)
    if not files:
        raise ConfigError(
            f"{base}: no .txt / .csv file with the header {','.join(COLUMNS)}; pass the folder of "
            "the cliansang repository as root"
        )
    got = read_each(files, lambda p: _read_file(p, base, errors, fp_excess_tol_db, counts), counts,
                    dataset=DATASET, progress=progress, name=lambda p: p.relative_to(base), n_rows=lambda g: len(g[0]))
    if got:
        counts["duplicate_rows"] = int(pd.DataFrame(np.vstack([g[1] for g in got])).duplicated().sum())
    return finish([g[0] for g in got], counts, base, len(files), "data files")
