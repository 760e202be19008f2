"""The noise floor of ranging measurements, estimated from the data themselves (issue 13, item 3).

No model of the range error can do better out of sample than the part of the error
that is not repeatable: the measurement noise.  :func:`noise_floor` estimates its
standard deviation from the measurements, without any model:

* **consecutive differences** (the default): per link (session, device, anchor,
  tag), rows in time order (``time_s``, else ``epoch``); for consecutive rows the
  difference of their range errors ``e = measured - true`` is formed.  If the
  systematic part of the error is the same for both rows of a pair (the tag is
  static, or it moves little between two ranges compared with the scale on which
  the systematic error changes), and the noise is independent between ranges, then
  ``Var(e_k+1 - e_k) = 2 sigma^2``, so ``sigma = sqrt(mean(diff^2) / 2)``.  Pairs
  further apart in time than :data:`MAX_GAP_FACTOR` times the link's median interval
  (a pause, a restart) are not used.  The estimate is biased *up* by systematic
  change between the rows of a pair (fast motion through a position-dependent
  bias) and *down* by noise that is correlated between consecutive ranges (a slowly
  fading multipath channel); both assumptions are in the report;
* **repeats of the same geometry** (when there is no time order): the pooled
  within-group standard deviation of ``e`` over rows sharing link and tag position
  (rounded to 1 cm), with the ``n / (n - 1)`` correction.

Both are reported as an RMS figure (``noise_floor_m``: comparable with an RMSE) and
as a robust one (``robust_m``: 1.4826 median absolute deviation, insensitive to the
rare gross outliers).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from uwbml.io.derived import derived_columns

from ..errors import InvalidValueError

__all__ = ["noise_floor", "link_keys", "MAX_GAP_FACTOR", "MIN_PAIRS"]

#: pairs further apart than this many median sampling intervals of their link are skipped
MAX_GAP_FACTOR = 5.0
#: fewest pairs (or repeat rows) for an estimate
MIN_PAIRS = 20
_LINK = ("session", "device", "anchor_id", "tag_id")


def link_keys(df: pd.DataFrame) -> np.ndarray:
    """Integer code of each row's link: (session, device, anchor, tag), the columns present."""
    cols = [c for c in _LINK if c in df.columns]
    if not cols:
        return np.zeros(len(df), np.int64)
    return pd.factorize(pd.MultiIndex.from_frame(df[cols].astype(str)))[0].astype(np.int64)


def noise_floor(df: pd.DataFrame, residual: np.ndarray | None = None) -> dict[str, Any]:
    """Repeatability (noise standard deviation, m) of the ranges of a data-contract frame.

    Parameters
    ----------
    df : pandas.DataFrame
        Rows with ``measured_distance_m`` and ground truth; ``time_s`` or ``epoch``
        orders them, ``session``/``device``/``anchor_id``/``tag_id`` define a link.
    residual : ndarray of shape (len(df),), optional
        The error to difference (default ``measured - true``).

    Returns
    -------
    dict
        ``noise_floor_m`` (RMS estimate, NaN when too few pairs), ``robust_m``,
        ``method`` (``"consecutive differences"`` or ``"repeats of the same
        geometry"``), ``n_pairs`` (pairs or repeat rows used), ``n_links``,
        ``assumptions`` (text).
    """
    e = derived_columns(df)["range_error_m"].to_numpy(float) if residual is None else np.asarray(residual, float)
    if e.shape != (len(df),):
        raise InvalidValueError(f"residual has shape {e.shape}, the frame {len(df)} rows")
    link = link_keys(df)
    t = None
    for col in ("time_s", "epoch"):
        if col in df.columns:
            v = pd.to_numeric(df[col], errors="coerce").to_numpy(float)
            if np.isfinite(v).sum() >= MIN_PAIRS:
                t = v
                break
    ok = np.isfinite(e)
    out: dict[str, Any] = {"noise_floor_m": float("nan"), "robust_m": float("nan"), "n_pairs": 0,
                           "n_links": int(np.unique(link[ok]).size)}
    if t is not None:
        ok &= np.isfinite(t)
        idx = np.flatnonzero(ok)
        order = idx[np.lexsort((t[idx], link[idx]))]
        same = link[order][1:] == link[order][:-1]
        gap = np.diff(t[order])
        # each link's median interval between consecutive rows
        g = pd.Series(np.where(same, gap, np.nan)).groupby(link[order][1:]).transform("median").to_numpy()
        use = same & (gap >= 0) & (gap <= MAX_GAP_FACTOR * np.where(g > 0, g, np.inf))
        diff = np.diff(e[order])[use]
        out.update(method="consecutive differences", n_pairs=int(diff.size),
                   assumptions=("systematic error equal for consecutive ranges of a link (static or slowly moving "
                                "tag); noise independent between consecutive ranges; pairs more than "
                                f"{MAX_GAP_FACTOR:g} median intervals apart skipped"))
        if diff.size >= MIN_PAIRS:
            out["noise_floor_m"] = float(np.sqrt(np.mean(diff**2) / 2.0))
            out["robust_m"] = float(1.4826 * np.median(np.abs(diff - np.median(diff))) / np.sqrt(2.0))
            return out
    # no usable time order: repeats of the same geometry
    pos = [c for c in ("tag_x_m", "tag_y_m", "tag_z_m") if c in df.columns]
    key_cols = pd.DataFrame({"link": link})
    for c in pos:
        key_cols[c] = pd.to_numeric(df[c], errors="coerce").round(2).to_numpy()
    if not pos:
        key_cols["d"] = derived_columns(df)["true_distance_m"].round(2).to_numpy()
    key = pd.factorize(pd.MultiIndex.from_frame(key_cols.fillna(-1e9)))[0]
    ok = np.isfinite(e)
    s = pd.DataFrame({"k": key[ok], "e": e[ok]})
    grp = s.groupby("k")["e"]
    n = grp.transform("size").to_numpy()
    dev = (s["e"] - grp.transform("mean")).to_numpy()
    dev_med = (s["e"] - grp.transform("median")).to_numpy()
    rep = n >= 2
    out.update(method="repeats of the same geometry", n_pairs=int(rep.sum()),
               assumptions="rows of one link at the same tag position (1 cm) share the systematic error; noise independent")
    n_groups = int(np.unique(s["k"].to_numpy()[rep]).size)
    if rep.sum() - n_groups >= MIN_PAIRS:
        out["noise_floor_m"] = float(np.sqrt(np.sum(dev[rep] ** 2) / (rep.sum() - n_groups)))
        out["robust_m"] = float(1.4826 * np.median(np.abs(dev_med[rep])))
    return out
