"""Import any CSV whose columns map onto the data contract through a YAML column map.

A column map is a mapping ``{contract_column: spec}`` where ``spec`` is one of

* ``{column: SRC_NAME}``, optionally with the keys below: copy the CSV column
  ``SRC_NAME``;

  - ``unit: UNIT``: convert from ``UNIT`` to the contract's SI unit (table below);
  - ``scale: FACTOR``: multiply by ``FACTOR`` (after the unit, if both are given),
    e.g. ``scale: 0.001`` for millimetres; numeric columns only, never a ``*_dbm``
    column (a factor on decibels is meaningless: use ``unit``);
  - ``values: {RAW: VALUE, ...}``: a value map applied to the cell text before any
    conversion, e.g. ``los: {column: label, values: {0: true, 1: false}}`` or
    ``condition: {column: label, values: {1: los, 2: nlos, 3: multipath}}``.  A key
    matches a cell by its text, or by its number when both are numbers (``0``
    matches ``0.0``); a non-empty cell that no key matches is an error; a key mapped
    to ``null`` makes that code "unknown";
  - ``optional: true``: the CSV may lack the column; the contract column is then
    null in every row (never an invented placeholder).  Not allowed for a column
    every row needs (``dataset``, ``session``, ``epoch``, ``device``,
    ``anchor_id``, ``measured_distance_m``);

* ``{value: CONSTANT}`` or a bare scalar (``dataset: mylab``): the same value on
  every row (``null`` for "unknown");
* for ``diag`` only: a list of CSV column names, or a mapping
  ``{diag_key: SRC_NAME}`` or ``{diag_key: {column: SRC_NAME, scale: F, optional: true}}``;
  each becomes one native diagnostic of the row.

One more top-level key is not a contract column: ``csv: {delimiter: ";", decimal: ","}``
gives the file's field separator and decimal mark (defaults ``,`` and ``.``; the
keyword arguments of :func:`read_csv_mapped` override it).

Range-only data (:mod:`uwbml.io.schema`, "Range-only datasets"): ``time_s``,
``anchor_x_m``, ``anchor_y_m`` and ``anchor_z_m`` may be left out of the map; they
are then null, which the contract accepts when no row of the dataset has an anchor
position (and rejects, naming the row, when some rows do).

Units by contract column (the left-hand unit is the contract's)::

    *_m (positions, distances)  m, cm, mm, km; or a time of flight s, ms, us, ns, ps
                                (multiplied by the speed of light)
    time_s                      s, ms, us, ns
    rx_power_dbm, fp_power_dbm  dBm, dBW, mW, W
    cir_period_ns               ns, ps, us, s

Other columns take no unit.  ``los`` accepts true/false, 1/0, yes/no,
los/nlos (or anything through a value map).  Example maps:
``configs/importers/example_csv_map.yaml`` (positions, units) and
``configs/importers/example_range_only_map.yaml`` (range-only, value map, scale,
``;`` and decimal comma).

Errors: an unknown contract column, an unknown or inapplicable unit, scale or value
map, a missing required column or a (non-optional) CSV column the file lacks raise
:class:`~uwbml.errors.ConfigError`; a value that cannot be converted raises
:class:`~uwbml.errors.DataValidationError` naming the file, the CSV column and
the line (1-based, the header is line 1).  The result is checked with
:func:`uwbml.io.validated_table`.
"""

from __future__ import annotations

import difflib
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from ...config_files import read_yaml_mapping
from ...errors import ConfigError, DataValidationError
from ..schema import (
    NULLABLE_REQUIRED,
    OPTIONAL_COLUMNS,
    RANGE_ONLY_NULLABLE,
    REQUIRED_COLUMNS,
    validated_table,
)

# one result type for every importer (defined with the first one)
from .result import ImportResult

__all__ = ["numeric_cells", "read_csv_mapped", "load_column_map", "UNIT_FACTORS", "CSV_OPTIONS_KEY"]

SPEED_OF_LIGHT_M_S = 299_792_458.0
#: top-level key of a column map that holds the file format (delimiter, decimal mark)
CSV_OPTIONS_KEY = "csv"

_CONTRACT = {**REQUIRED_COLUMNS, **OPTIONAL_COLUMNS}
_MAY_BE_NULL = NULLABLE_REQUIRED | RANGE_ONLY_NULLABLE  # required columns a map may leave out
_TOF = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9, "ps": 1e-12}

#: multiplicative factor from each accepted unit to the contract unit, by unit kind
UNIT_FACTORS: Mapping[str, Mapping[str, float]] = {
    "length": {
        "m": 1.0,
        "cm": 1e-2,
        "mm": 1e-3,
        "km": 1e3,
        **{u: f * SPEED_OF_LIGHT_M_S for u, f in _TOF.items()},
    },
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9},
    "period": {"ns": 1.0, "ps": 1e-3, "us": 1e3, "s": 1e9},
}
_POWER_UNITS = ("dBm", "dBW", "mW", "W")  # logarithmic: handled by _to_dbm
_TRUE = {"true", "1", "yes", "y", "t", "los"}
_FALSE = {"false", "0", "no", "n", "f", "nlos"}
_UNSUPPORTED = {"cir_re", "cir_im"}  # a CIR is not one CSV cell
_COLUMN_KEYS = {"column", "unit", "scale", "values", "optional"}
_DIAG_KEYS = {"column", "scale", "optional"}
_CSV_KEYS = {"delimiter": ",", "decimal": "."}


def _unit_kind(column: str) -> str | None:
    if column == "time_s":
        return "time"
    if column == "cir_period_ns":
        return "period"
    if column.endswith("_dbm"):
        return "power"
    if column.endswith("_m"):
        return "length"
    return None


def _to_dbm(values: np.ndarray, unit: str) -> np.ndarray:
    if unit == "dBm":
        return values
    if unit == "dBW":
        return values + 30.0
    with np.errstate(divide="ignore", invalid="ignore"):
        mw = values * (1e3 if unit == "W" else 1.0)
        out = 10.0 * np.log10(mw)
    return np.where(mw > 0, out, np.nan)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def load_column_map(column_map: Mapping[str, Any] | str | os.PathLike) -> dict[str, Any]:
    """Read (if a path) and check a column map; return it as a plain dict.

    Returns
    -------
    dict
        ``{contract_column: spec}`` with every spec a dict, plus the file format
        under :data:`CSV_OPTIONS_KEY` (``{"delimiter": ..., "decimal": ...}``).

    Raises
    ------
    ConfigError
        File missing or not a YAML mapping, unknown contract column, unknown
        unit, a unit / scale / value map on a column that takes none, a
        malformed spec, an ``optional`` column every row needs, bad ``csv``
        options, or a required contract column not mapped.
    """
    where = "column map"
    if isinstance(column_map, (str, os.PathLike)):
        where = f"column map {column_map}"
        column_map = read_yaml_mapping(
            column_map, "column map", "a mapping {contract_column: spec}"
        )
    if not isinstance(column_map, Mapping):
        raise ConfigError(
            f"{where}: expected a mapping {{contract_column: spec}}, got {type(column_map).__name__}"
        )
    out: dict[str, Any] = {
        CSV_OPTIONS_KEY: _check_csv_options(column_map.get(CSV_OPTIONS_KEY), where)
    }
    for name, spec in column_map.items():
        if name == CSV_OPTIONS_KEY:
            continue
        if name not in _CONTRACT:
            close = difflib.get_close_matches(str(name), list(_CONTRACT), n=1)
            guess = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"{where}: {name!r} is not a data-contract column{guess}")
        if name in _UNSUPPORTED:
            raise ConfigError(f"{where}: {name!r} cannot come from one CSV cell; leave it out")
        if name == "diag":
            out[name] = _check_diag_spec(spec, where)
            continue
        if not isinstance(spec, Mapping):
            out[name] = {"value": spec}
            continue
        out[name] = _check_column_spec(name, spec, where)
    missing = [n for n in REQUIRED_COLUMNS if n not in out and n not in _MAY_BE_NULL]
    if missing:
        raise ConfigError(
            f"{where}: required contract column{'s' if len(missing) > 1 else ''} "
            f"{', '.join(map(repr, missing))} not mapped; map each to a CSV column or a constant"
        )
    return out


def _check_csv_options(spec: Any, where: str) -> dict[str, str]:
    if spec is None:
        return dict(_CSV_KEYS)
    if not isinstance(spec, Mapping) or not set(spec) <= set(_CSV_KEYS):
        raise ConfigError(
            f"{where}: {CSV_OPTIONS_KEY!r} must be a mapping with keys delimiter and/or decimal, "
            f"e.g. {{delimiter: ';', decimal: ','}}; got {spec!r}"
        )
    return _check_format(spec.get("delimiter", ","), spec.get("decimal", "."), where)


def _check_format(delimiter: Any, decimal: Any, where: str) -> dict[str, str]:
    if not isinstance(delimiter, str) or len(delimiter) != 1:
        raise ConfigError(f"{where}: delimiter must be one character, got {delimiter!r}")
    if decimal not in (".", ","):
        raise ConfigError(f"{where}: decimal must be '.' or ',', got {decimal!r}")
    if decimal == delimiter:
        raise ConfigError(
            f"{where}: decimal mark and delimiter are both {decimal!r}; a file with a decimal comma "
            "needs another delimiter (usually ';')"
        )
    return {"delimiter": delimiter, "decimal": decimal}


def _check_column_spec(name: str, spec: Mapping, where: str) -> dict[str, Any]:
    keys = set(spec)
    if keys != {"value"} and not ("column" in keys and keys <= _COLUMN_KEYS):
        raise ConfigError(
            f"{where}: {name!r}: expected {{column: NAME[, unit: UNIT]}} (optional keys: "
            f"{', '.join(sorted(_COLUMN_KEYS - {'column'}))}) or {{value: CONSTANT}}, "
            f"got keys {sorted(keys)}"
        )
    target = _CONTRACT[name]
    numeric = pa.types.is_integer(target) or pa.types.is_floating(target)
    kind = _unit_kind(name)
    if kind is not None and "column" in spec and "unit" not in spec and "scale" not in spec:
        # the file's unit is never assumed (issue 16: millimetres were read as metres)
        allowed = _POWER_UNITS if kind == "power" else tuple(UNIT_FACTORS.get(kind, ()))
        raise ConfigError(
            f"{where}: {name!r} is a {kind} column: say its unit in the file, unit: one of "
            f"{', '.join(allowed)}" + ("" if kind == "power" else " (or scale: FACTOR to the SI unit)")
        )
    if "unit" in spec:
        allowed = _POWER_UNITS if kind == "power" else tuple(UNIT_FACTORS.get(kind or "", ()))
        if not allowed:
            raise ConfigError(f"{where}: {name!r} takes no unit, got unit {spec['unit']!r}")
        if spec["unit"] not in allowed:
            raise ConfigError(
                f"{where}: {name!r}: unknown unit {spec['unit']!r}; expected one of "
                f"{', '.join(allowed)}"
            )
    if "scale" in spec:
        scale = spec["scale"]
        if not numeric or kind == "power":
            why = "a decibel column (use unit)" if kind == "power" else f"a {target} column"
            raise ConfigError(f"{where}: {name!r}: scale applies to numeric columns, not {why}")
        if not _is_number(scale) or not math.isfinite(scale) or scale == 0:
            raise ConfigError(
                f"{where}: {name!r}: scale must be a finite non-zero number, got {scale!r}"
            )
    if "values" in spec:
        _check_value_map(name, spec["values"], target, where)
    if "optional" in spec:
        if not isinstance(spec["optional"], bool):
            raise ConfigError(f"{where}: {name!r}: optional must be true or false")
        if spec["optional"] and name in REQUIRED_COLUMNS and name not in _MAY_BE_NULL:
            raise ConfigError(
                f"{where}: {name!r} is needed in every row, so it cannot be optional; map it to a "
                "CSV column every file has, or to a constant"
            )
    return dict(spec)


def _check_value_map(name: str, values: Any, target: pa.DataType, where: str) -> None:
    if not isinstance(values, Mapping) or not values:
        raise ConfigError(f"{where}: {name!r}: values must be a non-empty mapping {{RAW: VALUE}}")
    if pa.types.is_boolean(target):
        ok, expected = (lambda v: v is None or isinstance(v, bool)), "true, false or null"
    elif pa.types.is_string(target):
        ok, expected = (lambda v: v is None or isinstance(v, (str, int, float))), "text or null"
    else:
        ok, expected = (lambda v: v is None or _is_number(v)), "numbers or null"
    bad = [v for v in values.values() if not ok(v)]
    if bad:
        raise ConfigError(
            f"{where}: {name!r}: value map entries must be {expected}, got {bad[0]!r}"
        )


def _check_diag_spec(spec: Any, where: str) -> dict[str, dict]:
    if isinstance(spec, list) and all(isinstance(s, str) for s in spec):
        return {s: {"column": s} for s in spec}
    if isinstance(spec, Mapping):
        out = {}
        for key, value in spec.items():
            if isinstance(value, str):
                out[str(key)] = {"column": value}
                continue
            if not isinstance(value, Mapping) or not {"column"} <= set(value) <= _DIAG_KEYS:
                break
            if "scale" in value and (not _is_number(value["scale"]) or value["scale"] == 0):
                raise ConfigError(f"{where}: diag {key!r}: scale must be a non-zero number")
            out[str(key)] = dict(value)
        else:
            return out
    raise ConfigError(
        f"{where}: 'diag' must be a list of CSV column names or a mapping {{diag_key: CSV column}} "
        "or {diag_key: {column: CSV column, scale: F, optional: true}}"
    )


def numeric_cells(
    raw: pd.Series, path: Path, src: str, decimal: str = ".", lines: np.ndarray | None = None
) -> np.ndarray:
    """Float values of one CSV column (empty cells -> NaN); non-numbers raise.

    ``lines`` gives each value's 1-based line in the file (default: data row + 2).
    """
    text = raw.astype("string").str.strip()
    if decimal != ".":
        text = text.str.replace(decimal, ".", regex=False)
    values = pd.to_numeric(text, errors="coerce").to_numpy(dtype=np.float64, na_value=np.nan)
    # to_numeric parses "-0" as the integer 0: keep the sign the text has (a bit-exact round trip)
    negative_zero = (values == 0) & text.str.startswith("-").fillna(False).to_numpy(dtype=bool)
    values[negative_zero] = -0.0
    bad = np.isnan(values) & text.notna().to_numpy() & (text != "").to_numpy()
    if bad.any():
        i = int(np.argmax(bad))
        line = int(lines[i]) if lines is not None else i + 2
        raise DataValidationError(
            f"{path}: column {src!r}, line {line}: value {raw.astype('string').iloc[i]!r} is not a "
            f"number ({int(bad.sum())} bad values in this column)"
        )
    return values


def _bool(raw: pd.Series, path: Path, src: str) -> pd.Series:
    text = raw.astype("string").str.strip().str.lower()
    out = pd.Series(pd.NA, index=raw.index, dtype="boolean")
    out[text.isin(_TRUE).fillna(False).to_numpy()] = True
    out[text.isin(_FALSE).fillna(False).to_numpy()] = False
    bad = (out.isna() & text.notna() & (text != "")).to_numpy()
    if bad.any():
        i = int(np.argmax(bad))
        raise DataValidationError(
            f"{path}: column {src!r}, line {i + 2}: value {raw.iloc[i]!r} is not a boolean; "
            "use true/false, 1/0, yes/no or los/nlos, or give a value map"
        )
    return out.astype(object).where(out.notna(), None)


def _apply_value_map(
    name: str, col: pd.Series, values: Mapping, path: Path, src: str, decimal: str
) -> pd.Series:
    """Cells replaced by the value map (None for empty cells); unmapped text raises."""
    text = col.astype("string").str.strip()
    exact = {str(k).strip(): v for k, v in values.items()}
    by_number = {float(k): v for k, v in values.items() if _is_number(k)}
    lookup: dict[str, Any] = {}
    unmapped = []
    for cell in text.dropna().unique():
        if cell == "":
            continue
        if cell in exact:
            lookup[cell] = exact[cell]
            continue
        try:
            number = float(cell.replace(decimal, ".") if decimal != "." else cell)
        except ValueError:
            number = None
        if number is not None and number in by_number:
            lookup[cell] = by_number[number]
        else:
            unmapped.append(cell)
    if unmapped:
        bad = text.isin(unmapped).fillna(False).to_numpy()
        i = int(np.argmax(bad))
        raise DataValidationError(
            f"{path}: column {src!r}, line {i + 2}: value {text.iloc[i]!r} is not in the value map "
            f"of {name!r} (keys: {', '.join(map(repr, exact))}; {int(bad.sum())} such cells)"
        )
    mapped = [lookup.get(v) if isinstance(v, str) else None for v in text.astype(object)]
    return pd.Series(mapped, index=col.index, dtype=object)


def _convert(name: str, spec: dict, raw: pd.DataFrame, path: Path, decimal: str) -> Any:
    target = _CONTRACT[name]
    n = len(raw)
    if "value" in spec:
        value = spec["value"]
        if pa.types.is_string(target) and value is not None:
            value = str(value)
        return [value] * n
    src = spec["column"]
    if src not in raw.columns:  # an optional column the file lacks: unknown, never invented
        return np.full(n, np.nan) if pa.types.is_floating(target) else [None] * n
    col = raw[src]
    mapped = (
        _apply_value_map(name, col, spec["values"], path, src, decimal)
        if "values" in spec
        else None
    )
    if pa.types.is_string(target):
        source = mapped if mapped is not None else col.astype(object).where(col.notna(), None)
        return source.map(lambda v: v if v is None else str(v).strip())
    if pa.types.is_boolean(target):
        return mapped if mapped is not None else _bool(col, path, src)
    if mapped is not None:
        values = np.array([np.nan if v is None else float(v) for v in mapped], dtype=np.float64)
    else:
        values = numeric_cells(col, path, src, decimal)
    unit = spec.get("unit")
    if unit is not None:
        kind = _unit_kind(name)
        if kind == "power" and unit in ("mW", "W"):
            bad = ~np.isnan(values) & (values <= 0)
            if bad.any():
                i = int(np.argmax(bad))
                raise DataValidationError(
                    f"{path}: column {src!r}, line {i + 2}: value {col.iloc[i]!r} is no power in {unit} (must be > 0; "
                    f"{int(bad.sum())} of {int((~np.isnan(values)).sum())} values are <= 0): are the values dBm "
                    "already? map the column with unit: dBm"
                )
        values = _to_dbm(values, unit) if kind == "power" else values * UNIT_FACTORS[kind][unit]
    if "scale" in spec:
        values = values * float(spec["scale"])
    if pa.types.is_integer(target):
        frac = ~np.isnan(values) & (values != np.round(values))
        if frac.any():
            i = int(np.argmax(frac))
            raise DataValidationError(
                f"{path}: column {src!r}, line {i + 2}: value {col.iloc[i]!r} is not an integer"
            )
        if np.isnan(values).any():
            i = int(np.argmax(np.isnan(values)))
            raise DataValidationError(f"{path}: column {src!r}, line {i + 2}: empty value")
        return values.astype(np.int64)
    return values


def read_csv_mapped(
    path: str | os.PathLike,
    column_map: Mapping[str, Any] | str | os.PathLike,
    *,
    delimiter: str | None = None,
    decimal: str | None = None,
) -> ImportResult:
    """Read a CSV file into data-contract rows through a column map.

    Parameters
    ----------
    path : str or path-like
        The CSV file, with a header line.
    column_map : mapping or path to a YAML file
        ``{contract_column: spec}`` as described in the module docstring.
    delimiter : str, optional
        Field separator; default: the map's ``csv.delimiter``, else ``","``.
    decimal : {".", ","}, optional
        Decimal mark of the numbers; default: the map's ``csv.decimal``, else ``"."``.

    Returns
    -------
    ImportResult
        ``frame``: one row per CSV data line, contract columns only (CSV
        columns not named in the map are ignored); ``counts``:
        ``{"rows": n, "skipped": {}}`` (this importer skips nothing: a bad line
        is an error), plus ``absent_optional_columns`` (sorted CSV names) when the
        file lacks optional columns, whose contract columns are then null.

    Raises
    ------
    ConfigError
        Bad column map (see :func:`load_column_map`), bad delimiter / decimal, or
        a mapped (non-optional) CSV column that the file lacks.
    DataValidationError
        File missing or unreadable, or a value that does not convert; the
        message names the file, the column and the line.  Contract checks
        (negative distance, unknown device ...) name the 0-based data row.

    Examples
    --------
    >>> import io, tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "r.csv"
    >>> _ = p.write_text("t,a,ax,ay,r_cm\\n0.0,A1,0,0,250\\n")
    >>> m = {"dataset": "demo", "session": "s0", "epoch": 0, "device": "dw1000",
    ...      "time_s": {"column": "t"}, "anchor_id": {"column": "a"},
    ...      "anchor_x_m": {"column": "ax"}, "anchor_y_m": {"column": "ay"},
    ...      "measured_distance_m": {"column": "r_cm", "unit": "cm"}}
    >>> read_csv_mapped(p, m).frame["measured_distance_m"].tolist()
    [2.5]

    A range-only file with a semicolon, a decimal comma, millimetres and a label code:

    >>> _ = p.write_text("range_mm;label\\n2500,5;0\\n")
    >>> m = {"dataset": "demo", "session": "s0", "epoch": 0, "device": "dw1000",
    ...      "anchor_id": "unknown", "csv": {"delimiter": ";", "decimal": ","},
    ...      "measured_distance_m": {"column": "range_mm", "scale": 0.001},
    ...      "los": {"column": "label", "values": {0: True, 1: False}}}
    >>> row = read_csv_mapped(p, m).frame.iloc[0]
    >>> float(row["measured_distance_m"]), bool(row["los"])
    (2.5005, True)
    """
    spec = load_column_map(column_map)
    fmt = spec.pop(CSV_OPTIONS_KEY)
    fmt = _check_format(
        fmt["delimiter"] if delimiter is None else delimiter,
        fmt["decimal"] if decimal is None else decimal,
        f"read_csv_mapped({path})",
    )
    path = Path(path)
    if not path.is_file():
        raise DataValidationError(f"{path}: file not found")
    try:
        raw = pd.read_csv(
            path, sep=fmt["delimiter"], dtype=str, keep_default_na=False, na_values=[""]
        )
    except (pd.errors.ParserError, UnicodeDecodeError, pd.errors.EmptyDataError) as exc:
        raise DataValidationError(f"{path}: cannot parse as CSV ({exc})") from None
    import csv

    with open(path, newline="", encoding="utf-8", errors="replace") as fh:
        names = [c.strip() for c in next(csv.reader(fh, delimiter=fmt["delimiter"]), [])]
    dup = sorted({c for c in names if names.count(c) > 1})
    if dup:  # pandas would rename the second to "x.1" and the map would read the first (issue 16)
        raise DataValidationError(
            f"{path}, line 1: the header repeats column{'s' if len(dup) > 1 else ''} {', '.join(map(repr, dup))}; "
            "which one holds the data is ambiguous: rename one"
        )
    raw.columns = [str(c).strip() for c in raw.columns]
    specs = [s for k, s in spec.items() if k != "diag" and "column" in s]
    specs += list(spec.get("diag", {}).values())
    missing = [
        s["column"] for s in specs if not s.get("optional") and s["column"] not in raw.columns
    ]
    missing = list(dict.fromkeys(missing))
    if missing:
        raise ConfigError(
            f"{path}: the column map names CSV column{'s' if len(missing) > 1 else ''} "
            f"{', '.join(map(repr, missing))}, which the file lacks (header: "
            f"{', '.join(map(repr, raw.columns))}); mark a column that may be absent optional: true"
        )
    absent = sorted({s["column"] for s in specs if s["column"] not in raw.columns})
    data: dict[str, Any] = {}
    for name in _CONTRACT:
        if name in spec and name != "diag":
            data[name] = _convert(name, spec[name], raw, path, fmt["decimal"])
        elif name in _MAY_BE_NULL:  # unmapped: unknown (range-only data, 2-D data)
            data[name] = np.full(len(raw), np.nan)
    if "diag" in spec:
        cols = {}
        for key, d in spec["diag"].items():
            if d["column"] in raw.columns:
                cols[key] = numeric_cells(raw[d["column"]], path, d["column"], fmt["decimal"])
                cols[key] = cols[key] * float(d.get("scale", 1.0))
        data["diag"] = [
            {k: float(v[i]) for k, v in cols.items() if not np.isnan(v[i])} for i in range(len(raw))
        ]
    frame = pd.DataFrame(data, index=pd.RangeIndex(len(raw)))
    validated_table(frame, source=str(path))
    counts = {"rows": len(frame), "skipped": {}}
    if absent:
        counts["absent_optional_columns"] = absent
    return ImportResult(frame=frame, counts=counts)
