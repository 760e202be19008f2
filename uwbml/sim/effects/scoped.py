"""Scoped bias: one mechanism times one scope, the config form of every diagnosis hypothesis.

``uwbml diagnose`` searches a compositional hypothesis space (issue 13): a
*mechanism* -- how the range offset depends on a covariate -- times a *scope* --
which rows share its parameters.  This module is the registered simulator effect
that runs any such combination from plain parameters, so a diagnosis result is an
effects config that ``uwbml simulate`` and ``diagnose --model`` run unchanged, and
the pure functions the diagnosis fits with (:func:`mechanism_basis`,
:func:`scope_levels`), so the fitted prediction and the effect are the same code.

Mechanisms (the offset of a row is ``basis(row) . coefficients[level(row)]``):

========== ================================================ =====================
mechanism  basis (columns)                                  covariate
========== ================================================ =====================
offset     ``1``                                            --
scale      ``1, x`` (error linear in the distance)          ``true_distance_m``
drift      ``1, x - t_ref_s`` (linear in time)              a time column
step       ``1, [x >= change]`` (a change point)            a time column
smooth     piecewise-linear hat basis on ``knots``          any numeric column
level      the same, on a received-level column             ``rx_power_dbm`` ...
spatial    tensor hat basis on ``knots`` x ``knots_y``      ``tag_x_m``, ``tag_y_m``
========== ================================================ =====================

Hat bases are constant beyond the end knots; a row whose covariate is unknown
(NaN) gets a zero basis row (no offset from this effect).

Scopes: ``global`` (one coefficient vector, ``default``), a grouping column
(``anchor_id``, ``tag_id``, ``device``, ``session``, ``condition`` or any other
categorical column) with one vector per level in ``coefficients`` and
``default`` for unlisted levels, or ``region``: cells of a grid over the tag's
``(x, y)`` (``regions = {x_cuts, y_cuts}``; cell ``"r<i>_<j>"``; a box is the cell
``r1_1`` of its two cuts per axis) or inside / outside an axis-aligned ellipse
(``regions = {ellipse: [cx, cy, ax, ay]}``; ``"in"`` / ``"out"``); rows without a
position get ``default``.  A ``step`` also takes its change time per level
(``change``, else ``default_change``).  ``restrict = {column: [values]}`` limits the
effect to the rows whose ``column`` is one of ``values`` (the others get no offset):
an offset inside a box of the room seen by one anchor only is a ``region`` scope
restricted to that anchor.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

import numpy as np
import pandas as pd
from pydantic import Field, model_validator

from ...errors import InvalidValueError
from ...io.labels import as_labels
from .base import EffectParams, RangeEffect, register_effect
from .fitted import TIME_COLUMNS, check_time_base, hat_basis, link_covariate, time_anchors

__all__ = [
    "MECHANISMS",
    "GROUP_SCOPES",
    "ScopedBias",
    "mechanism_basis",
    "n_basis",
    "region_levels",
    "scope_levels",
]

#: mechanisms :class:`ScopedBias` evaluates
MECHANISMS = ("offset", "scale", "drift", "step", "smooth", "level", "spatial")
#: the standard grouping columns a scope can name (any other categorical column works too)
GROUP_SCOPES = ("anchor_id", "tag_id", "device", "session", "condition")


def n_basis(mechanism: str, knots=(), knots_y=()) -> int:
    """Number of basis columns (coefficients per level) of a mechanism."""
    if mechanism == "offset":
        return 1
    if mechanism in ("scale", "drift", "step"):
        return 2
    if mechanism in ("smooth", "level"):
        return len(knots)
    if mechanism == "spatial":
        return len(knots) * len(knots_y)
    raise InvalidValueError(f"unknown mechanism {mechanism!r}; expected one of {MECHANISMS}")


def _hat(x: np.ndarray, knots) -> np.ndarray:
    knots = np.asarray(knots, float)
    if knots.size == 1:
        return np.isfinite(x).astype(float)[:, None]
    return hat_basis(x, knots)


def mechanism_basis(
    mechanism: str,
    x: np.ndarray | None = None,
    *,
    y: np.ndarray | None = None,
    knots=(),
    knots_y=(),
    t_ref_s: float = 0.0,
    change: np.ndarray | float | None = None,
    n: int | None = None,
) -> np.ndarray:
    """Basis matrix of a mechanism, shape ``(n, n_basis)``.

    Parameters
    ----------
    mechanism : str
        One of :data:`MECHANISMS`.
    x : ndarray of shape (n,), optional
        The mechanism's covariate (distance in m for ``scale``: ``a + k d``, time in s for
        ``drift`` / ``step``, the curve's covariate, the tag's x in m for
        ``spatial``); not needed for ``offset``.
    y : ndarray of shape (n,), optional
        The tag's y (m), ``spatial`` only.
    knots, knots_y : sequence of float
        Hat-basis knots (strictly increasing).
    t_ref_s : float
        ``drift``: time at which the intercept applies (keeps the basis well
        conditioned for absolute time stamps).
    change : float or ndarray of shape (n,)
        ``step``: change time of each row (or one for all).
    n : int, optional
        Rows, when ``x`` is None (``offset``).

    Returns
    -------
    ndarray of shape (n, k)
        Rows with an unknown (NaN) covariate are zero.
    """
    if mechanism == "offset":
        rows = n if x is None else len(x)
        return np.ones((int(rows), 1))
    x = np.asarray(x, float)
    fin = np.isfinite(x)
    if mechanism == "scale":  # an antenna-delay-like intercept and a clock-offset-like slope
        return np.stack([fin.astype(float), np.where(fin, x, 0.0)], axis=1)
    if mechanism == "drift":
        return np.stack([fin.astype(float), np.where(fin, x - t_ref_s, 0.0)], axis=1)
    if mechanism == "step":
        c = np.broadcast_to(np.asarray(np.nan if change is None else change, float), x.shape)
        with np.errstate(invalid="ignore"):
            after = fin & np.isfinite(c) & (x >= c)
        return np.stack([fin.astype(float), after.astype(float)], axis=1)
    if mechanism in ("smooth", "level"):
        return _hat(x, knots)
    if mechanism == "spatial":
        bx = _hat(x, knots)
        by = _hat(np.asarray(y, float), knots_y)
        return (bx[:, :, None] * by[:, None, :]).reshape(len(x), -1)
    raise InvalidValueError(f"unknown mechanism {mechanism!r}; expected one of {MECHANISMS}")


def region_levels(tag_x: np.ndarray, tag_y: np.ndarray, x_cuts=(), y_cuts=(), ellipse=None) -> np.ndarray:
    """Region label of each tag position (``""`` where it is unknown).

    Grid cells ``"r<i>_<j>"`` of ``x_cuts`` x ``y_cuts`` (``x_cuts[i-1] <= x < x_cuts[i]``),
    or, with ``ellipse = [cx, cy, ax, ay]`` (centre and half-axes, m), ``"in"`` / ``"out"``
    of that axis-aligned ellipse.
    """
    tx, ty = np.asarray(tag_x, float), np.asarray(tag_y, float)
    if ellipse is not None:
        cx, cy, ax, ay = (float(v) for v in ellipse)
        with np.errstate(invalid="ignore"):
            inside = ((tx - cx) / ax) ** 2 + ((ty - cy) / ay) ** 2 <= 1.0
        lab = np.where(inside, "in", "out").astype(object)
    else:
        i = np.searchsorted(np.asarray(x_cuts, float), np.nan_to_num(tx), side="right")
        j = np.searchsorted(np.asarray(y_cuts, float), np.nan_to_num(ty), side="right")
        # one label string per grid cell, shared by its rows (not one string per row: 1e6 rows)
        cell = i * (len(y_cuts) + 1) + j
        uniq, inv = np.unique(cell, return_inverse=True)
        names = np.array([f"r{c // (len(y_cuts) + 1)}_{c % (len(y_cuts) + 1)}" for c in uniq.tolist()], dtype=object)
        lab = names[inv.reshape(-1)] if uniq.size else np.zeros(0, dtype=object)
    lab[~(np.isfinite(tx) & np.isfinite(ty))] = ""
    return lab


def scope_levels(scope: str, values=None, *, tag_x=None, tag_y=None, regions: Mapping | None = None,
                 n: int | None = None) -> np.ndarray:
    """Level label (str) of each row under ``scope``.

    ``global``: ``""`` for every row; ``region``: :func:`region_levels`; otherwise
    the grouping column's values as strings (``values``).
    """
    if scope == "global":
        rows = n if values is None and tag_x is None else len(values if values is not None else tag_x)
        return np.full(int(rows), "", dtype=object)
    if scope == "region":
        if regions is None:
            raise InvalidValueError("scope 'region' needs regions = {x_cuts: [...], y_cuts: [...]} or {ellipse: [cx, cy, ax, ay]}")
        return region_levels(tag_x, tag_y, regions.get("x_cuts", ()), regions.get("y_cuts", ()), regions.get("ellipse"))
    return as_labels(values)  # astype(str), one string per distinct level


def _lookup(levels: np.ndarray, table: Mapping[str, object], default):
    """Per-row value of ``table[level]`` (``default`` for unlisted levels), via the unique levels."""
    codes, uniq = pd.factorize(pd.Series(levels, dtype=object).astype(str), sort=True)  # no fixed-width copy
    vals = [table.get(u, default) for u in uniq]
    return vals, codes.astype(np.intp)


@register_effect
class ScopedBias(RangeEffect):
    """A range offset of one mechanism with one scope (see the module docstring).

    ``offset = basis(row) . coefficients[level(row)]`` (m), ``default`` for
    levels not listed (and the only vector of a ``global`` scope).
    """

    name = "scoped_bias"

    class Params(EffectParams):
        mechanism: Literal["offset", "scale", "drift", "step", "smooth", "level", "spatial"]
        scope: str = "global"
        covariate: str | None = None  # spatial: the tag's x column (default tag_x_m)
        covariate_y: str = "tag_y_m"
        knots: list[float] = Field(default_factory=list)
        knots_y: list[float] = Field(default_factory=list)
        t_ref_s: float = 0.0
        regions: dict[str, list[float]] | None = None
        coefficients: dict[str, list[float]] = Field(default_factory=dict)
        default: list[float]
        change: dict[str, float] = Field(default_factory=dict)
        default_change: float | None = None
        restrict: dict[str, list[str]] | None = None

        @model_validator(mode="after")
        def _check(self):
            m = self.mechanism
            if m in ("scale", "drift", "step", "smooth", "level") and not self.covariate:
                raise InvalidValueError(f"mechanism {m!r} needs a covariate")
            if m in ("smooth", "level", "spatial"):
                for name, kn in (("knots", self.knots), ("knots_y", self.knots_y if m == "spatial" else [0.0])):
                    if not kn or np.any(np.diff(kn) <= 0):
                        raise InvalidValueError(f"{name} must be non-empty and strictly increasing for mechanism {m!r}")
            k = n_basis(m, self.knots, self.knots_y)
            if len(self.default) != k:
                raise InvalidValueError(f"default has {len(self.default)} coefficients, mechanism {m!r} needs {k}")
            bad = [lv for lv, c in self.coefficients.items() if len(c) != k]
            if bad:
                raise InvalidValueError(f"coefficients of level(s) {bad[:5]} do not have {k} values")
            if self.scope == "region" and not self.regions:
                raise InvalidValueError("scope 'region' needs regions = {x_cuts: [...], y_cuts: [...]} or {ellipse: [cx, cy, ax, ay]}")
            ell = (self.regions or {}).get("ellipse")
            if ell is not None and (len(ell) != 4 or min(ell[2], ell[3]) <= 0):
                raise InvalidValueError("regions.ellipse must be [cx, cy, ax, ay] with positive half-axes")
            return self

    def apply(self, links, device, rng=None, *, state=None):
        p = self.params
        n = len(links)

        def cov(name):
            return np.asarray(link_covariate(links, device, name))

        if p.scope == "global":
            levels = np.full(n, "", dtype=object)
        elif p.scope == "region":
            levels = scope_levels("region", tag_x=cov("tag_x_m").astype(float), tag_y=cov("tag_y_m").astype(float),
                                  regions=p.regions)
        else:
            levels = scope_levels(p.scope, cov(p.scope))
        coef_vals, inv = _lookup(levels, p.coefficients, p.default)
        coef = np.asarray(coef_vals, float).reshape(len(coef_vals), -1)[inv]
        x = None if p.mechanism == "offset" else cov(p.covariate or "tag_x_m").astype(float)
        if x is not None and p.covariate in TIME_COLUMNS:
            check_time_base(f"scoped_bias {p.mechanism}", p.covariate, time_anchors(p.model_dump()), x)
        change = None
        if p.mechanism == "step":
            ch, cinv = _lookup(levels, p.change, np.nan if p.default_change is None else p.default_change)
            change = np.asarray(ch, float)[cinv]
        basis = mechanism_basis(
            p.mechanism, x, y=None if p.mechanism != "spatial" else cov(p.covariate_y).astype(float),
            knots=p.knots, knots_y=p.knots_y, t_ref_s=p.t_ref_s, change=change, n=n,
        )
        off = np.einsum("nk,nk->n", basis, coef)
        for col, allowed in (p.restrict or {}).items():
            off = np.where(np.isin(cov(col).astype(str), [str(v) for v in allowed]), off, 0.0)
        return self.result(off)
