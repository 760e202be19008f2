"""Parquet files and sharded datasets that follow the data contract.

* :func:`write_parquet` / :func:`read_parquet`: one file, validated on write and
  on read.  The same DataFrame gives a byte-identical file (fixed row-group
  size, compression and writer options, no timestamps, no pandas index), for a
  given pyarrow version.
* :class:`ShardWriter` / :func:`iter_shards` / :func:`read_dataset`: a
  directory of ``part-00000.parquet`` ... plus ``manifest.json`` listing each
  shard's file, row count, seed, SHA-256 and the rows its producer skipped
  (with reasons).  Shards are independent, so generation resumes where it
  stopped (:meth:`ShardWriter.has_shard`) and can be spread over processes;
  readers hold one shard in memory at a time (:func:`iter_shards`).

Layout of ``manifest.json`` (keys sorted, no timestamps, so the same run gives
the same manifest)::

    {"format": "uwbml.shards", "format_version": 1, "contract_version": 1,
     "dataset_name": "...", "meta": {...}, "n_shards": 10 or null,
     "n_rows": 12345, "skipped": {"link_lost": 17},
     "shards": [{"index": 0, "file": "part-00000.parquet", "n_rows": 1234,
                 "seed": 7, "sha256": "...", "skipped": {"link_lost": 2}}, ...]}
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import (
    ConfigError,
    DataValidationError,
    InvalidTypeError,
    InvalidValueError,
    SchemaError,
)
from .schema import CONTRACT_VERSION, check_columns, to_arrow_table, validated_table

try:  # POSIX: serialise manifest updates from several processes
    import fcntl
except ImportError:  # pragma: no cover - Windows: one writer process per directory
    fcntl = None

__all__ = [
    "ROW_GROUP_SIZE",
    "MANIFEST_NAME",
    "write_parquet",
    "read_parquet",
    "ShardWriter",
    "BackgroundShardWriter",
    "read_manifest",
    "iter_shards",
    "read_dataset",
    "shard_file_name",
    "sha256_file",
]

#: rows per parquet row group (fixed: part of what makes the bytes reproducible)
ROW_GROUP_SIZE = 8192
#: zstd level (fixed for the same reason)
ZSTD_LEVEL = 3
#: columns written uncompressed and without statistics (sampled float waveforms; see _write_table)
RAW_COLUMNS = frozenset({"cir_re", "cir_im"})
MANIFEST_NAME = "manifest.json"
_FORMAT = "uwbml.shards"
_FORMAT_VERSION = 1
_CIR_DEPENDENCIES = ("device", "cir_re", "cir_im", "cir_period_ns")


# ---- single files ---------------------------------------------------------------
def _atomic_target(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # exists (another user's) or cannot tell: keep its file
    return True


def remove_stale_temps(directory: str | os.PathLike) -> list[str]:
    """Delete the temporary files of writers that died mid-write (SIGKILL, power loss).

    A shard or manifest is written to ``.NAME.tmp-PID`` and renamed into place, so
    readers never see it; a writer killed before the rename leaves that file behind.
    Files whose process is gone are removed (a live writer's are kept: several
    processes may fill one folder).  Returns the names removed.
    """
    removed = []
    for p in Path(directory).glob(".*.tmp-*"):
        pid = p.name.rsplit(".tmp-", 1)[-1]
        if pid.isdigit() and not _pid_alive(int(pid)):
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
                removed.append(p.name)
    return sorted(removed)


def _write_table(table: pa.Table, path: Path) -> None:
    table = table.combine_chunks()  # same content -> same pages, whatever the chunking
    table = table.replace_schema_metadata(
        {b"uwbml.contract_version": str(CONTRACT_VERSION).encode()}
    )
    strings = [f.name for f in table.schema if pa.types.is_string(f.type)]
    # sampled float waveforms (the CIR lists) do not compress (zstd keeps ~95 % of their bytes) and
    # their min / max statistics serve no reader: stored plain, without statistics, they cost the
    # writer a fraction of the time; every other column is zstd-compressed with statistics
    raw = [f.name for f in table.schema if f.name in RAW_COLUMNS]
    codec = {f.name: ("none" if f.name in raw else "zstd") for f in table.schema}
    tmp = _atomic_target(path)
    try:
        pq.write_table(
            table,
            tmp,
            row_group_size=ROW_GROUP_SIZE,
            compression=codec,
            compression_level={n: ZSTD_LEVEL for n, c in codec.items() if c == "zstd"} or None,
            use_dictionary=strings,
            write_statistics=[f.name for f in table.schema if f.name not in raw],
            version="2.6",
            data_page_version="1.0",
            write_page_index=False,
            store_schema=True,
            write_page_checksum=True,  # CRC32 per page: a flipped bit is an error on read, not a value
        )
        os.replace(tmp, path)  # readers never see a half-written file
    finally:
        if tmp.exists():
            tmp.unlink()


def write_parquet(df: pd.DataFrame | pa.Table, path: str | os.PathLike) -> Path:
    """Validate ``df`` against the data contract and write it as parquet.

    The file is written to a temporary name and renamed, so an interrupted
    write never leaves a truncated file.  Writing the same data twice gives
    byte-identical files (same pyarrow version).

    Parameters
    ----------
    df : pandas.DataFrame or pyarrow.Table
        One row per ranging measurement; the pandas index is not stored.
    path : str or path-like
        Destination file; parent directories are created.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    SchemaError, DataValidationError
        ``df`` breaks the contract (see :func:`uwbml.io.validate_table`); the
        message names ``path``, the column and the first bad row.
    """
    path = Path(path)
    table = validated_table(df, source=str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_table(table, path)
    return path


def _open(path: Path) -> pq.ParquetFile:
    try:
        return pq.ParquetFile(path, page_checksum_verification=True)
    except FileNotFoundError:
        raise
    except (pa.ArrowInvalid, OSError) as exc:
        raise SchemaError(f"{path}: not a readable parquet file ({exc})") from exc


#: the Arrow type of the ``diag`` column (diagnostic name -> number)
DIAG_TYPE = pa.map_(pa.string(), pa.float64())

#: ways :func:`read_parquet` returns the ``diag`` column
DIAG_FORMS = ("dicts", "arrow")


def _to_pandas(table: pa.Table, diag: str = "dicts") -> pd.DataFrame:
    # diag comes back as dicts (not lists of pairs), CIRs as float32 ndarrays
    if diag not in DIAG_FORMS:
        raise InvalidValueError(f"diag must be one of {DIAG_FORMS}, got {diag!r}")
    if diag == "arrow" and "diag" in table.column_names:
        at = table.column_names.index("diag")
        df = table.drop_columns(["diag"]).to_pandas(maps_as_pydicts="strict")
        df.insert(at, "diag", pd.Series(pd.arrays.ArrowExtensionArray(table.column("diag")), index=df.index))
        return df
    return table.to_pandas(maps_as_pydicts="strict")


def _release_arrow_memory() -> None:
    """Hand the Arrow pool's freed read buffers back to the OS (about 180 B/row otherwise kept)."""
    pa.default_memory_pool().release_unused()


def diag_arrow(diag: pd.Series) -> pa.MapArray | None:
    """A ``diag`` column read with ``diag="arrow"`` as one Arrow map array; None for a column of dicts.

    Consumers that vectorise over ``diag`` (``diag.*`` covariates, diagnostic features)
    take this path first, so both forms give the same numbers.
    """
    if not isinstance(diag.dtype, pd.ArrowDtype):
        return None
    arr = pa.array(diag.array)
    if isinstance(arr, pa.ChunkedArray):
        arr = arr.combine_chunks()
    if arr.type != DIAG_TYPE:
        arr = arr.cast(DIAG_TYPE)
    # a slice keeps its parent's keys and items: copy it so offsets start at 0 and keys/items are its own
    return pa.concat_arrays([arr]) if arr.offset or (len(arr) and arr.offsets[0].as_py()) else arr


def _read_pages(pf: pq.ParquetFile, source: str, columns: list[str] | None) -> pa.Table:
    try:
        return pf.read(columns=columns, use_pandas_metadata=False)
    except (OSError, pa.ArrowInvalid) as exc:  # a page CRC that does not match, a truncated page
        raise DataValidationError(f"{source}: corrupted parquet data ({exc}); the file changed after it was written") from None


def _read_file_table(path: Path, columns: Sequence[str] | None, validate: bool) -> pa.Table:
    source = str(path)
    pf = _open(path)
    names = pf.schema_arrow.names
    if validate:
        check_columns(names, source=source)  # the whole file follows the contract
    if columns is None:
        table = _read_pages(pf, source, None)
        return validated_table(table, source=source) if validate else table
    columns = list(columns)
    absent = [c for c in columns if c not in names]
    if absent:
        raise SchemaError(
            f"{source}: requested column{'s' if len(absent) > 1 else ''} {', '.join(map(repr, absent))} "
            f"not in the file; it has {', '.join(names)}"
        )
    read = list(columns)
    if validate and any(c in _CIR_DEPENDENCIES for c in columns):
        # CIR checks need the device and the other CIR columns: read them, then drop them
        read += [c for c in _CIR_DEPENDENCIES if c in names and c not in read]
    table = _read_pages(pf, source, read)
    if validate:
        table = validated_table(table, source=source, require_all=False)
    return table.select(columns)


def read_parquet(
    path_or_dir: str | os.PathLike,
    *,
    columns: Sequence[str] | None = None,
    validate: bool = True,
    diag: str = "dicts",
) -> pd.DataFrame:
    """Read a contract parquet file, or a shard directory, into a DataFrame.

    Parameters
    ----------
    path_or_dir : str or path-like
        A ``.parquet`` file, or a directory written by :class:`ShardWriter`
        (read with :func:`read_dataset`).
    columns : sequence of str, optional
        Read only these columns, in this order.  The file's column names are
        still checked against the contract; values are checked for the columns
        read (CIR checks read the device and CIR columns they need).
    validate : bool, default True
        Check the data contract; False reads the file as it is.
    diag : {"dicts", "arrow"}, default "dicts"
        ``diag`` as one dict per row, or kept in Arrow (a ``pandas.ArrowDtype`` map
        column, rows as lists of (key, value) pairs): about 50 instead of about 240
        bytes per row, for large inputs (``uwbml diagnose``); read it with
        :func:`diag_arrow`.

    Returns
    -------
    pandas.DataFrame
        With a fresh ``RangeIndex``; CIRs as float32 ndarrays (None where
        absent), ``diag`` as dicts (or Arrow, above), nulls as NaN / None.

    Raises
    ------
    FileNotFoundError
        ``path_or_dir`` does not exist.
    SchemaError, DataValidationError
        The file breaks the contract; the message starts with the file path.
    """
    path = Path(path_or_dir)
    if path.is_dir():
        return read_dataset(path, columns=columns, validate=validate, diag=diag)
    df = _to_pandas(_read_file_table(path, columns, validate), diag)
    _release_arrow_memory()  # the table is gone once _to_pandas returns
    return df


# ---- shard datasets -------------------------------------------------------------
def shard_file_name(index: int) -> str:
    """``part-00042.parquet`` for shard 42."""
    return f"part-{int(index):05d}.parquet"


def sha256_file(path: str | os.PathLike, *, chunk_bytes: int = 1 << 20) -> str:
    """Hex SHA-256 of a file, read in ``chunk_bytes`` pieces."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk_bytes):
            digest.update(block)
    return digest.hexdigest()


def _json_normal(value: Any, what: str) -> Any:
    """JSON round trip (tuples -> lists), so stored and new metadata compare equal."""
    try:
        return json.loads(json.dumps(value, sort_keys=True, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(
            f"{what} must be JSON-serialisable (str, numbers, lists, dicts): {exc}"
        ) from None


def _seed_record(seed: Any) -> Any:
    if seed is None or isinstance(seed, (int, np.integer)):
        return None if seed is None else int(seed)
    if isinstance(seed, np.random.SeedSequence):
        entropy = seed.entropy
        entropy = (
            [int(e) for e in entropy]
            if isinstance(entropy, (list, tuple, np.ndarray))
            else int(entropy)
        )
        return {"entropy": entropy, "spawn_key": [int(k) for k in seed.spawn_key]}
    if isinstance(seed, Sequence) and not isinstance(seed, str):
        return [int(s) for s in seed]
    raise InvalidTypeError(
        f"seed must be an int, a sequence of ints, a SeedSequence or None; got {type(seed).__name__}"
    )


def _skipped_record(skipped: Mapping[str, int] | None) -> dict[str, int]:
    if skipped is None:
        return {}
    out = {}
    for reason, count in skipped.items():
        if not isinstance(reason, str) or not reason:
            raise InvalidTypeError(f"skipped reasons must be non-empty strings, got {reason!r}")
        if int(count) != count or count < 0:
            raise InvalidValueError(f"skipped[{reason!r}] must be a non-negative int, got {count!r}")
        out[reason] = int(count)
    return out


def _write_json(path: Path, payload: Mapping[str, Any]) -> None:
    tmp = _atomic_target(path)
    tmp.write_text(json.dumps(payload, sort_keys=True, indent=2) + "\n")
    os.replace(tmp, path)


def read_manifest(directory: str | os.PathLike) -> dict[str, Any]:
    """Load ``manifest.json`` of a shard directory.

    Raises
    ------
    FileNotFoundError
        No manifest: not a directory written by :class:`ShardWriter`.
    SchemaError
        The manifest is not valid JSON or not a uwbml shard manifest.
    """
    path = Path(directory) / MANIFEST_NAME
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} not found: {directory} is not a uwbml shard dataset (write it with ShardWriter, "
            "or read single files with read_parquet)"
        )
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise SchemaError(f"{path}: cannot parse the manifest ({exc})") from exc
    if not isinstance(manifest, dict) or manifest.get("format") != _FORMAT:
        raise SchemaError(f'{path}: not a uwbml shard manifest (expected "format": {_FORMAT!r})')
    if manifest.get("format_version") != _FORMAT_VERSION:
        raise SchemaError(
            f"{path}: manifest format_version {manifest.get('format_version')!r} is not supported "
            f"(this uwbml reads {_FORMAT_VERSION})"
        )
    return manifest


class ShardWriter:
    """Write a dataset as independent parquet shards plus ``manifest.json``.

    Each :meth:`write_shard` validates one DataFrame, writes
    ``part-<index>.parquet`` atomically and records it in the manifest (under
    a file lock, so several processes may fill one directory).  Re-opening a
    directory resumes it: shards whose file still has the SHA-256 recorded in
    the manifest are reported by :meth:`has_shard` and need not be redone.

    Parameters
    ----------
    out_dir : str or path-like
        Dataset directory (created if needed).
    dataset_name : str
        Stored in the manifest; must match when resuming.
    meta : dict
        JSON-serialisable description of how the data was made (config,
        seed, versions); must match when resuming, so a changed config never
        mixes with old shards.
    n_shards : int, optional
        Number of shards the dataset will have; readers then refuse an
        incomplete dataset instead of silently returning part of it.

    Raises
    ------
    ConfigError
        ``out_dir`` holds a manifest of another dataset, meta or n_shards.

    Examples
    --------
    >>> import tempfile
    >>> from uwbml.io import ShardWriter, read_dataset
    >>> from uwbml.io.testing import make_frame
    >>> out = tempfile.mkdtemp()
    >>> writer = ShardWriter(out, dataset_name="demo", meta={"seed": 0}, n_shards=2)
    >>> for i in range(2):
    ...     if not writer.has_shard(i):
    ...         _ = writer.write_shard(i, make_frame(2, rng=i), seed=i, skipped={"link_lost": 0})
    >>> len(read_dataset(out))
    32
    """

    def __init__(
        self,
        out_dir: str | os.PathLike,
        *,
        dataset_name: str,
        meta: Mapping[str, Any],
        n_shards: int | None = None,
    ) -> None:
        if not isinstance(dataset_name, str) or not dataset_name:
            raise InvalidValueError(f"dataset_name must be a non-empty string, got {dataset_name!r}")
        if n_shards is not None and (int(n_shards) != n_shards or n_shards < 1):
            raise InvalidValueError(f"n_shards must be a positive int or None, got {n_shards!r}")
        self.out_dir = Path(out_dir)
        self.dataset_name = dataset_name
        self.meta = _json_normal(dict(meta), "meta")
        self.n_shards = None if n_shards is None else int(n_shards)
        if self.out_dir.exists() and not self.out_dir.is_dir():
            raise ConfigError(f"output {self.out_dir} is a file; --out must be a folder (new or a dataset to resume)")
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._created = False
        with self._locked():
            if (self.out_dir / MANIFEST_NAME).exists():
                self._check_resumable(read_manifest(self.out_dir))
            else:
                self._store({})
                self._created = True
            self.removed_temps = remove_stale_temps(self.out_dir)

    # ---- manifest bookkeeping ------------------------------------------------
    @property
    def manifest_path(self) -> Path:
        return self.out_dir / MANIFEST_NAME

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        if fcntl is None:  # pragma: no cover
            yield
            return
        with open(self.out_dir / ".manifest.lock", "a+") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    def _check_resumable(self, manifest: Mapping[str, Any]) -> None:
        for key, ours in (
            ("dataset_name", self.dataset_name),
            ("meta", self.meta),
            ("n_shards", self.n_shards),
        ):
            if manifest.get(key) != ours:
                raise ConfigError(
                    f"{self.manifest_path}: existing dataset has {key}={manifest.get(key)!r}, this writer "
                    f"has {key}={ours!r}; resuming would mix data made differently. Use a new out_dir, "
                    "or delete the old dataset first"
                )

    def _store(self, shards: Mapping[int, Mapping[str, Any]]) -> None:
        entries = [dict(shards[i]) for i in sorted(shards)]
        skipped: dict[str, int] = {}
        for e in entries:
            for reason, count in e["skipped"].items():
                skipped[reason] = skipped.get(reason, 0) + count
        _write_json(
            self.manifest_path,
            {
                "format": _FORMAT,
                "format_version": _FORMAT_VERSION,
                "contract_version": CONTRACT_VERSION,
                "dataset_name": self.dataset_name,
                "meta": self.meta,
                "n_shards": self.n_shards,
                "n_rows": sum(e["n_rows"] for e in entries),
                "skipped": skipped,
                "shards": entries,
            },
        )

    def _shards(self) -> dict[int, dict[str, Any]]:
        return {int(e["index"]): e for e in read_manifest(self.out_dir)["shards"]}

    @property
    def manifest(self) -> dict[str, Any]:
        """The manifest as stored on disk now (a fresh copy)."""
        return read_manifest(self.out_dir)

    # ---- public API -------------------------------------------------------------
    def discard_if_empty(self) -> bool:
        """Remove the manifest this writer created when no shard was written (a run that failed
        before its first shard must not block the corrected rerun on the same folder); returns
        whether it did.  A folder that held a dataset before is never touched."""
        if not self._created:
            return False
        with self._locked():
            if read_manifest(self.out_dir)["shards"]:
                return False
            (self.out_dir / MANIFEST_NAME).unlink(missing_ok=True)
        (self.out_dir / ".manifest.lock").unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            self.out_dir.rmdir()  # only if nothing else is in it
        return True

    def shard_path(self, index: int) -> Path:
        """Path of shard ``index``."""
        return self.out_dir / shard_file_name(index)

    def has_shard(self, index: int) -> bool:
        """True when shard ``index`` is in the manifest and its file matches its SHA-256.

        A listed shard whose file is missing or changed returns False (it will
        be rewritten by the next :meth:`write_shard`).
        """
        entry = self._shards().get(int(index))
        if entry is None:
            return False
        path = self.out_dir / entry["file"]
        return path.is_file() and sha256_file(path) == entry["sha256"]

    def missing_shards(self) -> list[int]:
        """Indices in ``range(n_shards)`` without a valid shard (requires ``n_shards``)."""
        if self.n_shards is None:
            raise InvalidValueError("missing_shards() needs n_shards; pass n_shards= to ShardWriter")
        return [i for i in range(self.n_shards) if not self.has_shard(i)]

    def write_shard(
        self,
        index: int,
        df: pd.DataFrame | pa.Table,
        *,
        seed: int | Sequence[int] | np.random.SeedSequence | None = None,
        skipped: Mapping[str, int] | None = None,
    ) -> dict[str, Any]:
        """Validate and write shard ``index``, then record it in the manifest.

        Parameters
        ----------
        index : int
            Shard number, ``0 <= index < n_shards``.
        df : pandas.DataFrame or pyarrow.Table
            The shard's rows (may be empty).
        seed : int, sequence of int, SeedSequence or None
            The seed the shard was generated from (recorded for provenance).
        skipped : mapping of str to int, optional
            Rows the producer dropped, by reason (``{"link_lost": 12}``):
            nothing is dropped silently.

        Returns
        -------
        dict
            The manifest entry: index, file, n_rows, seed, sha256, skipped.

        Raises
        ------
        SchemaError, DataValidationError
            ``df`` breaks the data contract (the message names the shard file).
        """
        if int(index) != index or index < 0:
            raise InvalidValueError(f"shard index must be a non-negative int, got {index!r}")
        if self.n_shards is not None and index >= self.n_shards:
            raise InvalidValueError(f"shard index {index} out of range for n_shards={self.n_shards}")
        index = int(index)
        entry = {
            "index": index,
            "file": shard_file_name(index),
            "seed": _seed_record(seed),
            "skipped": _skipped_record(skipped),
        }
        path = self.shard_path(index)
        table = validated_table(df, source=str(path))
        _write_table(table, path)
        entry["n_rows"] = table.num_rows
        entry["sha256"] = sha256_file(path)
        with self._locked():
            shards = self._shards()
            shards[index] = entry
            self._store(shards)
        return entry


class BackgroundShardWriter:
    """Write the shards of a :class:`ShardWriter` on background threads.

    :meth:`submit` hands a shard over and returns at once (it waits only
    while ``max_pending`` shards are still being written, which bounds the
    memory held), so the caller computes the next shard while this one is
    validated, compressed, written and hashed (pyarrow and hashlib release
    the GIL).  The files and the manifest are byte for byte those of
    :meth:`ShardWriter.write_shard` called in turn: each shard is written by
    that method, the manifest lists its entries by index.

    Parameters
    ----------
    writer : ShardWriter
    threads : int
        Shards written at the same time (>= 1).
    max_pending : int, optional
        Shards submitted but not yet written (default ``threads + 1``).

    Examples
    --------
    >>> import tempfile
    >>> from uwbml.io import ShardWriter, read_dataset
    >>> from uwbml.io.parquet import BackgroundShardWriter
    >>> from uwbml.io.testing import make_frame
    >>> writer = ShardWriter(tempfile.mkdtemp(), dataset_name="demo", meta={"seed": 0}, n_shards=3)
    >>> with BackgroundShardWriter(writer, threads=2) as background:
    ...     for i in range(3):
    ...         background.submit(i, make_frame(2, rng=i), seed=i)
    >>> len(read_dataset(writer.out_dir))
    48
    """

    def __init__(self, writer: ShardWriter, *, threads: int = 1, max_pending: int | None = None) -> None:
        from concurrent.futures import ThreadPoolExecutor
        from threading import BoundedSemaphore

        if int(threads) != threads or threads < 1:
            raise InvalidValueError(f"threads must be an int >= 1, got {threads!r}")
        max_pending = int(threads) + 1 if max_pending is None else max_pending
        if int(max_pending) != max_pending or max_pending < 1:
            raise InvalidValueError(f"max_pending must be an int >= 1, got {max_pending!r}")
        self.writer = writer
        self._pool = ThreadPoolExecutor(max_workers=int(threads), thread_name_prefix="uwbml-shard")
        self._slots = BoundedSemaphore(int(max_pending))
        self._futures: list = []
        self._closed = False

    def submit(
        self,
        index: int,
        df: pd.DataFrame | pa.Table,
        *,
        seed: int | Sequence[int] | np.random.SeedSequence | None = None,
        skipped: Mapping[str, int] | None = None,
    ) -> None:
        """Queue shard ``index`` (arguments of :meth:`ShardWriter.write_shard`).

        Raises
        ------
        InvalidValueError
            The writer is closed.
        Exception
            The error of an earlier shard whose write failed (raised here so a
            long run stops at the first bad shard, not at :meth:`close`).
        """
        if self._closed:
            raise InvalidValueError("BackgroundShardWriter.submit after close()")
        self._raise_failed()
        self._slots.acquire()
        try:
            fut = self._pool.submit(self.writer.write_shard, index, df, seed=seed, skipped=skipped)
        except BaseException:
            self._slots.release()
            raise
        fut.add_done_callback(lambda _: self._slots.release())
        self._futures.append(fut)

    def _raise_failed(self) -> None:
        for fut in self._futures:
            if fut.done() and fut.exception() is not None:
                raise fut.exception()

    def close(self) -> list[dict[str, Any]]:
        """Wait for every submitted shard; return their manifest entries in submission order.

        Raises the first error of a failed shard (the others are still waited for).
        """
        if not self._closed:
            self._closed = True
            self._pool.shutdown(wait=True)
        entries = []
        for fut in self._futures:
            exc = fut.exception()
            if exc is not None:
                raise exc
            entries.append(fut.result())
        return entries

    def __enter__(self) -> BackgroundShardWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:  # the caller failed: finish what was handed over, keep the caller's error
            self._closed = True
            self._pool.shutdown(wait=True)


def _shard_entries(directory: Path, verify: bool) -> list[tuple[Path, dict[str, Any]]]:
    manifest = read_manifest(directory)
    entries = sorted(manifest["shards"], key=lambda e: int(e["index"]))
    for e in entries:
        f = str(e.get("file", ""))
        if not f or Path(f).name != f or f in (".", ".."):
            raise DataValidationError(
                f"{directory / MANIFEST_NAME}: shard {e.get('index')} points to {f!r}, outside the dataset's "
                "folder; a manifest may only list files of its own folder"
            )
    listed = {e["file"] for e in entries}
    n_shards = manifest.get("n_shards")
    if n_shards is not None:
        missing = sorted(set(range(n_shards)) - {int(e["index"]) for e in entries})
        if missing:
            shown = ", ".join(map(str, missing[:20])) + (" ..." if len(missing) > 20 else "")
            raise DataValidationError(
                f"{directory / MANIFEST_NAME}: dataset incomplete, {len(missing)} of {n_shards} shards "
                f"missing (indices {shown}); resume the writer to finish it"
            )
    unlisted = sorted(p.name for p in directory.glob("part-*.parquet") if p.name not in listed)
    if unlisted:
        warnings.warn(
            f"{directory}: ignoring shard files not listed in {MANIFEST_NAME} (an interrupted write?): "
            f"{', '.join(unlisted)}",
            stacklevel=3,
        )
    out = []
    for e in entries:
        path = directory / e["file"]
        if not path.is_file():
            raise DataValidationError(
                f"{path}: shard {e['index']} is listed in {MANIFEST_NAME} but the file is missing"
            )
        if verify and sha256_file(path) != e["sha256"]:
            raise DataValidationError(
                f"{path}: SHA-256 differs from {MANIFEST_NAME}; the shard was changed after it was written"
            )
        out.append((path, e))
    return out


def _iter_tables(directory: Path, columns, validate: bool, verify: bool) -> Iterator[pa.Table]:
    for path, entry in _shard_entries(directory, verify):
        table = _read_file_table(path, columns, validate)
        if table.num_rows != entry["n_rows"]:
            raise DataValidationError(
                f"{path}: holds {table.num_rows} rows but {MANIFEST_NAME} records {entry['n_rows']}"
            )
        yield table


def iter_shards(
    directory: str | os.PathLike,
    *,
    columns: Sequence[str] | None = None,
    validate: bool = True,
    verify: bool = False,
) -> Iterator[pd.DataFrame]:
    """Yield the shards of a dataset in index order, one DataFrame at a time.

    Only one shard is held in memory at a time.

    Parameters
    ----------
    directory : str or path-like
        A directory written by :class:`ShardWriter`.
    columns : sequence of str, optional
        Column selection, as in :func:`read_parquet`.
    validate : bool, default True
        Check each shard against the data contract.
    verify : bool, default False
        Also check each file's SHA-256 against the manifest (reads each file
        twice).

    Yields
    ------
    pandas.DataFrame
        One shard, with a fresh ``RangeIndex``.

    Raises
    ------
    FileNotFoundError
        No ``manifest.json`` in ``directory``.
    DataValidationError
        The manifest declares ``n_shards`` and some are missing, a listed file
        is missing or (``verify``) changed, or a shard breaks the contract.
    """
    for table in _iter_tables(Path(directory), columns, validate, verify):
        yield _to_pandas(table)


def read_dataset(
    directory: str | os.PathLike,
    *,
    columns: Sequence[str] | None = None,
    validate: bool = True,
    verify: bool = False,
    diag: str = "dicts",
) -> pd.DataFrame:
    """Read all shards of a dataset, concatenated in index order.

    Parameters and errors are those of :func:`iter_shards` (``diag`` as in
    :func:`read_parquet`); the result has a fresh ``RangeIndex``.  For datasets
    larger than memory, use :func:`iter_shards`.
    """
    tables = list(_iter_tables(Path(directory), columns, validate, verify))
    if not tables:
        raise DataValidationError(
            f"{Path(directory) / MANIFEST_NAME}: the dataset has no shards yet"
        )
    try:
        # shards may differ in which optional columns they hold: missing ones become null
        table = pa.concat_tables(tables, promote_options="default")
    except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
        raise SchemaError(f"{directory}: shards have incompatible column types ({exc})") from None
    df = _to_pandas(to_arrow_table(table, source=str(directory)) if validate else table, diag)
    del tables, table
    _release_arrow_memory()
    return df
