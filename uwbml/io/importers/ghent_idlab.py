"""Importer for the IDLab (Ghent University - imec) multi-environment UWB dataset.

Source: J. Fontaine et al., "Transfer Learning for UWB Error Correction and (N)LOS
Classification in Multiple Environments", IEEE Internet of Things Journal, 2023,
doi:10.1109/JIOT.2023.3299319; data:
https://github.com/JaronFontaine/UWB-dataset-from-an-office-industrial-and-university-environment
(the University subset is from Stocker et al., CPS-IoTBench 2021,
doi:10.1145/3458473.3458820).  Layout read here::

    ROOT/features_<ENV>.csv     one file per environment: features_IIoT_19.csv,
                                features_IIoT_20.csv, features_university_hw_processed.csv,
                                features_university_esl_processed.csv,
                                features_university_1_hw_processed.csv
    ROOT/meta_<ENV>.csv         test-setup metadata: counted, not read (see below)

The README says the ``meta_`` files "contain metadata of the UWB test setup and ...
the ground truth labels ((N)LOS and UWB ranging error)" and the ``features_`` files
"extracted features from channel impulse responses (CIRs) and additional
meta-features"; the CIRs themselves are HDF5 files on another server (not read).

Verified on the stored files of that repository (commit 757340d), first rows
---------------------------------------------------------------------------
* Every features file starts with the columns ``fp_ampl1, fp_ampl2, fp_ampl3,
  std_noise, CIRpower, RXPACC, fpindex, RX_power, FP_power, Pd, Pr,
  estimated_range`` and holds ``label`` and an ``error`` column.
* IIoT files: comma-separated, distances in **millimetres**, ground truth
  ``distance_GT`` (in ``meta_IIoT_19.csv`` the tag and anchor positions, in mm,
  reproduce ``actual_range`` = 4704.25 for the first rows, and the features rows
  match the meta rows one to one).  ``error`` is ``distance_GT - estimated_range``
  (true - measured) in ``features_IIoT_19.csv`` but ``estimated_range - distance_GT``
  (measured - true) in ``features_IIoT_20.csv``: the sign differs per file, so it is
  determined per file (below).  ``fpindex`` is the DW1000 FP_INDEX register in
  Q10.6 (46350 = tap 724.2; the meta file's ``fpi`` is 724) in IIoT_19 but already
  in taps (747.704) in IIoT_20: also decided per file (below).
* University files: **semicolon**-separated with a **decimal comma** and a trailing
  semicolon, distances in **metres**, ground truth ``real_rng``, extra columns
  ``location_from, location_to, msid, bias, rng_wo_bias, error, error_nobias, env``;
  ``error_nobias`` = ``estimated_range - real_rng`` and ``error`` =
  ``rng_wo_bias - real_rng`` (``rng_wo_bias`` = ``estimated_range - bias``);
  ``fpindex`` is in taps; ``CIRpower`` is non-integer (it reproduces ``RX_power``
  through DW1000 UM 4.7.2 with A = 121.74 dB, N = RXPACC, to 1e-3 dB).
* ``label`` is 1 for NLOS, 0 for LOS (IIoT_19: the rows the meta file marks NLOS;
  University: the rows ``meta_University.csv`` marks ``nlos``).

Assumed
-------
* The layout rule below covers files named ``features_*.csv`` that were not in the
  stored copy (the README also names an OfficeLab environment; no such file was
  found): a ``;`` in the header means ``;`` fields and a decimal comma; the ground
  truth column decides the unit (``distance_GT``: mm, ``real_rng``: m); any other
  header is refused, naming the file.
* The device is a DW1000 in every environment (IIoT: Wi-PoS DW1000 boards, University:
  DW1000, per the papers); ``CIRpower`` of IIoT_20 does not reproduce ``RX_power``
  through UM 4.7.2 on the rows checked and is stored as given.

Row mapping
-----------
``measured_distance_m`` = ``estimated_range``, ``true_distance_m`` = the ground
truth, both converted to metres; ``los`` = (label == 0), ``condition`` ``los`` /
``nlos``; ``rx_power_dbm`` / ``fp_power_dbm`` = ``RX_power`` / ``FP_power`` (dBm as
given); ``noise_std`` = ``std_noise``; ``fp_index`` = ``fpindex`` in taps (Q10.6 / 64
where the file stores the register); ``diag``: ``FP_AMPL1-3``, ``STD_NOISE``,
``CIR_PWR``, ``RXPACC`` (the DW1000 names of
:data:`uwbml.features.diagnostics.REGISTER_ALIASES`) and, for University rows,
``bias`` (m, the authors' range-bias estimate).  Not stored, because they are derived
from stored columns: ``Pd`` (RX_power - FP_power), ``Pr`` (their ratio), ``error``,
``error_nobias``, ``rng_wo_bias``, ``env`` (location_from + location_to).

The error sign rule: per file, the error column (IIoT ``error``, University
``error_nobias``) is compared with ``estimated - truth`` within 1 mm; the convention
that holds on most rows (``measured_minus_true`` or ``true_minus_measured``) is
recorded in ``counts["error_sign"][file]`` and the rows of a ``true_minus_measured``
file are counted in ``counts["error_sign_flipped_rows"]``.  The column itself is not
stored (the contract derives the range error from ``measured_distance_m`` and
``true_distance_m``).  A row whose error agrees with neither sign is malformed
(``error_disagrees``).  The FP_INDEX rule: per file, a value above 1015 (the last tap)
can only be Q10.6, so the file's format is the one most rows have
(``counts["fp_index_format"][file]``); rows in the other format are malformed
(``fp_index_format``).

Range-only: no time, no positions (the meta files hold positions for IIoT_19 only,
in a layout of their own; joining them is left for later), ``anchor_id``
``"unknown"``.  ``session``: IIoT files: the environment (``IIoT_19``); University
files: ``<environment>/<location_from>-<location_to>/ms<msid>`` (one measurement set
of one link).  ``epoch``: the 0-based data line in the file.

Accounting: ``files``, ``lines``, ``rows``, ``skipped``: ``meta_file``, ``other_file``,
``blank_line`` and, with ``errors="skip"`` only, ``wrong_field_count``,
``non_numeric_field``, ``unknown_label``, ``negative_distance``, ``error_disagrees``,
``fp_index_format``; with ``errors="raise"`` (default) these raise
:class:`~uwbml.errors.DataValidationError` naming the file, the line and the column.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ...errors import ConfigError, DataValidationError
from ...paths import data_root
from .range_only import (
    Errors,
    check_errors,
    finish,
    ignore_file,
    range_only_frame,
    read_delimited,
    read_each,
    reject_rows,
)
from .result import ImportResult

__all__ = ["CORE_COLUMNS", "DATASET", "DEVICE", "read_ghent_idlab"]

DATASET = "ghent_idlab"
DEVICE = "dw1000"
#: columns every features file holds
CORE_COLUMNS: tuple[str, ...] = (
    "fp_ampl1",
    "fp_ampl2",
    "fp_ampl3",
    "std_noise",
    "CIRpower",
    "RXPACC",
    "fpindex",
    "RX_power",
    "FP_power",
    "estimated_range",
    "label",
)
#: file column -> diag key
DIAG_NAMES = {
    "fp_ampl1": "FP_AMPL1",
    "fp_ampl2": "FP_AMPL2",
    "fp_ampl3": "FP_AMPL3",
    "std_noise": "STD_NOISE",
    "CIRpower": "CIR_PWR",
    "RXPACC": "RXPACC",
}
#: a fpindex above the last tap of the DW1000 accumulator can only be Q10.6
LAST_TAP = 1015
#: agreement of the error column with +-(estimated - truth), metres
ERROR_TOL_M = 1e-3


@dataclass(frozen=True)
class _Layout:
    truth: str
    error: str
    to_m: float
    delimiter: str
    decimal: str
    extra_numeric: tuple[str, ...] = ()
    text: tuple[str, ...] = ()


_IIOT = _Layout("distance_GT", "error", 1e-3, ",", ".")
_UNIVERSITY = _Layout(
    "real_rng", "error_nobias", 1.0, ";", ",", ("msid", "bias"), ("location_from", "location_to")
)


def _layout(path: Path) -> _Layout:
    with path.open(encoding="utf-8-sig", errors="replace") as fh:
        first = fh.readline()
    delimiter = ";" if ";" in first else ","
    names = {h.strip() for h in first.strip().split(delimiter)}
    for layout in (_IIOT, _UNIVERSITY):
        if layout.truth in names and layout.delimiter == delimiter:
            return layout
    raise DataValidationError(
        f"{path}, line 1: unknown layout; a features file needs {_IIOT.truth!r} (IIoT: ',' fields, "
        f"mm) or {_UNIVERSITY.truth!r} (University: ';' fields, decimal comma, m) in its header"
    )


def _read_features(path: Path, errors: str, counts: dict) -> pd.DataFrame | None:
    lay = _layout(path)
    numeric = (*CORE_COLUMNS, lay.truth, lay.error, *lay.extra_numeric)
    rows = read_delimited(
        path,
        numeric=numeric,
        text=lay.text,
        delimiter=lay.delimiter,
        decimal=lay.decimal,
        errors=errors,
        counts=counts,
    )
    if not len(rows):
        return None
    v = rows.values
    keep = np.ones(len(rows), dtype=bool)
    keep &= reject_rows(
        ~np.isin(v["label"], (0.0, 1.0)),
        rows,
        "unknown_label",
        errors,
        counts,
        lambda i: f"column 'label' is {v['label'][i]:g}; expected 0 (LOS) or 1 (NLOS)",
    )
    neg = (v["estimated_range"] < 0) | (v[lay.truth] < 0)
    keep &= reject_rows(
        neg & keep,
        rows,
        "negative_distance",
        errors,
        counts,
        lambda i: (
            f"column 'estimated_range' / {lay.truth!r} is {v['estimated_range'][i]:g} / "
            f"{v[lay.truth][i]:g}; distances cannot be negative"
        ),
    )
    # error sign, per file: the convention most decisive rows follow
    tol = ERROR_TOL_M / lay.to_m + 1e-9
    diff = v["estimated_range"] - v[lay.truth]
    plus = np.abs(v[lay.error] - diff) <= tol
    minus = np.abs(v[lay.error] + diff) <= tol
    decisive = keep & (np.abs(diff) > tol)
    flipped = int((minus & decisive).sum()) > int((plus & decisive).sum())
    convention = "true_minus_measured" if flipped else "measured_minus_true"
    agrees = minus if flipped else plus
    keep &= reject_rows(
        ~agrees & keep,
        rows,
        "error_disagrees",
        errors,
        counts,
        lambda i: (
            f"column {lay.error!r} is {v[lay.error][i]:g} but estimated_range - {lay.truth} is "
            f"{diff[i]:g}; the file's other rows use {convention}"
        ),
    )
    # FP_INDEX format, per file
    q106 = v["fpindex"] > LAST_TAP
    in_q106 = int((q106 & keep).sum()) > int((~q106 & keep).sum())
    keep &= reject_rows(
        (q106 != in_q106) & keep,
        rows,
        "fp_index_format",
        errors,
        counts,
        lambda i: (
            f"column 'fpindex' is {v['fpindex'][i]:g}, but the file's other rows hold "
            f"{'Q10.6 register values (> 1015)' if in_q106 else 'tap indices (<= 1015)'}"
        ),
    )
    if not keep.any():
        return None
    v = {c: a[keep] for c, a in v.items()}
    lines = rows.lines[keep]
    n = len(lines)
    name = path.stem.removeprefix("features_")
    counts["error_sign"][path.name] = convention
    counts["error_sign_flipped_rows"] += n if flipped else 0
    counts["fp_index_format"][path.name] = "q10.6" if in_q106 else "taps"
    counts["distance_unit"][path.name] = "mm" if lay.to_m == 1e-3 else "m"
    if "msid" in v:
        session = [
            f"{name}/{a}-{b}/ms{m:g}"
            for a, b, m in zip(v["location_from"], v["location_to"], v["msid"], strict=True)
        ]
    else:
        session = [name] * n
    diag_cols = np.column_stack([v[c] for c in DIAG_NAMES] + ([v["bias"]] if "bias" in v else []))
    keys = [*DIAG_NAMES.values(), *(["bias"] if "bias" in v else [])]
    los = v["label"] == 0.0
    return range_only_frame(
        DATASET,
        DEVICE,
        session,
        lines - 2,
        v["estimated_range"] * lay.to_m,
        source=path,
        lines=lines,
        true_distance_m=v[lay.truth] * lay.to_m,
        los=los,
        condition=np.where(los, "los", "nlos").astype(object),
        rx_power_dbm=v["RX_power"].astype(np.float32),
        fp_power_dbm=v["FP_power"].astype(np.float32),
        noise_std=v["std_noise"].astype(np.float32),
        fp_index=(v["fpindex"] / (64.0 if in_q106 else 1.0)).astype(np.float32),
        diag=[dict(zip(keys, r, strict=True)) for r in diag_cols.tolist()],
    )


def read_ghent_idlab(
    root: str | os.PathLike | None = None,
    *,
    errors: Errors = "raise",
    progress: bool = False,
) -> ImportResult:
    """Read every ``features_*.csv`` file of the IDLab dataset into range-only rows.

    Parameters
    ----------
    root : str or path-like, optional
        The folder holding the ``features_`` and ``meta_`` files.  Default:
        ``uwbml.paths.data_root() / "ghent_idlab"``.
    errors : {"raise", "skip"}, default "raise"
        What a malformed line does (module docstring, "Accounting").
    progress : bool, default False
        Print one line per file to stderr.

    Returns
    -------
    ImportResult
        ``frame``: one row per kept line, files in name order.  ``counts``:
        ``files``, ``lines``, ``rows``, ``error_sign`` / ``fp_index_format`` /
        ``distance_unit`` ({file: what the file uses}), ``error_sign_flipped_rows``,
        ``skipped``.

    Raises
    ------
    ConfigError
        ``root`` missing or without a ``features_*.csv`` file, or a bad ``errors``.
    DataValidationError
        A header of unknown layout or without an expected column, or
        (``errors="raise"``) a malformed line; the message names file, line, column.
    """
    check_errors(errors)
    folder = Path(root) if root is not None else data_root() / DATASET
    if not folder.is_dir():
        raise ConfigError(f"{folder}: folder not found; pass the IDLab dataset folder as root")
    counts: dict = {
        "files": 0,
        "lines": 0,
        "rows": 0,
        "error_sign": {},
        "error_sign_flipped_rows": 0,
        "fp_index_format": {},
        "distance_unit": {},
        "skipped": {},
    }
    files = []
    for p in sorted(folder.iterdir()):
        if not p.is_file():
            ignore_file(counts, "folder", p.name)
        elif p.name.startswith("features_") and p.suffix == ".csv":
            files.append(p)
        elif p.name.startswith("meta_") and p.suffix == ".csv":
            ignore_file(counts, "meta_file", p.name)
        elif p.name.lower().startswith("features_") and p.suffix.lower() == ".csv":
            ignore_file(counts, "name_case_differs", p.name)
        else:
            ignore_file(counts, "other_file", p.name)
    if not files:
        raise ConfigError(
            f"{folder}: no features_*.csv files; pass the IDLab dataset folder as root"
        )
    frames = read_each(files, lambda p: _read_features(p, errors, counts), counts, dataset=DATASET,
                       progress=progress)
    return finish(frames, counts, folder, len(files), "features files")
