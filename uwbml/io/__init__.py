"""The io layer: the data contract (Arrow schema), parquet files and shard datasets.

See :mod:`uwbml.io.schema` for the contract and :mod:`uwbml.io.parquet` for
files and shards; :mod:`uwbml.io.testing` builds small valid tables for tests.
"""

from __future__ import annotations

from .derived import DERIVED_COLUMNS, derived_columns, range_error_m
from .kinds import magnitude_cir_rows, range_only_datasets
from .labels import as_labels
from .parquet import (
    DIAG_TYPE,
    MANIFEST_NAME,
    ROW_GROUP_SIZE,
    ShardWriter,
    diag_arrow,
    iter_shards,
    read_dataset,
    read_manifest,
    read_parquet,
    sha256_file,
    shard_file_name,
    write_parquet,
)
from .schema import (
    CONDITIONS,
    CONTRACT_VERSION,
    EXTRA_PREFIXES,
    NULLABLE_REQUIRED,
    OPTIONAL_COLUMNS,
    POSITION_COLUMNS,
    RANGE_ONLY_NULLABLE,
    REQUIRED_COLUMNS,
    SCHEMA,
    UNKNOWN_ANCHOR_ID,
    check_columns,
    is_extra_column,
    to_arrow_table,
    validate_table,
    validated_table,
)

__all__ = [
    "DERIVED_COLUMNS",
    "derived_columns",
    "range_error_m",
    "CONDITIONS",
    "CONTRACT_VERSION",
    "EXTRA_PREFIXES",
    "NULLABLE_REQUIRED",
    "OPTIONAL_COLUMNS",
    "POSITION_COLUMNS",
    "RANGE_ONLY_NULLABLE",
    "REQUIRED_COLUMNS",
    "SCHEMA",
    "UNKNOWN_ANCHOR_ID",
    "check_columns",
    "is_extra_column",
    "magnitude_cir_rows",
    "range_only_datasets",
    "to_arrow_table",
    "validate_table",
    "validated_table",
    "DIAG_TYPE",
    "as_labels",
    "MANIFEST_NAME",
    "diag_arrow",
    "ROW_GROUP_SIZE",
    "ShardWriter",
    "iter_shards",
    "read_dataset",
    "read_manifest",
    "read_parquet",
    "sha256_file",
    "shard_file_name",
    "write_parquet",
]
