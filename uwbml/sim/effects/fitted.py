"""Effects fitted to measured data by ``uwbml diagnose`` (issue 3, "add it").

Each effect the diagnosis library can name has a registered, deterministic
counterpart here (or in :mod:`.offsets` / :mod:`.ground`), so a diagnosis result is
a plain effects config that both :func:`uwbml.diagnosis.model.predict_ranges` and
the simulator run:

* ``level_bias`` -- piecewise-linear bias curve in a level covariate
  (``rx_power_dbm`` by default), constant beyond the end knots, 0 where the
  level is unknown;
* ``condition_bias`` -- a range offset per propagation ``condition``;
* ``time_drift`` -- ``a + b * t`` with ``t`` the time since the session start,
  pooled or per session;
* ``anchor_position_error`` -- the surveyed anchor position is off by
  ``delta``: ``offset = ||a + delta - t|| - ||a - t||`` (exact, not linearised);
* ``tabulated_bias`` -- a binned (numeric) or per-level (categorical) offset of any
  covariate: what a flagged-unexplained flexible fit becomes.

Covariates are read by :func:`link_covariate`: from ``links.extra["covariates"]``
(a :class:`pandas.DataFrame` aligned with the links, which
:func:`uwbml.diagnosis.model.predict_ranges` fills from the measured frame) when
it has the column, else derived from the link geometry and powers with the same
formulas as :func:`uwbml.io.derived.derived_columns`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

import numpy as np
import pandas as pd
from pydantic import Field, model_validator

from ...errors import InvalidValueError, SimulationError
from ...io.labels import as_labels
from .base import EffectParams, RangeEffect, register_effect

__all__ = [
    "ConditionBias",
    "LevelBias",
    "TimeDrift",
    "AnchorPositionError",
    "TabulatedBias",
    "link_covariate",
    "hat_basis",
    "check_time_base",
    "time_anchors",
    "TIME_COLUMNS",
    "WALL_CLOCK_S",
]

_LINK_COLUMNS = {
    "anchor_id": "anchor_id",
    "tag_id": "tag_id",
    "condition": "condition",
    "session": "session",
    "time_s": "time_s",
    "epoch": "epoch",
}


def _links_frame(links, device) -> pd.DataFrame:
    a, t = np.asarray(links.anchor_pos_m, float), np.asarray(links.tag_pos_m, float)
    n = len(links)
    cols = {
        "anchor_x_m": a[:, 0], "anchor_y_m": a[:, 1], "anchor_z_m": a[:, 2],
        "tag_x_m": t[:, 0], "tag_y_m": t[:, 1], "tag_z_m": t[:, 2],
        "rx_power_dbm": np.full(n, np.nan) if links.rx_power_dbm is None else np.asarray(links.rx_power_dbm, float),
        "fp_power_dbm": np.full(n, np.nan) if links.fp_power_dbm is None else np.asarray(links.fp_power_dbm, float),
        "device": np.full(n, getattr(device, "id", ""), dtype=object),
    }
    for k, attr in _LINK_COLUMNS.items():
        cols[k] = np.asarray(getattr(links, attr))
    return pd.DataFrame(cols)


def link_covariate(links, device, name: str) -> np.ndarray:
    """Values of covariate ``name`` for each link (float for numeric, object for categorical).

    Lookup order: ``links.extra["covariates"][name]``; ``links.extra[name]`` (an array the
    simulator sets, e.g. ``simulated_error_m``: the channel and detector's range error of the
    link, before the effects); a link field / position /
    power column; a derived geometry column (``true_distance_m``,
    ``horizontal_distance_m``, ``height_diff_m``, ``azimuth_deg``,
    ``elevation_deg``, ``power_diff_db``); ``time_in_session_s`` (time since the
    first link of the same session in this batch).

    Raises
    ------
    SimulationError
        The covariate is not available for these links.
    """
    from ...io.derived import derived_columns

    cov = (links.extra or {}).get("covariates")
    if isinstance(cov, pd.DataFrame) and name in cov.columns:
        col = cov[name]
        if isinstance(col.dtype, pd.StringDtype):  # labels kept in Arrow: one str per distinct value
            return as_labels(col)
        return col.to_numpy()
    own = (links.extra or {}).get(name)
    if isinstance(own, np.ndarray) and own.shape == (len(links),):  # set by the simulator (simulated_error_m)
        return own
    frame = _links_frame(links, device)
    if name in frame.columns:
        return frame[name].to_numpy()
    if name == "time_in_session_s":
        t = frame["time_s"].astype(float)
        return (t - t.groupby(frame["session"].astype(str)).transform("min")).to_numpy(float)
    d = derived_columns(frame)
    if name in d.columns and name != "range_error_m":
        return d[name].to_numpy(float)
    raise SimulationError(
        f"covariate {name!r} is not available for these links (not a link field, position, power or "
        "derived geometry column, and not in links.extra['covariates']); a fitted effect on it can only "
        "predict measured rows that carry the column"
    )


def hat_basis(x: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Piecewise-linear (hat) basis of ``x`` on sorted ``knots``, constant beyond the ends; NaN rows are 0."""
    knots = np.asarray(knots, float)
    xx = np.clip(np.nan_to_num(np.asarray(x, float), nan=knots[0]), knots[0], knots[-1])
    j = np.clip(np.searchsorted(knots, xx, side="right") - 1, 0, knots.size - 2)
    w = (xx - knots[j]) / (knots[j + 1] - knots[j])
    b = np.zeros((xx.size, knots.size))
    rows = np.arange(xx.size)
    b[rows, j] = 1.0 - w
    b[rows, j + 1] += w
    b[~np.isfinite(np.asarray(x, float))] = 0.0
    return b


@register_effect
class LevelBias(RangeEffect):
    """Level-dependent range bias: a piecewise-linear curve in a level covariate (m).

    ``values_m[j]`` is the bias at ``knots_dbm[j]``; beyond the end knots the curve
    is constant; a link whose level is unknown (NaN) gets 0.  Unlike ``rsl_bias``
    (the fixed APS011 table) the curve is whatever the measurements showed.
    """

    name = "level_bias"

    class Params(EffectParams):
        covariate: str = "rx_power_dbm"
        knots_dbm: list[float]
        values_m: list[float]

        @model_validator(mode="after")
        def _check(self):
            if len(self.knots_dbm) != len(self.values_m) or not self.knots_dbm:
                raise InvalidValueError("knots_dbm and values_m must be non-empty and of equal length")
            if np.any(np.diff(self.knots_dbm) <= 0):
                raise InvalidValueError("knots_dbm must be strictly increasing")
            return self

    def apply(self, links, device, rng=None, *, state=None):
        p = self.params
        x = np.asarray(link_covariate(links, device, p.covariate), float)
        if len(p.knots_dbm) == 1:
            off = np.where(np.isfinite(x), p.values_m[0], 0.0)
        else:
            off = hat_basis(x, np.asarray(p.knots_dbm)) @ np.asarray(p.values_m)
        return self.result(off)


@register_effect
class ConditionBias(RangeEffect):
    """A range offset per propagation condition (m); unlisted conditions get ``default_m``."""

    name = "condition_bias"

    class Params(EffectParams):
        per_condition_m: dict[str, float] = Field(default_factory=dict)
        default_m: float = 0.0

    def apply(self, links, device, rng=None, *, state=None):
        p = self.params
        cond = np.asarray(links.condition).astype(str)
        uniq, inv = np.unique(cond, return_inverse=True)
        vals = np.array([p.per_condition_m.get(u, p.default_m) for u in uniq], dtype=float)
        return self.result(vals[inv.reshape(-1)] if uniq.size else np.zeros(len(links)))


@register_effect
class TimeDrift(RangeEffect):
    """A linear drift of the range in time: ``offset = a + b * t`` (m, s).

    ``t`` is the time since the session start: ``session_start_s[session]`` when
    given, else the first ``time_s`` of that session in the batch.  Sessions in
    ``per_session`` use their own ``[a, b]``; others the pooled ``a_m``, ``b_m_per_s``.
    """

    name = "time_drift"

    class Params(EffectParams):
        a_m: float = 0.0
        b_m_per_s: float = 0.0
        per_session: dict[str, tuple[float, float]] = Field(default_factory=dict)
        session_start_s: dict[str, float] = Field(default_factory=dict)

    def apply(self, links, device, rng=None, *, state=None):
        p = self.params
        sess = np.asarray(links.session).astype(str)
        t = np.asarray(links.time_s, float)
        uniq, inv = np.unique(sess, return_inverse=True)
        inv = inv.reshape(-1)
        batch_start = np.full(uniq.size, np.nan)
        np.fmin.at(batch_start, inv, t)
        start = np.array([p.session_start_s.get(u, b) for u, b in zip(uniq, batch_start, strict=True)], float)
        ab = np.array([p.per_session.get(u, (p.a_m, p.b_m_per_s)) for u in uniq], float).reshape(-1, 2)
        rel = t - start[inv]
        off = np.where(np.isfinite(rel), ab[inv, 0] + ab[inv, 1] * np.nan_to_num(rel), 0.0)
        return self.result(off)


@register_effect
class AnchorPositionError(RangeEffect):
    """The true anchor sits at ``surveyed + delta``: ``offset = ||a + delta - t|| - ||a - t||``.

    ``per_anchor_m[id]`` is ``[dx, dy, dz]`` (m); ``dz`` may be null for 2-D data
    (then the vertical component is left alone).  Anchors not listed get 0.
    """

    name = "anchor_position_error"

    class Params(EffectParams):
        per_anchor_m: dict[str, tuple[float, float, float | None]] = Field(default_factory=dict)

    def apply(self, links, device, rng=None, *, state=None):
        ids = np.asarray(links.anchor_id).astype(str)
        uniq, inv = np.unique(ids, return_inverse=True)
        table = np.zeros((uniq.size, 3))
        for k, u in enumerate(uniq):
            d = self.params.per_anchor_m.get(u)
            if d is not None:
                table[k] = [0.0 if v is None else float(v) for v in d]
        delta = table[inv.reshape(-1)]
        a, t = np.asarray(links.anchor_pos_m, float), np.asarray(links.tag_pos_m, float)
        v = np.nan_to_num(a - t)
        off = np.linalg.norm(v + delta, axis=1) - np.linalg.norm(v, axis=1)
        return self.result(off)


#: time columns an effect may be a function of
TIME_COLUMNS = ("time_s", "time_in_session_s")
#: a time above this (1e8 s after 1970, i.e. March 1973) is a wall-clock (Unix) time: no session lasts years
WALL_CLOCK_S = 1e8


def time_anchors(params: Mapping[str, Any]) -> np.ndarray:
    """An effect's own times, from its parameters: a curve's ``knots``, a lookup's ``cuts``, a step's
    ``change`` times and ``default_change``, a drift's ``t_ref_s`` (s; meaningful when its covariate
    is a time column)."""
    vals = [*params.get("knots", ()), *params.get("cuts", ()), *(params.get("change") or {}).values()]
    if params.get("default_change") is not None:
        vals.append(params["default_change"])
    if params.get("mechanism") == "drift" and params.get("t_ref_s") is not None:
        vals.append(params["t_ref_s"])
    return np.asarray(vals, float)


def check_time_base(what: str, covariate: str | None, anchors, t) -> None:
    """Refuse an effect fitted on wall-clock times applied to relative times (and back).

    ``anchors``: the effect's own times (a drift's reference, a step's change times, a curve's
    knots, a lookup's cuts); ``t``: the links' values of ``covariate``.  An effect fitted on a
    recording's Unix ``time_s`` describes that recording's calendar, not a device: on simulated
    links (time from 0) it would add a drift of decades, or a step that never comes.
    """
    if covariate not in TIME_COLUMNS:
        return
    a = np.asarray(anchors, float)
    a = a[np.isfinite(a)]
    tt = np.asarray(t, float)
    tt = tt[np.isfinite(tt)]
    if a.size == 0 or tt.size == 0:
        return
    eff_abs, links_abs = bool(np.any(a > WALL_CLOCK_S)), bool(np.all(tt > WALL_CLOCK_S))
    if eff_abs != links_abs:
        which = "wall-clock (Unix) times" if eff_abs else "relative times"
        raise InvalidValueError(
            f"{what} of {covariate!r} was fitted on {which} ({float(a.min()):.6g} to {float(a.max()):.6g} s) but "
            f"the links' {covariate} span {float(tt.min()):.6g} to {float(tt.max()):.6g} s. An effect of one "
            "recording's calendar is not a device effect: refit it on time_in_session_s, or drop it from the model")


@register_effect
class TabulatedBias(RangeEffect):
    """A range offset tabulated over one covariate (m): a binned or per-level lookup.

    Numeric: ``cuts`` are bin edges and ``means_m`` has ``len(cuts) + 2`` values
    (``len(cuts) + 1`` bins, then the value for a NaN covariate).  Categorical:
    ``levels_m`` maps a level to its offset, ``default_m`` for unlisted levels.
    ``uwbml diagnose`` writes one for a flexible fit it could not attribute to a
    named effect (flagged ``"explained": "unexplained"``): it reproduces the
    measurement but says nothing about the mechanism.
    """

    name = "tabulated_bias"

    class Params(EffectParams):
        covariate: str
        kind: Literal["numeric", "categorical"]
        cuts: list[float] = Field(default_factory=list)
        means_m: list[float] = Field(default_factory=list)
        levels_m: dict[str, float] = Field(default_factory=dict)
        default_m: float = 0.0

        @model_validator(mode="after")
        def _check(self):
            if self.kind == "numeric" and len(self.means_m) != len(self.cuts) + 2:
                raise InvalidValueError(
                    f"numeric tabulated_bias needs len(means_m) == len(cuts) + 2, got {len(self.means_m)} "
                    f"and {len(self.cuts)}"
                )
            return self

    def apply(self, links, device, rng=None, *, state=None):
        p = self.params
        x = link_covariate(links, device, p.covariate)
        if p.kind == "categorical":
            keys = pd.Series(x).astype(str).to_numpy(object)
            uniq, inv = np.unique(keys, return_inverse=True)
            vals = np.array([p.levels_m.get(u, p.default_m) for u in uniq], float)
            return self.result(vals[inv.reshape(-1)] if uniq.size else np.zeros(len(links)))
        xv = pd.to_numeric(pd.Series(x), errors="coerce").to_numpy(float)
        cuts = np.asarray(p.cuts, float)
        check_time_base("tabulated_bias", p.covariate, time_anchors(p.model_dump()), xv)
        codes = np.searchsorted(cuts, np.nan_to_num(xv), side="right")
        codes[~np.isfinite(xv)] = cuts.size + 1
        return self.result(np.asarray(p.means_m, float)[codes])
