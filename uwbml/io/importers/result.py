"""What every importer returns."""

from __future__ import annotations

from dataclasses import dataclass, field

import pandas as pd

__all__ = ["ImportResult"]


@dataclass(frozen=True)
class ImportResult:
    """What an importer returns.

    Attributes
    ----------
    frame : pandas.DataFrame
        Data-contract rows (one per range).
    counts : dict
        What was read and what was not used, per importer (always a ``skipped``
        mapping reason -> number of items), e.g. ``files``, ``rows``, ``cir_blocks``.
    """

    frame: pd.DataFrame
    counts: dict = field(default_factory=dict)


