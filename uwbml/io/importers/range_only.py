"""Shared pieces of the importers for range-only LOS/NLOS datasets (eWINE, IDLab, cliansang).

These public sets are flat delimited tables, one measurement per line, with a label
or a true distance but no node positions and no timestamps (:mod:`uwbml.io.schema`,
"Range-only datasets").  This module holds what their importers share:

* :func:`read_delimited`: one table file into float columns (and a few text columns),
  with every line accounted for: a blank line, a line with the wrong number of
  fields or a field that is not a finite number is either an error naming the file,
  the line and the column (``errors="raise"``) or skipped and counted by reason
  (``errors="skip"``);
* :func:`dw1000_rx_level_dbm` / :func:`dw1000_fp_level_dbm`: the DW1000 received and
  first-path power estimates from the diagnostic registers (User Manual 4.7.2 /
  4.7.1), for sets that publish the registers but not (or not reliably) the levels;
* :func:`range_only_frame`: the contract columns every range-only row shares
  (``time_s`` and anchor positions null, ``anchor_id`` :data:`UNKNOWN_ANCHOR_ID`).
"""

from __future__ import annotations

import csv
import io
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd

from ...errors import ConfigError, DataValidationError
from ..schema import UNKNOWN_ANCHOR_ID, validated_table
from .result import ImportResult, validated_at

__all__ = [
    "DW1000_A_DB",
    "DW1000_QUANT_BITS",
    "Rows",
    "check_errors",
    "count_skip",
    "dw1000_fp_level_dbm",
    "dw1000_rx_level_dbm",
    "ignore_file",
    "range_only_frame",
    "read_delimited",
    "reject_rows",
    "validate_file_rows",
]

#: DW1000 UM 4.7.1/4.7.2 constant A (dB) by PRF in MHz; ../shared/reference/dw1000_diagnostics.yaml
#: (power_estimates.A); the PRF 64 value is configs/devices/dw1000.yaml power_formula.a_db
DW1000_A_DB: Mapping[int, float] = {16: 113.77, 64: 121.74}
#: the 2^17 of UM 4.7.2 (configs/devices/dw1000.yaml power_formula.quant_bits)
DW1000_QUANT_BITS = 17

Errors = Literal["raise", "skip"]


def ignore_file(counts: dict, reason: str, name: str) -> None:
    """Account for a file the importer does not read: ``counts["skipped"][reason]`` grows by
    one and ``counts["files_ignored"][reason]`` lists its name (the import report shows both)."""
    count_skip(counts, reason)
    counts.setdefault("files_ignored", {}).setdefault(reason, []).append(name)


def validate_file_rows(frame: pd.DataFrame, path: Path, lines: np.ndarray) -> pd.DataFrame:
    """Check one file's rows against the contract; an error names the file and its line.

    ``lines[i]`` is the 1-based line of row ``i`` in ``path``; the contract's
    ``"PATH: column 'c', row i: ..."`` becomes ``"PATH, line L: column 'c': ..."``.
    The frame is marked validated (:func:`finish` does not check it again).
    """
    return validated_at(frame, str(path), lambda i: f"{path}, line {int(lines[i])}")


def count_skip(counts: dict, reason: str, n: int = 1) -> None:
    """Add ``n`` to ``counts["skipped"][reason]``."""
    if n:
        skipped = counts.setdefault("skipped", {})
        skipped[reason] = skipped.get(reason, 0) + int(n)


def reject_rows(
    bad: np.ndarray, rows: Rows, reason: str, errors: str, counts: dict, message
) -> np.ndarray:
    """Raise at the first ``bad`` row of ``rows``, or count them as skipped.

    Parameters
    ----------
    bad : ndarray of bool, shape (len(rows),)
        Rows that break a rule.
    rows : Rows
        Gives the file and the line of each row for the message.
    reason : str
        Key of ``counts["skipped"]`` (``errors="skip"``).
    errors : {"raise", "skip"}
    counts : dict
    message : callable
        ``message(i)`` explains row ``i`` (the column and the value at fault).

    Returns
    -------
    ndarray of bool
        The rows to keep (``~bad``).
    """
    if not bad.any():
        return np.ones(len(bad), dtype=bool)
    if errors == "raise":
        i = int(np.argmax(bad))
        raise DataValidationError(
            f"{rows.path}, line {rows.lines[i]}: {message(i)} ({int(bad.sum())} such lines; "
            "pass errors='skip' to count and skip them)"
        )
    count_skip(counts, reason, int(bad.sum()))
    return ~bad


def read_each(files, read_one, counts: dict, *, dataset: str, progress: bool, name=lambda p: p.name,
              n_rows=len) -> list:
    """``read_one(path)`` for every file (counted in ``counts["files"]``, one progress line each
    when ``progress``); the results that are not None."""
    out = []
    for path in files:
        got = read_one(path)
        counts["files"] += 1
        if progress:
            print(f"{dataset}: {name(path)}: {0 if got is None else n_rows(got)} rows", file=sys.stderr)
        if got is not None:
            out.append(got)
    return out


def finish(frames: list, counts: dict, folder, n_files: int, what: str) -> ImportResult:
    """Concatenate the files' frames, count the rows, validate against the contract."""
    if not frames:
        raise DataValidationError(f"{folder}: no measurement line in {n_files} {what}")
    checked = all(f.attrs.get("validated_source") for f in frames)  # each file checked on its own lines
    frame = pd.concat(frames, ignore_index=True)
    frame.attrs.clear()
    counts["rows"] = len(frame)
    if not checked:
        validated_table(frame, source=str(folder))
    return ImportResult(frame=frame, counts=counts)


def check_errors(errors: str) -> None:
    """Raise :class:`ConfigError` unless ``errors`` is "raise" or "skip"."""
    if errors not in ("raise", "skip"):
        raise ConfigError(f"errors must be 'raise' or 'skip', got {errors!r}")


def dw1000_rx_level_dbm(cir_pwr, rxpacc, a_db: float) -> np.ndarray:
    """DW1000 received power estimate, dBm (User Manual 4.7.2).

    ``10 log10(C 2^17 / N^2) - A`` with ``C`` = CIR_PWR and ``N`` = RXPACC (not
    adjusted for the SFD: the datasets do not publish RXPACC_NOSAT, UM Table 18).

    Parameters
    ----------
    cir_pwr, rxpacc : array_like
        CIR_PWR register and preamble symbols accumulated.
    a_db : float
        A: 121.74 dB (PRF 64 MHz) or 113.77 dB (PRF 16 MHz), :data:`DW1000_A_DB`.

    Returns
    -------
    ndarray of float64
        NaN where ``C <= 0`` or ``N <= 0`` (no finite level).

    Examples
    --------
    >>> round(float(dw1000_rx_level_dbm(321, 123, DW1000_A_DB[64])), 4)
    -87.298
    """
    c = np.asarray(cir_pwr, dtype=np.float64)
    n = np.asarray(rxpacc, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 10.0 * np.log10(c * 2.0**DW1000_QUANT_BITS / n**2) - a_db
    return np.where((c > 0) & (n > 0), out, np.nan)


def dw1000_fp_level_dbm(fp_ampl1, fp_ampl2, fp_ampl3, rxpacc, a_db: float) -> np.ndarray:
    """DW1000 first-path power estimate, dBm (User Manual 4.7.1).

    ``10 log10((F1^2 + F2^2 + F3^2) / N^2) - A``; NaN where the sum or ``N`` is not
    positive.  Arguments as :func:`dw1000_rx_level_dbm`.

    Examples
    --------
    >>> round(float(dw1000_fp_level_dbm(2229, 2343, 2238, 123, DW1000_A_DB[64])), 4)
    -91.6441
    """
    f = sum(np.asarray(a, dtype=np.float64) ** 2 for a in (fp_ampl1, fp_ampl2, fp_ampl3))
    n = np.asarray(rxpacc, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 10.0 * np.log10(f / n**2) - a_db
    return np.where((f > 0) & (n > 0), out, np.nan)


@dataclass(frozen=True)
class Rows:
    """The rows kept from one delimited file.

    Attributes
    ----------
    path : Path
        The file.
    header : tuple of str
        Its column names (a trailing empty name, from a trailing delimiter, dropped).
    values : dict
        Column name -> ``ndarray`` of shape ``(n,)``: float64 for numeric columns,
        object (str) for text columns; optional columns the file lacks are absent.
    lines : ndarray of int64, shape (n,)
        1-based line number of each kept row (the header is line 1).
    """

    path: Path
    header: tuple[str, ...]
    values: dict
    lines: np.ndarray

    def __len__(self) -> int:
        return len(self.lines)


def _split(line: str, delimiter: str) -> list[str]:
    if '"' in line:
        return next(csv.reader([line], delimiter=delimiter))
    return line.split(delimiter)


def read_delimited(
    path: Path,
    *,
    numeric: Sequence[str],
    text: Sequence[str] = (),
    optional: Sequence[str] = (),
    delimiter: str = ",",
    decimal: str = ".",
    errors: Errors = "raise",
    counts: dict,
) -> Rows:
    """Read the named columns of a delimited file with a header line.

    Every data line is read, or counted in ``counts["skipped"]`` under
    ``blank_line``, ``wrong_field_count`` or ``non_numeric_field`` (the last two
    only with ``errors="skip"``; with ``errors="raise"`` they raise).
    ``counts["lines"]`` grows by the number of data lines in the file.

    Parameters
    ----------
    path : Path
        The file (UTF-8; a byte-order mark is ignored).
    numeric : sequence of str
        Columns that must hold a finite number in every kept row.
    text : sequence of str, default ()
        Columns kept as text.
    optional : sequence of str, default ()
        Names (among ``numeric`` / ``text``) the header may lack.
    delimiter : str, default ","
        Field separator.
    decimal : {".", ","}, default "."
        Decimal mark.
    errors : {"raise", "skip"}, default "raise"
        What a malformed line does.
    counts : dict
        The importer's counts, updated in place.

    Returns
    -------
    Rows

    Raises
    ------
    DataValidationError
        Unreadable or empty file, a header without a required column, or (with
        ``errors="raise"``) a malformed line; the message names the file and the
        line, and the column where one is at fault.
    """
    try:
        content = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DataValidationError(f"{path}: not UTF-8 text ({exc})") from None
    lines = content.splitlines()
    if not lines or not lines[0].strip():
        raise DataValidationError(f"{path}, line 1: empty file or blank header line")
    header = [h.strip() for h in _split(lines[0], delimiter)]
    n_fields = len(header)
    if header[-1] == "":  # a trailing delimiter on every line
        header = header[:-1]
    present = set(header)
    missing = [c for c in (*numeric, *text) if c not in present and c not in optional]
    if missing:
        raise DataValidationError(
            f"{path}, line 1: header lacks column{'s' if len(missing) > 1 else ''} "
            f"{', '.join(map(repr, missing))} (delimiter {delimiter!r}; header starts "
            f"{', '.join(map(repr, header[:6]))})"
        )
    num = [c for c in numeric if c in present]
    txt = [c for c in text if c in present]
    counts["lines"] = counts.get("lines", 0) + len(lines) - 1
    good: list[str] = []
    line_no: list[int] = []
    for k, line in enumerate(lines[1:], start=2):
        if not line.strip():
            count_skip(counts, "blank_line")
            continue
        got = line.count(delimiter) + 1 if '"' not in line else len(_split(line, delimiter))
        if got != n_fields:
            if errors == "skip":
                count_skip(counts, "wrong_field_count")
                continue
            raise DataValidationError(
                f"{path}, line {k}: {got} fields, the header has {n_fields} "
                f"(delimiter {delimiter!r}; pass errors='skip' to count and skip such lines)"
            )
        good.append(line)
        line_no.append(k)
    lines_arr = np.asarray(line_no, dtype=np.int64)
    if not good:
        empty = {c: np.empty(0) for c in num} | {c: np.empty(0, dtype=object) for c in txt}
        return Rows(path, tuple(header), empty, lines_arr)
    values = _parse(path, lines[0], good, num, txt, delimiter, decimal)
    bad = np.zeros(len(good), dtype=bool)
    for c in num:
        bad |= ~np.isfinite(values[c])
    if bad.any():
        if errors == "raise":
            i = int(np.argmax(bad))
            fields = _split(good[i], delimiter)
            col = next(c for c in num if not np.isfinite(values[c][i]))
            raise DataValidationError(
                f"{path}, line {lines_arr[i]}: column {col!r} is {fields[header.index(col)][:40]!r}, "
                f"not a finite number ({int(bad.sum())} such lines; pass errors='skip' to count "
                "and skip them)"
            )
        count_skip(counts, "non_numeric_field", int(bad.sum()))
        values = {c: v[~bad] for c, v in values.items()}
        lines_arr = lines_arr[~bad]
    return Rows(path, tuple(header), values, lines_arr)


def _parse(
    path: Path,
    header_line: str,
    good: list[str],
    num: list[str],
    txt: list[str],
    delimiter: str,
    decimal: str,
) -> dict:
    """Columns of the well-formed lines; a cell that is not a number becomes NaN."""
    block = io.StringIO("\n".join([header_line, *good]))
    dtypes = {c: np.float64 for c in num} | {c: str for c in txt}
    kw = dict(sep=delimiter, decimal=decimal, usecols=[*num, *txt], skip_blank_lines=False)
    try:
        frame = pd.read_csv(block, dtype=dtypes, keep_default_na=False, na_values=[""], **kw)
    except ValueError:  # some cell is not a number: read as text, convert column by column
        block.seek(0)
        frame = pd.read_csv(block, dtype=str, keep_default_na=False, na_values=[""], **kw)
        for c in num:
            cells = frame[c].astype("string").str.strip()
            if decimal != ".":
                cells = cells.str.replace(decimal, ".", regex=False)
            frame[c] = pd.to_numeric(cells, errors="coerce")
    frame.columns = [str(c).strip() for c in frame.columns]
    if len(frame) != len(good):
        raise DataValidationError(f"{path}: read {len(frame)} rows from {len(good)} lines")
    out = {c: frame[c].to_numpy(dtype=np.float64, na_value=np.nan) for c in num}
    out |= {c: frame[c].fillna("").astype(str).str.strip().to_numpy(dtype=object) for c in txt}
    return out


def range_only_frame(
    dataset: str,
    device: str,
    session: Sequence[str] | np.ndarray,
    epoch: np.ndarray,
    measured_distance_m: np.ndarray,
    *,
    source: Path | None = None,
    lines: np.ndarray | None = None,
    **columns,
) -> pd.DataFrame:
    """Data-contract rows of a range-only dataset.

    ``time_s``, ``anchor_x_m``, ``anchor_y_m`` and ``anchor_z_m`` are null and
    ``anchor_id`` is :data:`~uwbml.io.schema.UNKNOWN_ANCHOR_ID` (the sets do not say
    which node ranged); ``columns`` adds any optional contract column, in the
    contract's order when validated.

    Parameters
    ----------
    dataset, device : str
        Dataset name and device profile id.
    session : sequence of str, shape (n,)
        Recording of each row.
    epoch : ndarray of int, shape (n,)
        Measurement index within the session.
    measured_distance_m : ndarray of float, shape (n,)
        Reported ranges, metres.
    source, lines : Path and ndarray of int, optional
        The file the rows come from and each row's 1-based line: the rows are then
        checked against the contract here (:func:`validate_file_rows`), so an error
        names the file and the line.
    **columns
        Optional contract columns, each of length ``n``.

    Returns
    -------
    pandas.DataFrame
    """
    n = len(measured_distance_m)
    frame = pd.DataFrame(
        {
            "dataset": dataset,
            "session": pd.array(list(session), dtype=object),
            "epoch": np.asarray(epoch, dtype=np.int64),
            "time_s": np.full(n, np.nan),
            "device": device,
            "anchor_id": UNKNOWN_ANCHOR_ID,
            "anchor_x_m": np.full(n, np.nan),
            "anchor_y_m": np.full(n, np.nan),
            "anchor_z_m": np.full(n, np.nan),
            "measured_distance_m": np.asarray(measured_distance_m, dtype=np.float64),
        },
        index=pd.RangeIndex(n),
    )
    for name, values in columns.items():
        if isinstance(values, list):  # arrays or dicts per row: keep one object per cell
            values = pd.Series(values, index=frame.index, dtype=object)
        frame[name] = values
    if source is not None:
        validate_file_rows(frame, Path(source), np.asarray(lines if lines is not None else epoch + 2))
    return frame
