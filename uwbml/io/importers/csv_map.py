"""Import any CSV whose columns map onto the data contract through a YAML column map.

A column map is a mapping ``{contract_column: spec}`` where ``spec`` is one of

* ``{column: SRC_NAME}`` or ``{column: SRC_NAME, unit: UNIT}``: copy the CSV
  column ``SRC_NAME``, converting from ``UNIT`` to the contract's SI unit;
* ``{value: CONSTANT}`` or a bare scalar (``dataset: mylab``): the same value on
  every row (``null`` for "unknown");
* for ``diag`` only: a list of CSV column names, or a mapping
  ``{diag_key: SRC_NAME}``; each becomes one native diagnostic of the row.

Units by contract column (the left-hand unit is the contract's)::

    *_m (positions, distances)  m, cm, mm, km; or a time of flight s, ms, us, ns, ps
                                (multiplied by the speed of light)
    time_s                      s, ms, us, ns
    rx_power_dbm, fp_power_dbm  dBm, dBW, mW, W
    cir_period_ns               ns, ps, us, s

Other columns take no unit.  ``los`` accepts true/false, 1/0, yes/no,
los/nlos.  An example map is ``configs/importers/example_csv_map.yaml``.

Errors: an unknown contract column, an unknown or inapplicable unit, a missing
required column or a CSV column the file lacks raise
:class:`~uwbml.errors.ConfigError`; a value that cannot be converted raises
:class:`~uwbml.errors.DataValidationError` naming the file, the CSV column and
the line (1-based, the header is line 1).  The result is checked with
:func:`uwbml.io.validated_table`.
"""

from __future__ import annotations

import difflib
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from ...config_files import read_yaml_mapping
from ...errors import ConfigError, DataValidationError
from ..schema import NULLABLE_REQUIRED, OPTIONAL_COLUMNS, REQUIRED_COLUMNS, validated_table

# one result type for every importer (defined with the first one)
from .result import ImportResult

__all__ = ["read_csv_mapped", "load_column_map", "UNIT_FACTORS"]

SPEED_OF_LIGHT_M_S = 299_792_458.0

_CONTRACT = {**REQUIRED_COLUMNS, **OPTIONAL_COLUMNS}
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


def load_column_map(column_map: Mapping[str, Any] | str | os.PathLike) -> dict[str, Any]:
    """Read (if a path) and check a column map; return it as a plain dict.

    Raises
    ------
    ConfigError
        File missing or not a YAML mapping, unknown contract column, unknown
        unit, a unit on a column that takes none, a malformed spec, or a
        required contract column not mapped.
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
    out: dict[str, Any] = {}
    for name, spec in column_map.items():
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
        keys = set(spec)
        if keys not in ({"column"}, {"column", "unit"}, {"value"}):
            raise ConfigError(
                f"{where}: {name!r}: expected {{column: NAME[, unit: UNIT]}} or {{value: CONSTANT}}, "
                f"got keys {sorted(keys)}"
            )
        if "unit" in spec:
            kind = _unit_kind(name)
            allowed = _POWER_UNITS if kind == "power" else tuple(UNIT_FACTORS.get(kind or "", ()))
            if not allowed:
                raise ConfigError(f"{where}: {name!r} takes no unit, got unit {spec['unit']!r}")
            if spec["unit"] not in allowed:
                raise ConfigError(
                    f"{where}: {name!r}: unknown unit {spec['unit']!r}; expected one of "
                    f"{', '.join(allowed)}"
                )
        out[name] = dict(spec)
    missing = [n for n in REQUIRED_COLUMNS if n not in out and n not in NULLABLE_REQUIRED]
    if missing:
        raise ConfigError(
            f"{where}: required contract column{'s' if len(missing) > 1 else ''} "
            f"{', '.join(map(repr, missing))} not mapped; map each to a CSV column or a constant"
        )
    return out


def _check_diag_spec(spec: Any, where: str) -> dict[str, str]:
    if isinstance(spec, list) and all(isinstance(s, str) for s in spec):
        return {s: s for s in spec}
    if isinstance(spec, Mapping) and all(isinstance(v, str) for v in spec.values()):
        return {str(k): v for k, v in spec.items()}
    raise ConfigError(
        f"{where}: 'diag' must be a list of CSV column names or a mapping {{diag_key: CSV column}}"
    )


def _numeric(raw: pd.Series, path: Path, src: str) -> np.ndarray:
    """Float values of one CSV column (empty cells -> NaN); non-numbers raise."""
    text = raw.astype("string").str.strip()
    values = pd.to_numeric(text, errors="coerce").to_numpy(dtype=np.float64, na_value=np.nan)
    bad = np.isnan(values) & text.notna().to_numpy() & (text != "").to_numpy()
    if bad.any():
        i = int(np.argmax(bad))
        raise DataValidationError(
            f"{path}: column {src!r}, line {i + 2}: value {text.iloc[i]!r} is not a number"
            f" ({int(bad.sum())} bad values in this column)"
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
            "use true/false, 1/0, yes/no or los/nlos"
        )
    return out.astype(object).where(out.notna(), None)


def _convert(name: str, spec: dict, raw: pd.DataFrame, path: Path) -> Any:
    target = _CONTRACT[name]
    n = len(raw)
    if "value" in spec:
        value = spec["value"]
        if pa.types.is_string(target) and value is not None:
            value = str(value)
        return [value] * n
    src = spec["column"]
    col = raw[src]
    if pa.types.is_string(target):
        return (
            col.astype(object)
            .where(col.notna(), None)
            .map(lambda v: v if v is None else str(v).strip())
        )
    if pa.types.is_boolean(target):
        return _bool(col, path, src)
    values = _numeric(col, path, src)
    unit = spec.get("unit")
    if unit is not None:
        kind = _unit_kind(name)
        values = _to_dbm(values, unit) if kind == "power" else values * UNIT_FACTORS[kind][unit]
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
    delimiter: str = ",",
) -> ImportResult:
    """Read a CSV file into data-contract rows through a column map.

    Parameters
    ----------
    path : str or path-like
        The CSV file, with a header line.
    column_map : mapping or path to a YAML file
        ``{contract_column: spec}`` as described in the module docstring.
    delimiter : str, default ","
        Field separator.

    Returns
    -------
    ImportResult
        ``frame``: one row per CSV data line, contract columns only (CSV
        columns not named in the map are ignored); ``counts``:
        ``{"rows": n, "skipped": {}}`` (this importer skips nothing: a bad
        line is an error).

    Raises
    ------
    ConfigError
        Bad column map (see :func:`load_column_map`) or a mapped CSV column
        that the file lacks.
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
    """
    spec = load_column_map(column_map)
    path = Path(path)
    if not path.is_file():
        raise DataValidationError(f"{path}: file not found")
    try:
        raw = pd.read_csv(path, sep=delimiter, dtype=str, keep_default_na=False, na_values=[""])
    except (pd.errors.ParserError, UnicodeDecodeError, pd.errors.EmptyDataError) as exc:
        raise DataValidationError(f"{path}: cannot parse as CSV ({exc})") from None
    raw.columns = [str(c).strip() for c in raw.columns]
    sources = [s["column"] for s in spec.values() if "column" in s]
    sources += list(spec.get("diag", {}).values())
    missing = [s for s in dict.fromkeys(sources) if s not in raw.columns]
    if missing:
        raise ConfigError(
            f"{path}: the column map names CSV column{'s' if len(missing) > 1 else ''} "
            f"{', '.join(map(repr, missing))}, which the file lacks (header: "
            f"{', '.join(map(repr, raw.columns))})"
        )
    data: dict[str, Any] = {}
    for name in _CONTRACT:
        if name in spec and name != "diag":
            data[name] = _convert(name, spec[name], raw, path)
    if "anchor_z_m" not in data:
        data["anchor_z_m"] = np.full(len(raw), np.nan)
    if "diag" in spec:
        cols = {k: _numeric(raw[src], path, src) for k, src in spec["diag"].items()}
        data["diag"] = [
            {k: float(v[i]) for k, v in cols.items() if not np.isnan(v[i])} for i in range(len(raw))
        ]
    frame = pd.DataFrame(data, index=pd.RangeIndex(len(raw)))
    validated_table(frame, source=str(path))
    return ImportResult(frame=frame, counts={"rows": len(frame), "skipped": {}})
