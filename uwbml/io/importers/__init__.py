"""Importers for measured datasets, one module per format (DESIGN.md, io layer).

Each importer reads a dataset folder laid out like the shared data root and
returns an :class:`~uwbml.io.importers.result.ImportResult`: the data-contract
rows and the counts of what was read and skipped.  :data:`IMPORTERS` maps the
format names of ``uwbml import FORMAT SRC`` to them.
"""

from __future__ import annotations

from functools import partial

from .csv_map import load_column_map, read_csv_mapped
from .hanyang2025 import fit_trajectory_frame, read_hanyang2025_dynamic, read_hanyang2025_static
from .kolakowski2018 import read_kolakowski2018
from .result import ImportResult

__all__ = [
    "IMPORTERS",
    "ImportResult",
    "fit_trajectory_frame",
    "load_column_map",
    "read_csv_mapped",
    "read_hanyang2025_dynamic",
    "read_hanyang2025_static",
    "read_kolakowski2018",
]

#: format name -> importer ``f(root, *, progress=False) -> ImportResult``.  The Hanyang static
#: files contain a few corrupted serial-log lines (NUL bytes, stray text): the command-line
#: importer skips and counts them; the library default raises, naming file and line.
IMPORTERS = {
    "kolakowski2018": read_kolakowski2018,
    "hanyang2025": partial(read_hanyang2025_static, errors="skip"),
    "hanyang2025_dynamic": read_hanyang2025_dynamic,
}
