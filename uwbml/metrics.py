"""Error statistics, one set for every report of the package (metres).

A leaf module (numpy only), so the diagnosis loop, the model training and the
evaluations all compute the same numbers the same way.  :func:`error_stats` returns the
statistics a caller names, in that order, from one vocabulary (:data:`STATISTICS`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["CORRECTION_STATISTICS", "STATISTICS", "correction_stats", "error_stats"]

#: what :func:`error_stats` can report (errors in metres; ``n`` and ``failed`` are counts)
STATISTICS = {
    "n": "number of errors used",
    "failed": "number of non-finite errors (left out with finite_only)",
    "mean_m": "mean of the signed errors",
    "mean_abs_m": "mean absolute error",
    "mae_m": "mean absolute error (the same number, named as the diagnosis reports it)",
    "std_m": "standard deviation of the signed errors (population, ddof 0)",
    "rmse_m": "root mean square error",
    "median_m": "median of the signed errors",
    "iqr_m": "interquartile range of the signed errors (75th - 25th percentile)",
    "p95_m": "95th percentile of the signed errors",
    "p95_abs_m": "95th percentile of the absolute errors",
}


def error_stats(err, keys=("n", "mean_m", "std_m", "rmse_m", "p95_abs_m"), *, finite_only: bool = True) -> dict:
    """The statistics ``keys`` of errors ``err``, as a dict in the order asked.

    Parameters
    ----------
    err : array_like
        Errors (measured - true, corrected errors, position errors...), metres.
    keys : sequence of str
        Names from :data:`STATISTICS`.
    finite_only : bool, default True
        Leave non-finite errors out (and count them as ``failed``); False lets NaN through
        (the statistics are then NaN), for callers that have already removed them.

    Returns
    -------
    dict of str -> float or int
        NaN statistics (``n`` 0) when no error is left.

    Examples
    --------
    >>> error_stats([0.1, -0.1, 0.3, np.nan], ("n", "failed", "mean_m", "rmse_m"))
    {'n': 3, 'failed': 1, 'mean_m': 0.09999999999999999, 'rmse_m': 0.19148542155126763}
    """
    unknown = [k for k in keys if k not in STATISTICS]
    if unknown:
        from .errors import InvalidValueError

        raise InvalidValueError(f"unknown error statistic(s) {unknown}; choose from {', '.join(STATISTICS)}")
    e_all = np.asarray(err, dtype=float).ravel()
    ok = np.isfinite(e_all)
    e = e_all[ok] if finite_only else e_all
    empty = e.size == 0
    out: dict = {}
    for k in keys:
        if k == "n":
            out[k] = int(e.size)
        elif k == "failed":
            out[k] = int((~ok).sum())
        elif empty:
            out[k] = float("nan")
        elif k == "mean_m":
            out[k] = float(e.mean())
        elif k in ("mean_abs_m", "mae_m"):
            out[k] = float(np.mean(np.abs(e)))
        elif k == "std_m":
            out[k] = float(e.std())
        elif k == "rmse_m":
            out[k] = float(np.sqrt(np.mean(e**2)))
        elif k == "median_m":
            out[k] = float(np.median(e))
        elif k == "iqr_m":
            q75, q25 = np.percentile(e, [75, 25])
            out[k] = float(q75 - q25)
        elif k == "p95_m":
            out[k] = float(np.quantile(e, 0.95))
        elif k == "p95_abs_m":
            out[k] = float(np.quantile(np.abs(e), 0.95))
    return out


#: what :func:`correction_stats` reports (metres, ``n`` a count, the last two ratios)
CORRECTION_STATISTICS = ("n", "mu_init_m", "mu_corr_m", "std_init_m", "std_corr_m", "p95_init_m", "p95_corr_m",
                         "rmse_init_m", "rmse_corr_m", "reduction", "corr_over_init")


def correction_stats(e, e_hat, keys=CORRECTION_STATISTICS) -> dict:
    """The statistics ``keys`` of a range-error correction, in the order asked.

    ``e`` are the errors (measured - true, m), ``e_hat`` the predicted errors; the corrected
    error is ``e - e_hat``.  ``mu_*`` are mean absolute errors, ``std_*`` standard deviations
    of the signed errors (ddof 0), ``p95_*`` 95th percentiles of the absolute errors,
    ``rmse_*`` root mean squares (``init``: ``e``, ``corr``: ``e - e_hat``);
    ``reduction = 1 - mu_corr / mu_init`` (P3's metric) and ``corr_over_init = mu_corr / mu_init``
    (P3's "x times larger"), NaN when ``mu_init`` is 0.  The cross-platform harness and the
    model training report these, so the same numbers mean the same thing in both.
    """
    unknown = [k for k in keys if k not in CORRECTION_STATISTICS]
    if unknown:
        from .errors import InvalidValueError

        raise InvalidValueError(f"unknown correction statistic(s) {unknown}; choose from {', '.join(CORRECTION_STATISTICS)}")
    e = np.asarray(e, dtype=float)
    r = e - np.asarray(e_hat, dtype=float)
    a_init, a_corr = np.abs(e), np.abs(r)
    mi, mc = float(a_init.mean()), float(a_corr.mean())
    values = {
        "n": lambda: int(e.size),
        "mu_init_m": lambda: mi,
        "mu_corr_m": lambda: mc,
        "std_init_m": lambda: float(np.std(e)),
        "std_corr_m": lambda: float(np.std(r)),
        "p95_init_m": lambda: float(np.percentile(a_init, 95)),
        "p95_corr_m": lambda: float(np.percentile(a_corr, 95)),
        "rmse_init_m": lambda: float(np.sqrt(np.mean(e**2))),
        "rmse_corr_m": lambda: float(np.sqrt(np.mean(r**2))),
        "reduction": lambda: float(1.0 - mc / mi) if mi > 0 else float("nan"),
        "corr_over_init": lambda: float(mc / mi) if mi > 0 else float("nan"),
    }
    return {k: values[k]() for k in keys}
