"""What every importer returns."""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field

import pandas as pd

from ...errors import DataValidationError, SchemaError
from ..schema import validated_table

__all__ = ["ImportResult", "validated_at"]


def validated_at(frame: pd.DataFrame, source: str, locate: Callable[[int], str]) -> pd.DataFrame:
    """Check ``frame`` against the contract; an error points at the source file and line.

    The contract names a bad value ``"SOURCE: column 'c', row i: ..."`` (``i`` the
    0-based row of ``frame``); ``locate(i)`` says where that row came from
    (``"PATH, line L"``), so the message becomes ``"PATH, line L: column 'c': ..."``.
    Returns ``frame``, marked ``attrs["validated_source"]``.
    """
    try:
        validated_table(frame, source=source)
    except (DataValidationError, SchemaError) as exc:
        msg = str(exc)
        m = re.match(re.escape(source) + r": column ('(?:[^'\\]|\\.)*'), row (\d+)", msg)
        if m and int(m.group(2)) < len(frame):
            msg = f"{locate(int(m.group(2)))}: column {m.group(1)}" + msg[m.end():]
        raise type(exc)(msg) from None
    frame.attrs["validated_source"] = source
    return frame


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


