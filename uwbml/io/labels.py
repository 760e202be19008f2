"""Label columns as object arrays of ``str`` without one Python string per row.

Pandas keeps string columns in Arrow (``StringDtype``) or as object arrays;
``series.astype(str).to_numpy()`` then builds a new Python string for every row (about
56 MB per column at 1e6 rows).  :func:`as_labels` gives the same values with one string
per distinct label, shared by the rows (8 bytes per row): grouping keys, scopes and link
ids are a handful of distinct values over millions of rows.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["as_labels"]


def as_labels(values) -> np.ndarray:
    """``pd.Series(values).astype(str).to_numpy(object)``, with the distinct strings shared.

    Parameters
    ----------
    values : pandas.Series, array-like
        Any column (strings, numbers, categories; missing values allowed).

    Returns
    -------
    ndarray of object (str), shape (n,)
        Element for element what ``astype(str)`` gives, missing values included (pandas 3
        keeps them missing, as NaN).

    Examples
    --------
    >>> as_labels(pd.Series(["A1", "A2", "A1"])).tolist()
    ['A1', 'A2', 'A1']
    """
    s = values if isinstance(values, pd.Series) else pd.Series(values)
    codes, uniq = pd.factorize(s)  # missing -> -1
    out = pd.Series(uniq).astype(str).to_numpy(object)[codes] if len(uniq) else np.empty(len(s), dtype=object)
    na = codes < 0
    if na.any():  # None and NaN may factorize together: convert them row by row, as astype(str) does
        out[na] = s[na].astype(str).to_numpy(object)
    return out
