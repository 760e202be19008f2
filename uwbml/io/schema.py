"""The data contract: one row per ranging measurement, as an Arrow schema.

Every producer (simulator, importers) writes and every consumer reads tables
with the columns below (DESIGN.md, "The data contract").  Units are SI unless
the column name says otherwise.

* :data:`REQUIRED_COLUMNS` must be present; they hold no nulls, except
  ``anchor_z_m`` (null for 2-D data) and, in a range-only dataset, the
  :data:`RANGE_ONLY_NULLABLE` columns (below).
* :data:`OPTIONAL_COLUMNS` may be absent; null where unknown, never invented.
* Columns prefixed ``truth_`` (simulator-only truth), ``pred_`` and ``label_``
  (pipeline outputs), ``uncalibrated_`` (the value a calibration replaced) and
  ``calibration_`` (its per-row status) may hold any type.  Any other column is an error, so a typo
  (``measured_dist_m``) is caught instead of silently carried along.

:func:`to_arrow_table` converts a pandas DataFrame to the contract types in a
stable column order; :func:`validate_table` checks a table or DataFrame and
raises :class:`~uwbml.errors.SchemaError` (columns, types) or
:class:`~uwbml.errors.DataValidationError` (values) with a message naming the
source, the column and the first bad row (0-based position).  The checks are
vectorised (Arrow compute and numpy over list offsets): a loop over unique
device ids, never over rows.

Range-only datasets
-------------------
Public LOS/NLOS sets (eWINE, IDLab, cliansang) publish ranges with a label or a
true distance but no positions and no timestamps.  The rule that makes them valid
(DESIGN.md, "Range-only datasets"; ``docs/datasets.md``):

* the kind is decided per ``dataset`` value: a dataset is **range-only** when none
  of its rows has an ``anchor_x_m`` or ``anchor_y_m`` value
  (:func:`uwbml.io.kinds.range_only_datasets`), and **positioned** otherwise;
* in a range-only dataset ``anchor_x_m``, ``anchor_y_m`` and ``time_s`` are null
  (:data:`RANGE_ONLY_NULLABLE`; ``time_s`` may also be known), and so is every other
  position column (``anchor_z_m``, ``tag_x_m``, ``tag_y_m``, ``tag_z_m``): positions
  of one node without the other's are no geometry;
* in a positioned dataset every row needs ``anchor_x_m``, ``anchor_y_m`` and
  ``time_s``, as before: a missing one is an error naming the row;
* ``anchor_id`` stays required.  An importer that does not know the anchor writes
  :data:`UNKNOWN_ANCHOR_ID`; it names no particular node and is never a position.

Magnitude-only CIRs
-------------------
Some datasets publish ``|h|`` of a complex-baseband chip (eWINE stores the DW1000
accumulator magnitude).  Such a row keeps ``cir_im`` null and ``cir_re`` holds the
magnitude: every sample is ``>= 0``.  A row of a complex device with ``cir_re`` but
no ``cir_im`` whose samples are not all ``>= 0`` is rejected (a forgotten imaginary
part).  :func:`uwbml.io.kinds.magnitude_cir_rows` tells consumers which rows hold
magnitudes.

In pandas, ``NaN`` is the missing-value marker, so a NaN in a nullable float
column (``true_distance_m``, ``tag_x_m``, ``rx_power_dbm`` ...) becomes an Arrow
null ("unknown"); a NaN in a required column is a missing value and is
rejected.  An Arrow table can also hold a genuine NaN, which is rejected in
every float column: unknown values are null, never NaN.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Iterable, Mapping
from types import MappingProxyType
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from ..devices import get_device, list_devices
from ..errors import DataValidationError, InvalidTypeError, SchemaError, UnknownDeviceError
from .kinds import dataset_kinds, row_min

__all__ = [
    "CONTRACT_VERSION",
    "REQUIRED_COLUMNS",
    "OPTIONAL_COLUMNS",
    "NULLABLE_REQUIRED",
    "RANGE_ONLY_NULLABLE",
    "POSITION_COLUMNS",
    "UNKNOWN_ANCHOR_ID",
    "EXTRA_PREFIXES",
    "CONDITIONS",
    "SCHEMA",
    "is_extra_column",
    "check_columns",
    "to_arrow_table",
    "validate_table",
    "validated_table",
]

#: version of the contract written into parquet metadata and shard manifests
CONTRACT_VERSION = 1

CIR_TYPE = pa.list_(pa.float32())
DIAG_TYPE = pa.map_(pa.string(), pa.float64())

#: required columns and their Arrow types, in the contract's column order
REQUIRED_COLUMNS: Mapping[str, pa.DataType] = MappingProxyType(
    {
        "dataset": pa.string(),
        "session": pa.string(),
        "epoch": pa.int64(),
        "time_s": pa.float64(),
        "device": pa.string(),
        "anchor_id": pa.string(),
        "anchor_x_m": pa.float64(),
        "anchor_y_m": pa.float64(),
        "anchor_z_m": pa.float64(),
        "measured_distance_m": pa.float64(),
    }
)

#: required columns that may hold nulls (2-D data has no anchor height)
NULLABLE_REQUIRED: frozenset[str] = frozenset({"anchor_z_m"})

#: required columns that are null in a range-only dataset (module docstring)
RANGE_ONLY_NULLABLE: frozenset[str] = frozenset({"time_s", "anchor_x_m", "anchor_y_m"})

#: every node-position column; all null in a range-only dataset
POSITION_COLUMNS: tuple[str, ...] = (
    "anchor_x_m",
    "anchor_y_m",
    "anchor_z_m",
    "tag_x_m",
    "tag_y_m",
    "tag_z_m",
)

#: ``anchor_id`` written by importers whose source does not say which anchor ranged
UNKNOWN_ANCHOR_ID = "unknown"

#: optional columns and their Arrow types, in the contract's column order
OPTIONAL_COLUMNS: Mapping[str, pa.DataType] = MappingProxyType(
    {
        "tag_id": pa.string(),
        "tag_x_m": pa.float64(),
        "tag_y_m": pa.float64(),
        "tag_z_m": pa.float64(),
        "true_distance_m": pa.float64(),
        "los": pa.bool_(),
        "condition": pa.string(),
        "rx_power_dbm": pa.float32(),
        "fp_power_dbm": pa.float32(),
        "noise_std": pa.float32(),
        "cir_re": CIR_TYPE,
        "cir_im": CIR_TYPE,
        "cir_period_ns": pa.float32(),
        "fp_index": pa.float32(),
        "diag": DIAG_TYPE,
    }
)

#: prefixes of free-form columns (any Arrow type): simulator truth, predictions, labels, and
#: what ``uwbml calibrate apply`` writes (the replaced values and a per-row status)
EXTRA_PREFIXES: tuple[str, ...] = ("truth_", "pred_", "label_", "uncalibrated_", "calibration_")

#: Vocabulary of the ``condition`` column.  ``los``: line of sight; ``nlos``:
#: non-line-of-sight of unspecified cause (what most measured datasets label);
#: a material name: the direct path crosses that obstacle; ``human``: a body
#: blocks it; ``ndp``: no direct path (the first detected path is a
#: reflection); ``multipath``: a dataset's multipath class (cliansang: strong
#: reflections bias the range; whether the direct path is present is not said).  The list is a vocabulary for producers, not enforced by
#: :func:`validate_table`, so a new obstacle class is one more entry here
#: (append only; never rename an entry, stored files use these strings).
CONDITIONS: tuple[str, ...] = (
    "los",
    "nlos",
    "drywall",
    "concrete",
    "brick",
    "wood",
    "glass",
    "metal",
    "human",
    "furniture",
    "ndp",
    "multipath",
)

_CONTRACT: Mapping[str, pa.DataType] = MappingProxyType({**REQUIRED_COLUMNS, **OPTIONAL_COLUMNS})


def _field(name: str, type_: pa.DataType) -> pa.Field:
    nullable = (
        name not in REQUIRED_COLUMNS or name in NULLABLE_REQUIRED or name in RANGE_ONLY_NULLABLE
    )
    return pa.field(name, type_, nullable=nullable)


#: the schema of a table holding every contract column (no extra columns)
SCHEMA: pa.Schema = pa.schema([_field(n, t) for n, t in _CONTRACT.items()])

_DISTANCE_COLUMNS = ("measured_distance_m", "true_distance_m")
_FLOAT_COLUMNS = tuple(n for n, t in _CONTRACT.items() if pa.types.is_floating(t))
_CIR_COLUMNS = ("cir_re", "cir_im")
_ARROW_ERRORS = (
    pa.ArrowInvalid,
    pa.ArrowTypeError,
    pa.ArrowNotImplementedError,
    TypeError,
    ValueError,
    OverflowError,
)
_SAMPLE_BLOCK = 1 << 23  # CIR samples checked per numpy block (bounds temporary memory)


# ---- helpers ----------------------------------------------------------------
def is_extra_column(name: object) -> bool:
    """True for a free-form ``truth_*`` / ``pred_*`` / ``label_*`` column name."""
    return isinstance(name, str) and any(
        name.startswith(p) and len(name) > len(p) for p in EXTRA_PREFIXES
    )


def _where(source: str, column: str, row: int | None = None) -> str:
    return f"{source}: column {column!r}" + ("" if row is None else f", row {row}")


def _count(n_bad: int, what: str = "rows") -> str:
    return f" ({n_bad} bad {what} in total; the first is shown)" if n_bad > 1 else ""


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _first_true(mask: np.ndarray) -> int:
    """Index of the first True in a boolean array, or -1."""
    if not mask.any():
        return -1
    return int(np.argmax(mask))


def _to_bool_numpy(mask: pa.Array | pa.ChunkedArray) -> np.ndarray:
    return pc.fill_null(mask, False).to_numpy(zero_copy_only=False).astype(bool, copy=False)


def _first_failing_row(n_rows: int, convert: Callable[[int], object]) -> int:
    """First row whose inclusion makes ``convert(prefix_length)`` fail.

    Only called once a whole-column conversion has failed: a bisection over
    prefix lengths, O(n log n) in C instead of a Python loop over rows.
    """
    lo, hi = 0, n_rows  # a prefix of length lo converts, one of length hi does not
    while hi - lo > 1:
        mid = (lo + hi) // 2
        try:
            convert(mid)
        except _ARROW_ERRORS:
            hi = mid
        else:
            lo = mid
    return hi - 1


def _hint(target: pa.DataType, column: str) -> str:
    if pa.types.is_integer(target) or pa.types.is_floating(target):
        return f"convert it first, e.g. df[{column!r}] = pd.to_numeric(df[{column!r}])"
    if pa.types.is_string(target):
        return f"convert it first, e.g. df[{column!r}] = df[{column!r}].astype(str)"
    if pa.types.is_boolean(target):
        return "use True / False, or None where unknown"
    if pa.types.is_map(target):
        return "store one dict {vendor_name: float} per row, or None"
    if pa.types.is_list(target):
        return "store one 1-D float array per row, or None"
    return "convert it to the contract type"


def _compatible(src: pa.DataType, dst: pa.DataType) -> bool:
    """Whether ``src`` values may be cast to the contract type ``dst`` at all."""
    if src == dst or pa.types.is_null(src):
        return True
    if pa.types.is_dictionary(src):
        return _compatible(src.value_type, dst)
    if pa.types.is_string(dst):
        return pa.types.is_string(src) or pa.types.is_large_string(src)
    if pa.types.is_integer(dst) or pa.types.is_floating(dst):
        return pa.types.is_integer(src) or pa.types.is_floating(src)
    if pa.types.is_boolean(dst):
        return pa.types.is_boolean(src)
    if pa.types.is_list(dst):
        is_list = (
            pa.types.is_list(src) or pa.types.is_large_list(src) or pa.types.is_fixed_size_list(src)
        )
        return is_list and _compatible(src.value_type, dst.value_type)
    if pa.types.is_map(dst):
        return (
            pa.types.is_map(src)
            and _compatible(src.key_type, dst.key_type)
            and _compatible(src.item_type, dst.item_type)
        )
    return False


# ---- column names -------------------------------------------------------------
def check_columns(names: Iterable[object], *, source: str, require_all: bool = True) -> None:
    """Check column names against the contract.

    Parameters
    ----------
    names : iterable of str
        Column names of a table, DataFrame or parquet schema.
    source : str
        What the names come from (a file path), quoted in error messages.
    require_all : bool, default True
        Whether every required column must be present (False for a column
        selection).

    Raises
    ------
    SchemaError
        For a duplicated column, a missing required column, or a column that
        is neither in the contract nor prefixed ``truth_`` / ``pred_`` /
        ``label_``.
    """
    names = list(names)
    seen: set[object] = set()
    for name in names:
        if name in seen:
            raise SchemaError(
                f"{source}: column {name!r} appears more than once; column names must be unique"
            )
        seen.add(name)
    if require_all:
        missing = [n for n in REQUIRED_COLUMNS if n not in seen]
        if missing:
            raise SchemaError(
                f"{source}: missing required column{'s' if len(missing) > 1 else ''} "
                f"{', '.join(map(repr, missing))}; every table needs {', '.join(REQUIRED_COLUMNS)}"
            )
    for name in names:
        if name in _CONTRACT or is_extra_column(name):
            continue
        close = difflib.get_close_matches(str(name), list(_CONTRACT), n=1)
        guess = f"did you mean {close[0]!r}? " if close else ""
        raise SchemaError(
            f"{source}: column {name!r} is not in the data contract; {guess}"
            f"free-form columns must start with one of the allowed prefixes "
            f"{', '.join(map(repr, EXTRA_PREFIXES))} (truth_: simulator truth, pred_: predictions, "
            "label_: labels, uncalibrated_ / calibration_: calibration outputs); rename or drop it"
        )


# ---- conversion to contract types ----------------------------------------------
def _cast(arr: pa.Array | pa.ChunkedArray, name: str, target: pa.DataType, source: str):
    """Cast one Arrow column to its contract type, naming the first bad row."""
    if arr.type == target:
        return arr
    if arr.null_count == len(arr):
        return pa.nulls(len(arr), target)
    if not _compatible(arr.type, target):
        row = int(pc.index(pc.is_valid(arr), True).as_py())
        raise SchemaError(
            f"{_where(source, name, row)}: the column has type {arr.type} but the contract needs "
            f"{target}; {_hint(target, name)}"
        )
    try:
        return pc.cast(arr, target, safe=True)
    except _ARROW_ERRORS as exc:
        row = _first_failing_row(len(arr), lambda k: pc.cast(arr.slice(0, k), target, safe=True))
        raise SchemaError(
            f"{_where(source, name, row)}: value {_short(arr[row].as_py())} cannot be cast from "
            f"{arr.type} to {target} ({exc}); {_hint(target, name)}"
        ) from None


def _cir_fast_path(values: np.ndarray) -> pa.Array | None:
    """list<float32> from an object array of 1-D numeric ndarrays (or None), or None.

    One concatenation instead of a per-row conversion: about 7x faster than
    ``pa.array`` on float64 rows.
    """
    missing = pd.isna(values)
    present = values[~missing]
    if not all(
        isinstance(v, np.ndarray) and v.ndim == 1 and v.dtype.kind in "fiu" for v in present
    ):
        return None
    lengths = np.zeros(len(values), dtype=np.int64)
    lengths[~missing] = np.fromiter(
        (v.shape[0] for v in present), dtype=np.int64, count=len(present)
    )
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    if offsets[-1] > np.iinfo(np.int32).max:
        return None  # let pyarrow report it; shards this large are an error anyway
    flat = (
        np.concatenate(present, dtype=np.float32, casting="same_kind")
        if len(present)
        else np.empty(0, dtype=np.float32)
    )
    return pa.ListArray.from_arrays(
        pa.array(offsets.astype(np.int32)), pa.array(flat), mask=pa.array(missing)
    )


def _series_to_arrow(series: pd.Series, name: str, source: str) -> pa.Array:
    """Convert one DataFrame column to Arrow with its contract type."""
    target = _CONTRACT.get(name)
    n = len(series)
    if target is None:  # truth_/pred_/label_: any type pyarrow can infer
        try:
            return pa.array(series, from_pandas=True)
        except _ARROW_ERRORS as exc:
            row = _first_failing_row(n, lambda k: pa.array(series.iloc[:k], from_pandas=True))
            raise SchemaError(
                f"{_where(source, name, row)}: cannot convert value {_short(series.iloc[row])} to Arrow "
                f"({exc}); use one scalar or array type per column"
            ) from None
    if pd.api.types.is_object_dtype(series.dtype):
        if pa.types.is_list(target):
            fast = _cir_fast_path(series.to_numpy(dtype=object))
            if fast is not None:
                return fast
        # pyarrow truncates 1.5 to 1 when asked for an int directly: go through float64
        via = pa.float64() if pa.types.is_integer(target) else target
        try:
            arr = pa.array(series, type=via, from_pandas=True)
        except _ARROW_ERRORS as exc:
            row = _first_failing_row(
                n, lambda k: pa.array(series.iloc[:k], type=via, from_pandas=True)
            )
            value = series.iloc[row]
            raise SchemaError(
                f"{_where(source, name, row)}: value {_short(value)} ({type(value).__name__}) cannot be "
                f"stored as {target} ({exc}); {_hint(target, name)}"
            ) from None
    else:
        try:
            arr = pa.array(series, from_pandas=True)
        except _ARROW_ERRORS as exc:
            raise SchemaError(
                f"{_where(source, name, 0)}: pandas dtype {series.dtype} cannot be converted to Arrow "
                f"({exc}); {_hint(target, name)}"
            ) from None
    return _cast(arr, name, target, source)


def _ordered_names(names: Iterable[str]) -> list[str]:
    """Stable order: required, then optional (contract order), then extras sorted."""
    present = set(names)
    head = [n for n in _CONTRACT if n in present]
    return head + sorted(n for n in present if n not in _CONTRACT)


def _assemble(columns: Mapping[str, pa.Array | pa.ChunkedArray]) -> pa.Table:
    order = _ordered_names(columns)
    fields = [
        _field(n, _CONTRACT[n]) if n in _CONTRACT else pa.field(n, columns[n].type) for n in order
    ]
    return pa.Table.from_arrays([columns[n] for n in order], schema=pa.schema(fields))


def _conform(data: pd.DataFrame | pa.Table, source: str, require_all: bool) -> pa.Table:
    if isinstance(data, pd.DataFrame):
        check_columns(data.columns, source=source, require_all=require_all)
        columns = {n: _series_to_arrow(data[n], n, source) for n in data.columns}
    elif isinstance(data, pa.Table):
        check_columns(data.column_names, source=source, require_all=require_all)
        columns = {
            n: (_cast(data[n], n, _CONTRACT[n], source) if n in _CONTRACT else data[n])
            for n in data.column_names
        }
    else:
        raise InvalidTypeError(
            f"expected a pandas DataFrame or a pyarrow Table, got {type(data).__name__}"
        )
    return _assemble(columns)


def to_arrow_table(data: pd.DataFrame | pa.Table, *, source: str = "<DataFrame>") -> pa.Table:
    """Convert a DataFrame (or Arrow table) to the contract's Arrow types.

    Float64 power / noise / CIR-period / first-path columns become float32, CIR
    columns (one 1-D array or list per row, or None) become ``list<float32>``,
    ``diag`` (one dict per row, or None) becomes ``map<string, float64>``.
    Columns are ordered: required, then the optional ones present (both in
    contract order), then ``truth_`` / ``pred_`` / ``label_`` columns sorted by
    name.  The pandas index is dropped.  Values are not range-checked: use
    :func:`validate_table` or :func:`validated_table`.

    Parameters
    ----------
    data : pandas.DataFrame or pyarrow.Table
        One row per ranging measurement.
    source : str, default "<DataFrame>"
        Name of the data in error messages (e.g. a file path).

    Returns
    -------
    pyarrow.Table

    Raises
    ------
    SchemaError
        Missing required / unknown / duplicated column, or a value that cannot
        be stored in its column's type (the message names the first such row).
    """
    return _conform(data, source, require_all=True)


# ---- value checks ----------------------------------------------------------------
def _check_required_nulls(table: pa.Table, source: str) -> None:
    kinds = None
    for name in REQUIRED_COLUMNS:
        if name in NULLABLE_REQUIRED or name not in table.column_names:
            continue
        col = table[name]
        if not col.null_count:
            continue
        if name not in RANGE_ONLY_NULLABLE:
            row = int(pc.index(pc.is_null(col), True).as_py())
            raise DataValidationError(
                f"{_where(source, name, row)}: missing value (null, or NaN in pandas); {name!r} is "
                f"required in every row{_count(col.null_count)}"
            )
        kinds = kinds or dataset_kinds(table)
        if kinds is None:
            continue  # a column selection without anchor positions: the kind is unknown
        range_only, datasets, codes = kinds
        mask = _to_bool_numpy(pc.is_null(col)) & ~range_only
        row = _first_true(mask)
        if row >= 0:
            raise DataValidationError(
                f"{_where(source, name, row)}: missing value (null, or NaN in pandas); {name!r} is "
                f"required in every row of a positioned dataset (dataset {datasets[codes[row]]!r} "
                "has anchor positions in other rows; a range-only dataset has anchor_x_m and "
                f"anchor_y_m null in every row){_count(int(mask.sum()))}"
            )


def _check_range_only(table: pa.Table, source: str) -> None:
    """No position at all in the rows of a range-only dataset."""
    kinds = dataset_kinds(table)
    if kinds is None or not kinds[0].any():
        return
    range_only, datasets, codes = kinds
    for name in POSITION_COLUMNS:
        if name not in table.column_names:
            continue
        mask = _to_bool_numpy(pc.is_valid(table[name])) & range_only
        _raise_rows(
            mask,
            source,
            name,
            lambda r, name=name: (
                f"dataset {datasets[codes[r]]!r} is range-only (no anchor_x_m / anchor_y_m in any "
                f"row), so {name} must be null; store the anchor position in every row of the "
                "dataset, or no position at all"
            ),
        )


def _check_floats(table: pa.Table, source: str) -> None:
    for name in _FLOAT_COLUMNS:
        if name not in table.column_names:
            continue
        col = table[name]
        bad = pc.invert(pc.is_finite(col))
        if name in _DISTANCE_COLUMNS:
            bad = pc.or_kleene(bad, pc.less(col, 0))
        mask = _to_bool_numpy(bad)
        row = _first_true(mask)
        if row < 0:
            continue
        value = col[row].as_py()
        if name in _DISTANCE_COLUMNS:
            problem = f"distance {value!r} m is {'negative' if value < 0 else 'not finite'}"
            rule = "distances must be finite and >= 0 m (null where unknown)"
        else:
            problem, rule = f"value {value!r} is not finite", "use null where the value is unknown"
        raise DataValidationError(
            f"{_where(source, name, row)}: {problem}; {rule}{_count(int(mask.sum()))}"
        )


def _list_lengths(col: pa.ChunkedArray) -> np.ndarray:
    """Per-row list length, -1 for a null list."""
    return (
        pc.fill_null(pc.list_value_length(col), -1).to_numpy(zero_copy_only=False).astype(np.int64)
    )


def _check_samples(col: pa.ChunkedArray, name: str, source: str) -> None:
    """Every CIR sample finite and non-null, vectorised over list offsets."""
    row0 = 0
    for chunk in col.chunks:
        flat = chunk.flatten()  # respects slicing; values under null lists are skipped
        if flat.null_count:
            bad_flat = int(pc.index(pc.is_null(flat), True).as_py())
        else:
            values = flat.to_numpy(zero_copy_only=True)
            bad_flat = -1
            for start in range(0, len(values), _SAMPLE_BLOCK):
                i = _first_true(~np.isfinite(values[start : start + _SAMPLE_BLOCK]))
                if i >= 0:
                    bad_flat = start + i
                    break
        if bad_flat >= 0:
            lengths = pc.fill_null(pc.list_value_length(chunk), 0).to_numpy(zero_copy_only=False)
            ends = np.cumsum(lengths)
            r = int(np.searchsorted(ends, bad_flat, side="right"))
            tap = int(bad_flat - (ends[r] - lengths[r]))
            raise DataValidationError(
                f"{_where(source, name, row0 + r)}: CIR sample {tap} is {flat[bad_flat].as_py()!r}; "
                "CIR samples must be finite numbers (NaN, inf and null are not allowed)"
            )
        row0 += len(chunk)


def _device_codes(table: pa.Table, source: str) -> tuple[np.ndarray, list]:
    """Per-row index into the list of device profiles; unknown ids raise."""
    encoded = table["device"].combine_chunks().dictionary_encode()
    codes = encoded.indices.to_numpy(zero_copy_only=False).astype(np.int64)
    ids = encoded.dictionary.to_pylist()
    profiles, unknown = [], []
    for k, device_id in enumerate(ids):
        try:
            profiles.append(get_device(device_id))
        except UnknownDeviceError:
            profiles.append(None)
            unknown.append(k)
    if unknown:
        mask = np.isin(codes, unknown)
        row = _first_true(mask)
        raise DataValidationError(
            f"{_where(source, 'device', row)}: unknown device id {ids[codes[row]]!r}; known devices: "
            f"{', '.join(list_devices())}. Add configs/devices/<id>.yaml to define a new "
            f"one{_count(int(mask.sum()))}"
        )
    return codes, profiles


def _raise_rows(mask: np.ndarray, source: str, column: str, explain: Callable[[int], str]) -> None:
    row = _first_true(mask)
    if row >= 0:
        raise DataValidationError(
            f"{_where(source, column, row)}: {explain(row)}{_count(int(mask.sum()))}"
        )


def _check_cir(table: pa.Table, codes: np.ndarray, profiles: list, source: str) -> None:
    names = table.column_names
    n = table.num_rows
    for name in _CIR_COLUMNS:
        if name in names:
            _check_samples(table[name], name, source)
    len_re = _list_lengths(table["cir_re"]) if "cir_re" in names else np.full(n, -1)
    len_im = _list_lengths(table["cir_im"]) if "cir_im" in names else np.full(n, -1)
    ids = np.array([p.id for p in profiles], dtype=object)
    is_complex = np.array([p.cir_complex for p in profiles], dtype=bool)[codes]

    _raise_rows(
        ~is_complex & (len_im >= 0),
        source,
        "cir_im",
        lambda r: (
            f"device {ids[codes[r]]!r} reports a real-valued CIR (cir_complex false), so cir_im must be null"
        ),
    )
    absent = "" if "cir_im" in names else " (the column is absent)"
    no_im = is_complex & (len_re >= 0) & (len_im < 0)
    if no_im.any():  # allowed for a magnitude-only CIR: every sample >= 0 (module docstring)
        rows = np.flatnonzero(no_im)
        low, where_low = row_min(table["cir_re"], rows)
        bad = np.zeros(n, dtype=bool)
        bad[rows[low < 0]] = True
        first = dict(zip(rows.tolist(), where_low.tolist(), strict=True))
        _raise_rows(
            bad,
            source,
            "cir_im",
            lambda r: (
                f"missing{absent}; device {ids[codes[r]]!r} reports a complex CIR, so a row with "
                "cir_re needs cir_im (the imaginary part); a magnitude-only CIR |h| (cir_im null) "
                f"has no negative sample, but cir_re sample {first[r]} is negative"
            ),
        )
    _raise_rows(
        (len_im >= 0) & (len_re < 0),
        source,
        "cir_re",
        lambda r: "null while cir_im is set; store the real part in cir_re",
    )
    _raise_rows(
        (len_re >= 0) & (len_im >= 0) & (len_re != len_im),
        source,
        "cir_im",
        lambda r: (
            f"length {len_im[r]} differs from the cir_re length {len_re[r]}; both parts must have one value per tap"
        ),
    )
    bad_taps = np.zeros(n, dtype=bool)
    for k, profile in enumerate(profiles):
        rows = (codes == k) & (len_re >= 0)
        bad_taps |= rows & ~np.isin(len_re, profile.cir_taps_allowed)
    _raise_rows(
        bad_taps,
        source,
        "cir_re",
        lambda r: (
            f"CIR length {len_re[r]} is not a buffer length of device {ids[codes[r]]!r} "
            f"(cir_taps_allowed: {', '.join(map(str, profiles[codes[r]].cir_taps_allowed))})"
        ),
    )
    if "cir_period_ns" not in names:
        return
    col = table["cir_period_ns"]
    period = col.to_numpy(zero_copy_only=False).astype(np.float64)
    valid = _to_bool_numpy(pc.is_valid(col))
    bad_period = np.zeros(n, dtype=bool)
    for k, profile in enumerate(profiles):
        rows = (codes == k) & valid
        # check_cir_period takes a scalar: call it once per distinct value, not per row
        wrong = [v for v in np.unique(period[rows]) if not profile.check_cir_period(float(v))]
        if wrong:
            bad_period |= rows & np.isin(period, wrong)
    _raise_rows(
        bad_period,
        source,
        "cir_period_ns",
        lambda r: (
            f"CIR period {period[r]:.6g} ns does not match device {ids[codes[r]]!r} "
            f"(profile cir_period_ns {profiles[codes[r]].cir_period_ns:.10g} ns)"
        ),
    )


def _check_values(table: pa.Table, source: str) -> None:
    _check_required_nulls(table, source)
    _check_range_only(table, source)
    _check_floats(table, source)
    if "device" not in table.column_names:
        return  # a column selection without the device: nothing device-specific to check
    codes, profiles = _device_codes(table, source)
    _check_cir(table, codes, profiles, source)


def validated_table(
    data: pd.DataFrame | pa.Table, *, source: str, require_all: bool = True
) -> pa.Table:
    """Convert to the contract types (:func:`to_arrow_table`) and check every value.

    Parameters
    ----------
    data : pandas.DataFrame or pyarrow.Table
        One row per ranging measurement.
    source : str
        Name of the data in error messages (the file path when reading).
    require_all : bool, default True
        False for a column selection: required columns may be absent, and the
        checks that need an absent column are skipped.

    Returns
    -------
    pyarrow.Table
        The table in contract types and column order.

    Raises
    ------
    SchemaError
        Column names or types break the contract.
    DataValidationError
        A value is out of range: null in a required column (for ``time_s``,
        ``anchor_x_m``, ``anchor_y_m``: in a positioned dataset), a position in a
        range-only dataset, negative or non-finite distance, non-finite float,
        NaN/inf CIR sample, unknown device id, CIR length not allowed by the
        device profile, CIR period that disagrees with the profile, cir_im
        present for a real-valued device or missing for a complex one (unless
        cir_re is a magnitude: every sample >= 0), cir_re / cir_im length mismatch.
    """
    table = _conform(data, source, require_all=require_all)
    _check_values(table, source)
    return table


def validate_table(data: pd.DataFrame | pa.Table, *, source: str) -> None:
    """Check a table or DataFrame against the data contract.

    Parameters
    ----------
    data : pandas.DataFrame or pyarrow.Table
        One row per ranging measurement.
    source : str
        Name of the data in error messages (a file path, ``"simulator"``).

    Raises
    ------
    SchemaError, DataValidationError
        As :func:`validated_table`; the message names ``source``, the column
        and the first bad row (0-based position), e.g. ``run.parquet: column
        'measured_distance_m', row 3: distance -0.5 m is negative; ...``.

    Examples
    --------
    >>> import pandas as pd
    >>> from uwbml.io import validate_table
    >>> df = pd.DataFrame({"dataset": ["sim"], "session": ["s0"], "epoch": [0],
    ...     "time_s": [0.0], "device": ["dw1000"], "anchor_id": ["a0"],
    ...     "anchor_x_m": [0.0], "anchor_y_m": [0.0], "anchor_z_m": [None],
    ...     "measured_distance_m": [-0.5]})
    >>> validate_table(df, source="demo")
    Traceback (most recent call last):
    ...
    uwbml.errors.DataValidationError: demo: column 'measured_distance_m', row 0: distance -0.5 m is negative; distances must be finite and >= 0 m (null where unknown)
    """
    validated_table(data, source=source)
