"""How fast a link's range error decorrelates as the tag moves, measured on moving-tag data.

The empirical mode of :class:`uwbml.envs.anchor_selection.AnchorSelectionEnv` can draw
range errors correlated along the tag's path (``error_correlation_m``, ``error_white_share``).
This module measures those two numbers on data with a moving tag and ground truth
(Hanyang 2025 dynamic: RTK-tracked tag, four anchors, LOS and NLOS runs):

* per recording and anchor, the range errors ``e = measured - true`` are turned into
  normal scores ``z = Phi^-1(rank / (n + 1))`` (the Gaussian copula of the env: the
  marginal of each link does not matter, only the rank of its error);
* for every pair of samples of one link less than ``max_lag_s`` apart, the tag's
  *path length* between them ``s`` (sum of the steps, as in the env, where
  ``rho_t = exp(-step_t / D)`` multiplies along the path) and the product ``z_i z_j``;
* the pairs are binned by ``s`` and the mean product per bin (the copula correlation
  at that path length) is fitted by weighted least squares with
  ``r(s) = (1 - w) exp(-s / D)``: ``D`` the decorrelation distance, ``w`` the share
  of the error variance that is new at every epoch (the nugget: receiver noise,
  fast multipath), which the env's ``error_white_share`` adds on top of the AR(1)
  latent.

Pairs with ``s`` below ``min_path_m`` are left out of the fit (a stationary tag:
their correlation is a matter of time, not distance) but reported.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from ..errors import InvalidValueError

__all__ = ["DEFAULT_BINS_M", "normal_scores", "correlation_by_path_length", "fit_exponential_nugget",
           "measure_error_correlation"]

#: edges of the path-length bins (m)
DEFAULT_BINS_M: tuple[float, ...] = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.5, 8.0, 10.0)


def normal_scores(x: np.ndarray) -> np.ndarray:
    """``Phi^-1((rank - 1/2) / n)`` of ``x`` (ties get their mean rank)."""
    from scipy.stats import norm, rankdata

    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return x.copy()
    return norm.ppf((rankdata(x) - 0.5) / x.size)


def _link_pairs(z: np.ndarray, s_cum: np.ndarray, t: np.ndarray, bins: np.ndarray, max_lag_s: float,
                sums: np.ndarray, counts: np.ndarray) -> None:
    """Accumulate per-bin sums of z_i z_j over pairs i < j with t_j - t_i <= max_lag_s (vectorised per lag)."""
    n = z.size
    if n < 2:
        return
    # the largest lag (in samples) that can be within max_lag_s anywhere
    max_lag = int(np.max(np.searchsorted(t, t + max_lag_s, side="right") - np.arange(n)))
    nb = bins.size - 1
    for lag in range(1, min(max_lag, n - 1) + 1):
        dt = t[lag:] - t[:-lag]
        ok = dt <= max_lag_s
        if not ok.any():
            continue
        ds = (s_cum[lag:] - s_cum[:-lag])[ok]
        prod = (z[lag:] * z[:-lag])[ok]
        b = np.searchsorted(bins, ds, side="right") - 1
        inside = (b >= 0) & (b < nb)
        sums += np.bincount(b[inside], weights=prod[inside], minlength=nb)
        counts += np.bincount(b[inside], minlength=nb)


def correlation_by_path_length(frame: pd.DataFrame, *, bins: Sequence[float] = DEFAULT_BINS_M,
                               max_lag_s: float = 30.0, max_abs_error_m: float = 20.0,
                               min_link_rows: int = 50) -> dict:
    """Copula correlation of the range error between samples of one link, per path-length bin.

    Parameters
    ----------
    frame : DataFrame
        Data-contract rows with ``session``, ``anchor_id``, ``time_s``,
        ``measured_distance_m``, ``true_distance_m``, ``tag_x_m``, ``tag_y_m`` (and
        ``tag_z_m`` when present).
    bins : sequence of float
        Path-length bin edges (m), increasing.
    max_lag_s : float
        Only pairs at most this far apart in time.
    max_abs_error_m : float
        Rows with ``|e|`` above this (gross outliers, e.g. a lost ground truth) are
        left out and counted in ``n_dropped_outliers``.
    min_link_rows : int
        Links (session, anchor) with fewer valid rows are skipped and listed.

    Returns
    -------
    dict
        ``bins_m`` (edges), ``centre_m``, ``correlation`` (nan where empty), ``pairs``,
        ``n_links``, ``n_rows``, ``n_dropped_nonfinite``, ``n_dropped_outliers``,
        ``skipped_links``.

    Raises
    ------
    uwbml.errors.DataValidationError
        If a required column is missing.
    """
    from ..errors import DataValidationError

    need = ("session", "anchor_id", "time_s", "measured_distance_m", "true_distance_m", "tag_x_m", "tag_y_m")
    missing = [c for c in need if c not in frame.columns]
    if missing:
        raise DataValidationError(f"correlation_by_path_length needs columns {missing} (moving tag with ground truth)")
    edges = np.asarray(bins, dtype=float)
    if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
        raise InvalidValueError(f"bins must be increasing edges, got {list(bins)}")
    nb = edges.size - 1
    sums, counts = np.zeros(nb), np.zeros(nb)
    e_all = frame["measured_distance_m"].to_numpy(float) - frame["true_distance_m"].to_numpy(float)
    pos_cols = ["tag_x_m", "tag_y_m"] + (["tag_z_m"] if "tag_z_m" in frame.columns else [])
    finite = np.isfinite(e_all) & np.isfinite(frame["time_s"].to_numpy(float))
    finite &= np.all(np.isfinite(frame[pos_cols].to_numpy(float)), axis=1)
    outlier = finite & (np.abs(e_all) > max_abs_error_m)
    use = finite & ~outlier
    n_links, n_rows, skipped = 0, 0, []
    sub = frame.loc[use, ["session", "anchor_id", "time_s", *pos_cols]].assign(_e=e_all[use])
    for (sess, anchor), g in sub.groupby(["session", "anchor_id"], sort=True):
        if len(g) < min_link_rows:
            skipped.append({"session": str(sess), "anchor_id": str(anchor), "rows": len(g)})
            continue
        g = g.sort_values("time_s", kind="stable")
        t = g["time_s"].to_numpy(float)
        p = g[pos_cols].to_numpy(float)
        s_cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
        _link_pairs(normal_scores(g["_e"].to_numpy()), s_cum, t, edges, max_lag_s, sums, counts)
        n_links += 1
        n_rows += len(g)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return {"bins_m": edges.tolist(), "centre_m": (0.5 * (edges[1:] + edges[:-1])).tolist(),
            "correlation": corr.tolist(), "pairs": counts.astype(int).tolist(), "n_links": n_links,
            "n_rows": n_rows, "n_dropped_nonfinite": int((~finite).sum()),
            "n_dropped_outliers": int(outlier.sum()), "skipped_links": skipped}


def fit_exponential_nugget(centre_m, correlation, pairs, *, min_path_m: float = 0.1,
                           max_path_m: float = 10.0) -> dict:
    """Weighted least-squares fit of ``r(s) = (1 - w) exp(-s / D)`` to binned correlations.

    Weights: the square root of the pair count of each bin (pairs within a link are not
    independent, so the raw count would over-weight the long, heavily paired bins).

    Returns
    -------
    dict
        ``decorrelation_m`` (D), ``white_share`` (w, clipped to [0, 1)),
        ``rmse`` of the fit over the used bins, ``bins_used``.
    """
    from scipy.optimize import curve_fit

    s = np.asarray(centre_m, float)
    r = np.asarray(correlation, float)
    n = np.asarray(pairs, float)
    use = np.isfinite(r) & (n > 0) & (s >= min_path_m) & (s <= max_path_m)
    if use.sum() < 3:
        raise InvalidValueError(f"need >= 3 populated bins between {min_path_m} and {max_path_m} m, got {int(use.sum())}")

    def model(x, c, log_d):
        return c * np.exp(-x / np.exp(log_d))

    (c, log_d), _ = curve_fit(model, s[use], r[use], p0=(0.6, np.log(2.0)), sigma=1.0 / np.sqrt(n[use]),
                              bounds=([1e-3, np.log(0.01)], [1.0, np.log(1e3)]))
    fit = model(s[use], c, log_d)
    return {"decorrelation_m": float(np.exp(log_d)), "white_share": float(min(max(1.0 - c, 0.0), 0.999)),
            "rmse": float(np.sqrt(np.mean((fit - r[use]) ** 2))), "bins_used": int(use.sum())}


def measure_error_correlation(frame: pd.DataFrame, **kw) -> dict:
    """:func:`correlation_by_path_length` and :func:`fit_exponential_nugget` per session and pooled.

    Returns
    -------
    dict
        ``pooled`` (binned correlations of all sessions and their fit), ``sessions``
        (the same per session; ``fit`` is ``{"status": "failed", "reason": ...}``
        where a session has too few populated bins), ``median_session`` (median D and
        w over the sessions that fitted).
    """
    from ..errors import DataValidationError

    if "session" not in frame.columns:
        raise DataValidationError("measure_error_correlation needs column 'session' (one recording per session)")
    fit_kw = {k: kw.pop(k) for k in ("min_path_m", "max_path_m") if k in kw}
    sessions = {}
    for sess, g in frame.groupby("session", sort=True):
        b = correlation_by_path_length(g, **kw)
        try:
            b["fit"] = fit_exponential_nugget(b["centre_m"], b["correlation"], b["pairs"], **fit_kw)
        except (ValueError, RuntimeError) as exc:
            b["fit"] = {"status": "failed", "reason": str(exc)}
        sessions[str(sess)] = b
    if not sessions:
        raise DataValidationError("measure_error_correlation got no rows")
    # pooled: links never span sessions, so the pooled bins are the sums of the sessions' bins
    first = next(iter(sessions.values()))
    counts = np.sum([b["pairs"] for b in sessions.values()], axis=0)
    sums = np.sum([np.nan_to_num(np.asarray(b["correlation"], float)) * np.asarray(b["pairs"]) for b in sessions.values()], axis=0)
    pooled = {"bins_m": first["bins_m"], "centre_m": first["centre_m"],
              "correlation": np.where(counts > 0, sums / np.maximum(counts, 1), np.nan).tolist(),
              "pairs": counts.astype(int).tolist(),
              **{k: int(sum(b[k] for b in sessions.values())) for k in ("n_links", "n_rows", "n_dropped_nonfinite",
                                                                       "n_dropped_outliers")},
              "skipped_links": [x for b in sessions.values() for x in b["skipped_links"]]}
    pooled["fit"] = fit_exponential_nugget(pooled["centre_m"], pooled["correlation"], pooled["pairs"], **fit_kw)
    ok = [b["fit"] for b in sessions.values() if "decorrelation_m" in b["fit"]]
    med = ({"decorrelation_m": float(np.median([f["decorrelation_m"] for f in ok])),
            "white_share": float(np.median([f["white_share"] for f in ok])), "n_sessions": len(ok)} if ok else None)
    return {"pooled": pooled, "sessions": sessions, "median_session": med}
