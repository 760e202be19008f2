"""Importers for measured datasets, one module per format (DESIGN.md, io layer).

Each importer reads a dataset folder laid out like the shared data root and
returns an :class:`~uwbml.io.importers.kolakowski2018.ImportResult`: the
data-contract rows and the counts of what was read and skipped.
:data:`IMPORTERS` maps the format names of ``uwbml import FORMAT`` to them.
"""

from __future__ import annotations

from .kolakowski2018 import ImportResult, read_kolakowski2018

__all__ = ["IMPORTERS", "ImportResult", "read_kolakowski2018"]

#: format name -> importer ``f(root, *, progress=False) -> ImportResult``
IMPORTERS = {"kolakowski2018": read_kolakowski2018}
