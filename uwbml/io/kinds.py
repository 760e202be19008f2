"""What kind of data a contract table holds: range-only datasets, magnitude-only CIRs.

The rules are part of the data contract (:mod:`uwbml.io.schema`, "Range-only
datasets" and "Magnitude-only CIRs"; ``docs/datasets.md``); this module holds the
helpers that tell consumers which rows they apply to, and that the validation uses.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from ..devices import get_device
from ..errors import InvalidTypeError, SchemaError, UnknownDeviceError

__all__ = ["dataset_kinds", "magnitude_cir_rows", "range_only_datasets", "row_min"]


def _valid(col: pa.ChunkedArray | pa.Array) -> np.ndarray:
    return pc.fill_null(pc.is_valid(col), False).to_numpy(zero_copy_only=False).astype(bool)


def dataset_kinds(table: pa.Table) -> tuple[np.ndarray, list, np.ndarray] | None:
    """Which rows belong to a range-only dataset.

    Parameters
    ----------
    table : pyarrow.Table
        Contract columns, at least ``anchor_x_m`` or ``anchor_y_m``; without a
        ``dataset`` column all rows count as one dataset.

    Returns
    -------
    (range_only, datasets, codes) or None
        ``range_only``: ndarray of bool, shape (n_rows,), True for the rows of a
        dataset none of whose rows has an anchor x or y; ``datasets``: the distinct
        dataset names; ``codes``: ndarray of int64, each row's index into
        ``datasets`` (-1 for a null dataset).  None when the table cannot tell (no
        anchor position column at all).
    """
    names = table.column_names
    if "anchor_x_m" not in names and "anchor_y_m" not in names:
        return None
    n = table.num_rows
    has_xy = np.zeros(n, dtype=bool)
    for name in ("anchor_x_m", "anchor_y_m"):
        if name in names:
            has_xy |= _valid(table[name])
    if "dataset" in names:
        encoded = table["dataset"].combine_chunks().dictionary_encode()
        codes = pc.fill_null(encoded.indices, -1).to_numpy(zero_copy_only=False).astype(np.int64)
        datasets = encoded.dictionary.to_pylist()
    else:
        codes, datasets = np.zeros(n, dtype=np.int64), [None]
    positioned = np.zeros(len(datasets) + 1, dtype=bool)  # last slot: rows with a null dataset
    positioned[codes[has_xy]] = True
    return ~positioned[codes], datasets, codes


def range_only_datasets(data: pd.DataFrame | pa.Table) -> frozenset[str]:
    """The ``dataset`` values whose rows have no anchor position at all (range-only).

    Parameters
    ----------
    data : pandas.DataFrame or pyarrow.Table
        Data-contract rows with ``dataset``, ``anchor_x_m`` and ``anchor_y_m``.

    Returns
    -------
    frozenset of str
        Range-only datasets (:mod:`uwbml.io.schema`, "Range-only datasets"); the others
        in ``data`` are positioned.

    Examples
    --------
    >>> import pandas as pd
    >>> df = pd.DataFrame({"dataset": ["a", "a", "b"], "anchor_x_m": [None, None, 1.0],
    ...                    "anchor_y_m": [None, None, 2.0]})
    >>> sorted(range_only_datasets(df))
    ['a']
    """
    names = data.column_names if isinstance(data, pa.Table) else list(data.columns)
    cols = [c for c in ("dataset", "anchor_x_m", "anchor_y_m") if c in names]
    if isinstance(data, pd.DataFrame):
        table = pa.Table.from_pandas(data[cols], preserve_index=False)
    elif isinstance(data, pa.Table):
        table = data.select(cols)
    else:
        raise InvalidTypeError(
            f"expected a pandas DataFrame or a pyarrow Table, got {type(data).__name__}"
        )
    kinds = dataset_kinds(table)
    if kinds is None or "dataset" not in cols:
        raise SchemaError(
            "range_only_datasets needs the columns 'dataset', 'anchor_x_m' and 'anchor_y_m'"
        )
    range_only, datasets, codes = kinds
    return frozenset(datasets[c] for c in np.unique(codes[range_only & (codes >= 0)]))


def row_min(col: pa.ChunkedArray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest sample of each listed CIR row and its tap (inf / -1 for an empty row)."""
    sub = col.take(pa.array(rows)).combine_chunks()
    values = sub.flatten().to_numpy(zero_copy_only=False).astype(np.float64)
    lengths = pc.fill_null(pc.list_value_length(sub), 0).to_numpy(zero_copy_only=False)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    low = np.full(len(rows), np.inf)
    tap = np.full(len(rows), -1, dtype=np.int64)
    filled = lengths > 0
    if filled.any():
        low[filled] = np.minimum.reduceat(values, starts[filled])
        for k in np.flatnonzero(low < 0):  # error path only: the first negative tap
            seg = values[starts[k] : starts[k] + lengths[k]]
            tap[k] = int(np.argmax(seg < 0))
    return low, tap


def magnitude_cir_rows(data: pd.DataFrame | pa.Table) -> np.ndarray:
    """Rows whose CIR is a magnitude ``|h|`` of a complex-baseband device.

    A valid table holds such a row when the device reports complex CIRs, ``cir_re`` is
    set and ``cir_im`` is null or absent (the contract then guarantees every sample is
    ``>= 0``; :mod:`uwbml.io.schema`, "Magnitude-only CIRs").

    Parameters
    ----------
    data : pandas.DataFrame or pyarrow.Table
        Data-contract rows (``device``, ``cir_re``, optionally ``cir_im``).

    Returns
    -------
    ndarray of bool, shape (n_rows,)
    """
    n = len(data) if isinstance(data, pd.DataFrame) else data.num_rows
    names = data.column_names if isinstance(data, pa.Table) else list(data.columns)
    if "cir_re" not in names or "device" not in names:
        return np.zeros(n, dtype=bool)

    def valid(name: str) -> np.ndarray:
        if name not in names:
            return np.zeros(n, dtype=bool)
        if isinstance(data, pd.DataFrame):
            return data[name].notna().to_numpy(dtype=bool)
        return _valid(data[name])

    devices = np.asarray(
        data["device"].to_numpy() if isinstance(data, pd.DataFrame) else data["device"].to_pylist(),
        dtype=object,
    )
    complex_ids = set()
    for device_id in pd.unique(devices):
        try:
            if get_device(device_id).cir_complex:
                complex_ids.add(device_id)
        except UnknownDeviceError:
            continue
    is_complex = np.isin(devices, list(complex_ids)) if complex_ids else np.zeros(n, dtype=bool)
    return is_complex & valid("cir_re") & ~valid("cir_im")
