"""The compositional hypothesis space of the diagnosis: mechanisms x scopes (issue 13, item 2).

A :class:`Hypothesis` says *how* a range offset depends on the data (the
mechanism: constant offset, range scale, linear drift, change point, smooth
1-D curve, level curve, smooth 2-D field over the tag position, anchor position
error, ground two-ray) and *which rows share its parameters* (the scope:
global, per anchor, tag, device, session, condition, any other categorical
column, or a region of the room).  Every linear combination is the registered
simulator effect :class:`uwbml.sim.effects.ScopedBias` (anchor position error and
ground two-ray keep their own registered effects), and the fit uses that effect's
basis functions, so the fitted prediction and the written model are the same code.

Fitting (:func:`fit_hypothesis`), all vectorised over rows and levels:

* linear mechanisms: the pooled coefficients by ridge-stabilised least squares,
  then one vector per level, shrunk towards the pooled one with the weight of
  :data:`SHRINK_ROWS` pseudo-rows (a level seen in a handful of rows cannot chase
  noise; a level never seen in training gets the pooled vector); hat bases carry
  a second-difference smoothness penalty (:data:`SMOOTH_LAMBDA`);
* ``step``: per level, the change time that minimises the two-segment squared
  error (a cumulative-sum scan over every split, each segment at least
  :data:`STEP_MIN_FRACTION` of the level's rows), then linear;
* ``anchor_position``: per anchor, Gauss-Newton on the exact range offset;
* ``two_ray``: the reflection coefficient on :data:`GROUND_GAMMAS`, amplitude linear.

The region scans of ``offset@region`` are in :mod:`uwbml.diagnosis.regions`; cross-validation
and selection of the hypotheses (:func:`~uwbml.diagnosis.selection.cross_validate`,
:func:`~uwbml.diagnosis.selection.select`, :func:`~uwbml.diagnosis.selection.encompassing_test`)
in :mod:`uwbml.diagnosis.selection`.
"""

from __future__ import annotations

import copy
import hashlib
from collections import OrderedDict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from uwbml.channel.ground import ground_excess_delay_s
from uwbml.io.labels import as_labels
from uwbml.sim.effects.ground import gaussian_pulse_sigma_s, leading_edge_shift_s
from uwbml.sim.effects.scoped import GROUP_SCOPES, mechanism_basis, n_basis, scope_levels

from .regions import (
    REGION_BINS,
    REGION_MIN_ROWS,
    box_scan,
    ellipse_scan,
    in_ellipse,
    inside_box,
    refine_box,
    refine_ellipse,
    two_mean_gain,
)

__all__ = [
    "Design",
    "REGION_BINS",
    "REGION_MIN_ROWS",
    "region_inside",
    "Hypothesis",
    "MECHANISM_NAMES",
    "SIMULATOR_COVARIATES",
    "Combination",
    "enumerate_hypotheses",
    "fit_region",
    "fit_hypothesis",
    "predict_hypothesis",
    "hypothesis_spec",
    "n_params",
    "scan_change_points",
]

C_M_S = 299_792_458.0
#: every mechanism name a step can carry
MECHANISM_NAMES = ("offset", "scale", "drift", "step", "smooth", "level", "spatial", "anchor_position", "two_ray")
#: covariates the simulator computes for any link (a curve of one of them is a runnable simulator effect)
SIMULATOR_COVARIATES = frozenset({
    "true_distance_m", "horizontal_distance_m", "height_diff_m", "azimuth_deg", "elevation_deg", "power_diff_db",
    "time_s", "time_in_session_s", "rx_power_dbm", "fp_power_dbm", "anchor_x_m", "anchor_y_m", "anchor_z_m",
    "tag_x_m", "tag_y_m", "tag_z_m", "simulated_error_m",
})
#: time covariates of drift and step
TIME_COVARIATES = ("time_s", "time_in_session_s")
#: level covariates of the level curve
LEVEL_COVARIATES = ("rx_power_dbm", "fp_power_dbm")
#: pseudo-rows of the shrinkage of a level's coefficients towards the pooled ones (a level of a
#: handful of rows is pulled towards the pooled fit; one of 100 rows moves by 2 %)
SHRINK_ROWS = 2.0
#: second-difference penalty of hat-basis curves, relative to the mean diagonal of the Gram matrix
SMOOTH_LAMBDA = 0.02
#: ridge added to every solve, relative to the mean diagonal (numerical stability only)
RIDGE = 1e-8
#: knots of a smooth 1-D curve / a level curve / each axis of a spatial field
SMOOTH_KNOTS, LEVEL_KNOTS, SPATIAL_KNOTS, SPATIAL_FINE_KNOTS = 16, 10, 5, 10
#: the coarse variant of every curve (a covariate with a few values per held-out group, such as one
#: received level per static geometry, is interpolated better with fewer knots)
COARSE_KNOTS = 5
#: row subsets (all anchors / one anchor) whose best coarse region is refined
REGION_REFINED = 2
#: the least share of a level's rows on each side of a change point
STEP_MIN_FRACTION = 0.04
#: reflection-coefficient grid of the ground two-ray fit
GROUND_GAMMAS = (-0.9, -0.7, -0.5, -0.3, 0.3, 0.5, 0.7, 0.9)
#: Gauss-Newton iterations of the anchor-position fit
ANCHOR_GN_ITERATIONS = 4
#: most levels a grouping column may have to be a scope
MAX_LEVELS = 64
_GENERIC_PULSE = (6.4896e9, gaussian_pulse_sigma_s(499.2e6, 3.0))


# ---- the prepared data --------------------------------------------------------------------


#: bytes of covariate-only bases a :class:`Design` keeps (least recently used evicted first)
BASIS_CACHE_BYTES = 64 * 2**20


class Design:
    """Covariate arrays and scope codes of the rows a diagnosis fits (built once per loop).

    Parameters
    ----------
    covariates : pandas.DataFrame
        One row per measurement, index ``0..n-1``
        (:func:`uwbml.diagnosis.model.model_covariates`: scalar columns, derived
        geometry, ``diag.*``, ``time_in_session_s``).
    """

    def __init__(self, covariates: pd.DataFrame):
        idx = covariates.index
        plain = isinstance(idx, pd.RangeIndex) and idx.start == 0 and idx.step == 1
        # read only: the caller's covariates frame is used as is when indexed 0..n-1 (no copy)
        self.frame = covariates if plain else covariates.reset_index(drop=True)
        self.n = len(self.frame)
        self._num: dict[str, np.ndarray] = {}
        self._codes: dict[str, tuple[np.ndarray, list[str]]] = {}
        self._shifts: dict[float, np.ndarray] = {}
        self._cache: OrderedDict[tuple, np.ndarray] = OrderedDict()
        self._cache_bytes = 0
        #: fitted parameters by (hypothesis, rows, residual on those rows): see :func:`fit_hypothesis`
        self._fits: OrderedDict[tuple, dict[str, Any]] = OrderedDict()
        tx, ty = self.num("tag_x_m"), self.num("tag_y_m")
        ok = np.isfinite(tx) & np.isfinite(ty)
        #: whether the tag positions vary enough in both axes for the spatial and region mechanisms
        self.positions = bool(ok.sum() >= 100 and np.ptp(tx[ok]) > 0 and np.ptp(ty[ok]) > 0) if ok.any() else False

    def cached(self, key, compute):
        """``compute()`` once per ``key`` (the covariate-only bases of the hypotheses).

        The cache keeps the most recently used bases up to :data:`BASIS_CACHE_BYTES`
        (least recently used first out), so memory stays bounded on large data (issue 16:
        a basis per hypothesis at 1e6 rows is tens of MB); an evicted basis is recomputed,
        identically, when asked again.
        """
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        value = np.asarray(compute(), np.float64)
        self._cache[key] = value
        self._cache_bytes += value.nbytes
        while self._cache_bytes > BASIS_CACHE_BYTES and len(self._cache) > 1:
            _, old = self._cache.popitem(last=False)
            self._cache_bytes -= old.nbytes
        return value

    def has(self, name: str) -> bool:
        return name in self.frame.columns and self.frame[name].notna().any()

    def num(self, name: str) -> np.ndarray:
        """A numeric covariate (NaN where unknown or absent)."""
        if name not in self._num:
            col = self.frame[name] if name in self.frame.columns else pd.Series(np.nan, index=self.frame.index)
            self._num[name] = pd.to_numeric(col, errors="coerce").to_numpy(float)
        return self._num[name]

    def levels(self, scope: str) -> np.ndarray:
        """Level label of every row under a grouping ``scope`` (``global``: one level)."""
        if scope in ("global", "region"):
            return np.full(self.n, "", dtype=object)
        return scope_levels(scope, self.frame[scope])  # the column itself: no str per row

    def codes(self, scope: str) -> tuple[np.ndarray, list[str]]:
        """Integer level code per row and the level labels."""
        if scope not in self._codes:
            c, u = pd.factorize(pd.Series(self.levels(scope)), sort=True)
            self._codes[scope] = (c.astype(np.int64), [str(x) for x in u])
        return self._codes[scope]

    def constant_within(self, name: str, scope: str) -> bool:
        """Whether numeric covariate ``name`` takes one value per level of ``scope`` (a function of it)."""
        x = self.num(name)
        ok = np.isfinite(x)
        if not ok.any():
            return False
        c, _ = self.codes(scope)
        s = pd.Series(x[ok]).groupby(c[ok])
        return bool((s.max() - s.min()).max() <= 1e-9 * max(1.0, float(np.nanmax(np.abs(x)))))

    def n_levels(self, scope: str) -> int:
        return len(self.codes(scope)[1])

    def ground_shift_m(self, gamma: float) -> np.ndarray:
        """``c`` times the two-ray leading-edge shift for reflection coefficient ``gamma`` (0 without heights)."""
        if gamma not in self._shifts:
            self._shifts[gamma] = _ground_shift_m(self, gamma)
        return self._shifts[gamma]


def _pulse(device: str) -> tuple[float, float]:
    try:
        from uwbml.devices import get_device

        dev = get_device(device)
        return float(dev.centre_freq_hz), gaussian_pulse_sigma_s(dev.pulse_bandwidth_hz, dev.bandwidth_definition_db)
    except Exception:  # unknown / missing device: the generic 500 MHz pulse
        return _GENERIC_PULSE


def _ground_shift_m(d: Design, gamma: float) -> np.ndarray:
    ha, ht, dh = d.num("anchor_z_m"), d.num("tag_z_m"), d.num("horizontal_distance_m")
    ok = np.isfinite(ha) & np.isfinite(ht) & np.isfinite(dh) & (ha > 0) & (ht > 0)
    out = np.zeros(d.n)
    dev_col = as_labels(d.frame["device"]) if "device" in d.frame.columns else np.full(d.n, "")
    for dev in np.unique(dev_col[ok]):  # one pulse per device (a few), rows vectorised
        r = ok & (dev_col == dev)
        fc, sigma = _pulse(str(dev))
        delay = ground_excess_delay_s(dh[r], ha[r], ht[r])
        amp = gamma * np.hypot(dh[r], ha[r] - ht[r]) / np.hypot(dh[r], ha[r] + ht[r])
        shift, _ = leading_edge_shift_s(delay, amp, centre_freq_hz=fc, pulse_sigma_s=sigma, samples_per_sigma=10)
        out[r] = C_M_S * shift
    return out


# ---- hypotheses ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Hypothesis:
    """One mechanism with one scope (and its data-derived settings such as knots).

    Attributes
    ----------
    mechanism : str
        One of :data:`MECHANISM_NAMES`.
    scope : str
        ``global``, ``region`` or a categorical column.
    covariate : str or None
        The mechanism's covariate (``spatial``: ``tag_x_m``; ``tag_y_m`` is implied).
    settings : tuple of (str, value)
        ``knots``, ``knots_y``, ``t_ref_s`` (hashable form).  A ``region`` scope is a box of
        the tag's (x, y) fitted with the offset (:func:`fit_box`).
    """

    mechanism: str
    scope: str = "global"
    covariate: str | None = None
    settings: tuple = ()

    @property
    def key(self) -> str:
        cov = f"({self.covariate})" if self.covariate and self.mechanism not in ("spatial", "anchor_position") else ""
        if self.mechanism == "spatial" and len(self.get("knots", ())) > SPATIAL_KNOTS:
            cov = "(fine)"
        elif self.mechanism in ("smooth", "level") and len(self.get("knots", ())) <= COARSE_KNOTS:
            cov = f"({self.covariate}, coarse)"
        return f"{self.mechanism}{cov}@{self.scope}"

    @property
    def covariates(self) -> list[str]:
        """Covariates the hypothesis reads (for reports)."""
        if self.mechanism == "spatial":
            out = ["tag_x_m", "tag_y_m"]
        elif self.mechanism == "anchor_position":
            out = ["anchor_id", "azimuth_deg"]
        elif self.mechanism == "two_ray":
            out = ["anchor_z_m", "tag_z_m", "horizontal_distance_m"]
        elif self.covariate:
            out = [self.covariate]
        else:
            out = []
        if self.scope not in ("global", "region") and self.scope not in out and self.mechanism != "anchor_position":
            out.append(self.scope)
        if self.scope == "region":
            out += [c for c in ("tag_x_m", "tag_y_m") if c not in out]
        return out

    def get(self, name: str, default=None):
        return dict(self.settings).get(name, default)

    @property
    def linear(self) -> bool:
        return self.mechanism in ("offset", "scale", "drift", "step", "smooth", "level", "spatial")

    def n_basis(self) -> int:
        if not self.linear:
            return 3 if self.mechanism == "anchor_position" else 1
        return n_basis(self.mechanism, self.get("knots", ()), self.get("knots_y", ()))

    def basis(self, d: Design, change: np.ndarray | None = None, rows: np.ndarray | None = None) -> np.ndarray:
        """The :func:`mechanism_basis` of the rows ``rows`` of ``d`` (all rows by default).

        A step's basis depends on its change times (``change``, one per selected row) and is
        computed each time; every other basis depends on the covariates only and is computed
        once per design (:meth:`Design.cached`), unless the whole basis would take more than a
        quarter of :data:`BASIS_CACHE_BYTES`: then the rows asked for are computed each time
        (a basis is row by row, so the values are the same; memory stays bounded at 1e6 rows).
        """
        if self.mechanism == "step":
            x = d.num(self.covariate)
            x = x if rows is None else x[rows]
            return mechanism_basis("step", x, change=change, n=len(x))

        def compute(sel=slice(None)):
            x = None if self.mechanism == "offset" else d.num(self.covariate)[sel]
            y = d.num("tag_y_m")[sel] if self.mechanism == "spatial" else None
            n = d.n if isinstance(sel, slice) else len(sel)
            return mechanism_basis(self.mechanism, x, y=y, knots=self.get("knots", ()),
                                   knots_y=self.get("knots_y", ()), t_ref_s=self.get("t_ref_s", 0.0), n=n)

        key = ("basis", self.mechanism, self.covariate, self.settings)
        if rows is not None and key not in d._cache and 8 * d.n * self.n_basis() > BASIS_CACHE_BYTES // 4:
            return np.asarray(compute(np.asarray(rows)), np.float64)
        B = d.cached(key, compute)
        return B if rows is None else B[rows]

    def codes(self, d: Design) -> tuple[np.ndarray, list[str]]:
        """Level code of every row of ``d`` under this hypothesis' scope, and the labels."""
        return d.codes(self.scope)

    def to_json(self) -> dict[str, Any]:
        return {"mechanism": self.mechanism, "scope": self.scope, "covariates": self.covariates, "key": self.key}


@dataclass(frozen=True)
class Combination:
    """Two (or more) hypotheses added together, scored jointly (the loop's one-step lookahead).

    A greedy search that adds one hypothesis at a time prefers, for two effects at
    once, a single finer-scoped hypothesis that contains both (per-anchor level
    curves for a per-anchor offset plus a level curve).  Scoring combinations of
    simpler hypotheses beside the singles lets the parsimony rule prefer the pair.
    """

    parts: tuple[Hypothesis, ...]

    @property
    def key(self) -> str:
        return " + ".join(h.key for h in self.parts)

    @property
    def mechanism(self) -> str:
        return " + ".join(h.mechanism for h in self.parts)

    @property
    def scope(self) -> str:
        return " + ".join(h.scope for h in self.parts)

    @property
    def covariates(self) -> list[str]:
        return list(dict.fromkeys(c for h in self.parts for c in h.covariates))

    def to_json(self) -> dict[str, Any]:
        return {"mechanism": self.mechanism, "scope": self.scope, "covariates": self.covariates, "key": self.key,
                "parts": [h.key for h in self.parts]}


def _knots(x: np.ndarray, k: int) -> list[float]:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return []
    return np.unique(np.quantile(x, np.linspace(0, 1, k))).tolist()


def _scopes(d: Design) -> list[str]:
    out = ["global"]
    for s in GROUP_SCOPES:
        if d.has(s) and 2 <= d.n_levels(s) <= MAX_LEVELS:
            out.append(s)
    return out


def enumerate_hypotheses(
    d: Design,
    *,
    smooth: Iterable[tuple[str, str]] = (),
    tabulated: Iterable[str] = (),
) -> list[Hypothesis]:
    """Every hypothesis of the space that the data can support.

    Parameters
    ----------
    d : Design
    smooth : iterable of (covariate, scope)
        Smooth 1-D curves to add (numeric covariates the structure search found).
    tabulated : iterable of str
        Further categorical columns to try as scopes of a constant offset.

    Returns
    -------
    list of Hypothesis
        ``offset`` and ``scale`` at every scope; ``drift`` and ``step`` in each
        time covariate at every scope (``step`` per session uses the time in
        session); ``level`` in each level covariate at global, device, anchor and
        condition scope; ``spatial`` global and per anchor; ``anchor_position``;
        ``two_ray``; the requested smooth curves and tabulated offsets.
    """
    scopes = _scopes(d)
    H = Hypothesis

    hyps: list[Hypothesis] = [H("offset", s) for s in scopes]
    if np.isfinite(d.num("true_distance_m")).any() and np.nanstd(d.num("true_distance_m")) > 0:
        hyps += [H("scale", s, "true_distance_m") for s in scopes]
    multi = d.has("session") and d.n_levels("session") >= 2
    times = [t for t in TIME_COVARIATES if d.has(t) and np.nanstd(d.num(t)) > 0 and (t == "time_s" or multi)]
    for t in times:
        ref = float(np.nanmin(d.num(t)))
        for s in scopes:
            if s == "session" and t == "time_s" and "time_in_session_s" in times:
                continue  # per session, the time in session is the same drift with a readable intercept
            hyps.append(H("drift", s, t, (("t_ref_s", ref),)))
            if not (s == "session" and t == "time_s"):
                hyps.append(H("step", s, t))
    for lv in LEVEL_COVARIATES:
        x = d.num(lv)
        if np.isfinite(x).sum() > 4 * LEVEL_KNOTS and np.unique(x[np.isfinite(x)]).size > LEVEL_KNOTS:
            kn = tuple(_knots(x, LEVEL_KNOTS))
            coarse = tuple(_knots(x, COARSE_KNOTS))
            for s in scopes:
                if s in ("global", "device", "anchor_id", "condition"):
                    hyps.append(H("level", s, lv, (("knots", kn),)))
                    if len(coarse) < len(kn):  # fewer knots interpolate better between a few levels
                        hyps.append(H("level", s, lv, (("knots", coarse),)))
    tx, ty = d.num("tag_x_m"), d.num("tag_y_m")
    if d.positions:
        hyps.append(Hypothesis("offset", "region"))  # an offset inside a fitted box of the room
        kn = (("knots", tuple(_knots(tx, SPATIAL_KNOTS))), ("knots_y", tuple(_knots(ty, SPATIAL_KNOTS))))
        for s in ("global", "anchor_id"):
            if s in scopes:
                hyps.append(Hypothesis("spatial", s, "tag_x_m", kn))
        # a finer field for narrow features (bumps a tenth of the room wide), global only
        fine = (("knots", tuple(_knots(tx, SPATIAL_FINE_KNOTS))), ("knots_y", tuple(_knots(ty, SPATIAL_FINE_KNOTS))))
        if len(fine[0][1]) > SPATIAL_KNOTS and len(fine[1][1]) > SPATIAL_KNOTS:
            hyps.append(Hypothesis("spatial", "global", "tag_x_m", fine))
    if "anchor_id" in d.frame.columns and (np.isfinite(tx) & np.isfinite(d.num("anchor_x_m"))).any():
        hyps.append(Hypothesis("anchor_position", "anchor_id"))
    if (np.isfinite(d.num("anchor_z_m")) & np.isfinite(d.num("tag_z_m"))).any():
        if any(np.any(d.ground_shift_m(g) != 0) for g in (GROUND_GAMMAS[0],)):
            hyps.append(Hypothesis("two_ray", "global"))
    if d.has("simulated_error_m") and np.nanstd(d.num("simulated_error_m")) > 0:
        # the loop from the simulator: how the simulator's own predicted error must be scaled or bent
        kn = (("knots", tuple(_knots(d.num("simulated_error_m"), SMOOTH_KNOTS))),)
        for s in scopes:
            if s in ("global", "condition", "device", "anchor_id"):
                hyps.append(H("scale", s, "simulated_error_m"))
                hyps.append(H("smooth", s, "simulated_error_m", kn))
    seen = {h.key for h in hyps}
    for cov, scope in smooth:
        x = d.num(cov)
        if cov in ("tag_x_m", "tag_y_m") and d.positions:
            continue  # a function of the tag's position is the spatial field's (2-D) job
        if np.unique(x[np.isfinite(x)]).size <= 2 or any(d.constant_within(cov, s) for s in scopes if s != "global"):
            continue  # a covariate fixed by a scope's level (an anchor's height): offset@scope contains its curves
        mech = "level" if cov in LEVEL_COVARIATES else "smooth"  # a curve in a received level is the level mechanism
        for k in (LEVEL_KNOTS if mech == "level" else SMOOTH_KNOTS, COARSE_KNOTS):
            h = H(mech, scope, cov, (("knots", tuple(_knots(x, k))),))
            if h.key not in seen and (scope in scopes or (d.has(scope) and 2 <= d.n_levels(scope) <= MAX_LEVELS)):
                hyps.append(h)
                seen.add(h.key)
    for col in tabulated:
        h = Hypothesis("offset", col)
        if h.key not in seen and d.has(col) and 2 <= d.n_levels(col) <= MAX_LEVELS:
            hyps.append(h)
            seen.add(h.key)
    return hyps


# ---- fitting ------------------------------------------------------------------------------


def _diff_penalty(k: int) -> np.ndarray:
    if k < 3:
        return np.zeros((k, k))
    D = np.diff(np.eye(k), n=2, axis=0)
    return D.T @ D


def _penalty(h: Hypothesis) -> np.ndarray:
    if h.mechanism in ("smooth", "level"):
        return _diff_penalty(h.n_basis())
    if h.mechanism == "spatial":
        kx, ky = len(h.get("knots", ())), len(h.get("knots_y", ()))
        return np.kron(_diff_penalty(kx), np.eye(ky)) + np.kron(np.eye(kx), _diff_penalty(ky))
    return np.zeros((h.n_basis(), h.n_basis()))


def _solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    k = A.shape[-1]
    scale = np.trace(A, axis1=-2, axis2=-1) / k
    scale = np.where(scale > 0, scale, 1.0)
    eye = np.eye(k) * (RIDGE * np.asarray(scale)[..., None, None] if np.ndim(scale) else RIDGE * scale)
    return np.linalg.solve(A + eye, b[..., None])[..., 0]


def _level_grams(B: np.ndarray, y: np.ndarray, codes: np.ndarray, n_levels: int):
    """Per-level Gram matrices ``B_l' B_l`` (L, k, k) and ``B_l' y_l`` (L, k): one weighted
    ``bincount`` per matrix entry for small bases, a level-expanded product for large ones."""
    nt, k = B.shape
    if k * (k + 1) // 2 <= 2 * n_levels or k <= 3:
        GL = np.empty((n_levels, k, k))
        for a in range(k):  # k (k + 1) / 2 entries (k <= a few), each vectorised over the rows
            for b in range(a, k):
                GL[:, a, b] = GL[:, b, a] = np.bincount(codes, B[:, a] * B[:, b], minlength=n_levels)
        bL = np.stack([np.bincount(codes, B[:, a] * y, minlength=n_levels) for a in range(k)], axis=1)
        return GL, bL
    X = np.zeros((nt, n_levels, k))
    X[np.arange(nt), codes] = B
    X = X.reshape(nt, n_levels * k)
    return (X.T @ B).reshape(n_levels, k, k), (X.T @ y).reshape(n_levels, k)


def grouped_fit(
    B: np.ndarray, y: np.ndarray, codes: np.ndarray, n_levels: int, idx: np.ndarray, *,
    penalty: np.ndarray | None = None, shrink_rows: float = SHRINK_ROWS, prior: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pooled and per-level least squares of ``y`` on basis ``B`` over rows ``idx``.

    Per level ``l``: ``(G_l + w G / n + lam P) beta_l = B_l' y_l + w G beta_0 / n``
    with ``G`` the pooled Gram matrix, ``w = shrink_rows`` and ``beta_0`` the
    pooled solution (or ``prior``): the level's estimate is pulled towards the
    pooled one with the weight of ``w`` average rows.

    Returns
    -------
    beta0 : ndarray of shape (k,)
    betas : ndarray of shape (n_levels, k)
        Levels without training rows get ``beta0``.
    counts : ndarray of shape (n_levels,)
    """
    Bt, yt, ct = B[idx], y[idx], codes[idx]
    nt, k = Bt.shape
    G = Bt.T @ Bt
    lam = SMOOTH_LAMBDA * np.trace(G) / k if penalty is not None else 0.0
    P = np.zeros((k, k)) if penalty is None else penalty
    beta0 = _solve(G + lam * P, Bt.T @ yt) if prior is None else np.asarray(prior, float)
    counts = np.bincount(ct, minlength=n_levels)
    if n_levels == 1:
        return beta0, beta0[None, :].copy(), counts
    GL, bL = _level_grams(Bt, yt, ct, n_levels)
    pri = (shrink_rows / max(nt, 1)) * G
    lamL = SMOOTH_LAMBDA * np.trace(GL, axis1=1, axis2=2) / k if penalty is not None else np.zeros(n_levels)
    A = GL + pri[None] + lamL[:, None, None] * P[None]
    betas = _solve(A, bL + (pri @ beta0)[None, :])
    betas[counts == 0] = beta0
    return beta0, betas, counts


def scan_change_points(t: np.ndarray, y: np.ndarray, codes: np.ndarray, n_levels: int, idx: np.ndarray,
                       order: np.ndarray | None = None) -> np.ndarray:
    """Per level, the change time minimising the two-segment squared error over rows ``idx``.

    Every split between two distinct consecutive times of a level is scored at once
    (cumulative sums over the rows sorted by level and time); each segment keeps at
    least :data:`STEP_MIN_FRACTION` of the level's rows (and 5).  The change time is
    the midpoint between the last time before and the first after the split.  NaN
    for levels too small to split.  ``order``: the rows of ``idx`` with a finite time, already
    sorted by level and time (reused across residuals).
    """
    if order is None:
        ok = idx[np.isfinite(t[idx])]
        order = ok[np.lexsort((t[ok], codes[ok]))]
    out = np.full(n_levels, np.nan)
    if order.size < 2:
        return out
    ts, ys, cs = t[order], y[order], codes[order]
    starts = np.searchsorted(cs, np.arange(n_levels), side="left")
    ends = np.searchsorted(cs, np.arange(n_levels), side="right")
    m = np.maximum(np.ceil(STEP_MIN_FRACTION * (ends - starts)), 5).astype(np.int64)
    cum = np.concatenate([[0.0], np.cumsum(ys)])
    p = np.arange(1, ts.size)  # split before row p (p = first row after the change)
    lev = cs[p]
    nl = p - starts[lev]
    nr = ends[lev] - p
    valid = (cs[p - 1] == lev) & (ts[p] > ts[p - 1]) & (nl >= m[lev]) & (nr >= m[lev])
    if not valid.any():
        return out
    p, lev, nl, nr = p[valid], lev[valid], nl[valid].astype(float), nr[valid].astype(float)
    sl = cum[p] - cum[starts[lev]]
    sr = cum[ends[lev]] - cum[p]
    gain = sl**2 / nl + sr**2 / nr
    best = np.lexsort((-gain, lev))  # per level, the largest gain first
    first = best[np.searchsorted(lev[best], np.unique(lev))]
    out[lev[first]] = 0.5 * (ts[p[first] - 1] + ts[p[first]])
    return out


def fit_region(d: Design, y: np.ndarray, idx: np.ndarray) -> dict[str, Any]:
    """The ``offset@region`` fit: a constant offset inside a region of the tag's (x, y) -- an
    axis-aligned box or ellipse -- for all anchors or for one anchor only, whichever lowers the
    squared error most.

    Boxes: a coarse scan of every box on a :data:`REGION_BINS`-quantile grid (summed-area
    tables), then each edge moved to the best split between the rows' own coordinates.
    Ellipses: :func:`ellipse_scan`.  Both are tried for the pooled rows and for each
    anchor's rows.  Returns ``{"shape": "box" | "ellipse", "box": [x0, x1, y0, y1] or
    "ellipse": [cx, cy, ax, ay], "anchor": id or None, "inside": m, "outside": m}``.
    """
    x, yy = d.num("tag_x_m"), d.num("tag_y_m")
    ok = idx[np.isfinite(x[idx]) & np.isfinite(yy[idx])]
    if ok.size < 2 * REGION_MIN_ROWS:
        return {"shape": "box", "box": [0.0, 0.0, 0.0, 0.0], "anchor": None, "inside": 0.0, "outside": 0.0}
    q = np.linspace(0.0, 1.0, REGION_BINS + 1)
    ex = np.unique(np.quantile(x[ok], q))
    ey = np.unique(np.quantile(yy[ok], q))
    ex[-1] += 1e-9
    ey[-1] += 1e-9
    subsets = [(None, ok)]
    if d.has("anchor_id") and 2 <= d.n_levels("anchor_id") <= MAX_LEVELS:
        codes, labels = d.codes("anchor_id")
        subsets += [(labels[k], ok[codes[ok] == k]) for k in range(len(labels))]
    coarse = []
    for anchor, rows in subsets:  # the pooled rows and each anchor (a few); candidates vectorised
        if rows.size < 2 * REGION_MIN_ROWS:
            continue
        # the gain over no offset on the subset's rows (the others are untouched)
        g_box, box = box_scan(x, yy, y, rows, ex, ey)
        g_ell, ell = ellipse_scan(x, yy, y, rows)
        coarse.append((max(g_box, g_ell), anchor, rows, box, ell))
    coarse.sort(key=lambda c: -c[0])
    best = None
    for _, anchor, rows, box, ell in coarse[:REGION_REFINED]:  # refine the most promising subsets only
        box = refine_box(x, yy, y, rows, box)
        m = inside_box(x[rows], yy[rows], box)
        g_box = float(two_mean_gain(np.array(float(m.sum())), np.array(float(y[rows][m].sum())),
                                     float(rows.size), float(y[rows].sum())))
        g_ell, ell = refine_ellipse(x, yy, y, rows, ell)
        for g, shape, geo in ((g_box, "box", box), (g_ell, "ellipse", ell)):
            if best is None or g > best[0]:
                best = (g, anchor, rows, shape, geo)
    _, anchor, rows, shape, geo = best
    inside = inside_box(x[rows], yy[rows], geo) if shape == "box" else in_ellipse(x[rows], yy[rows], geo)
    m_in = float(y[rows][inside].mean()) if inside.any() else 0.0
    m_out = float(y[rows][~inside].mean()) if (~inside).any() else 0.0
    return {"shape": shape, shape: [float(v) for v in geo], "anchor": anchor, "inside": m_in, "outside": m_out}


def region_inside(params: Mapping[str, Any], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    if params.get("shape") == "ellipse":
        return in_ellipse(x, y, params["ellipse"])
    return inside_box(x, y, params["box"])


def _box_offset(params: Mapping[str, Any], d: Design) -> np.ndarray:
    x, yy = d.num("tag_x_m"), d.num("tag_y_m")
    off = np.where(region_inside(params, x, yy), params["inside"], params["outside"])
    off = np.where(np.isfinite(x) & np.isfinite(yy), off, params["outside"])
    if params.get("anchor") is not None:
        codes, labels = d.codes("anchor_id")
        k = labels.index(str(params["anchor"])) if str(params["anchor"]) in labels else -1
        off = np.where(codes == k, off, 0.0)
    return off


def _anchor_vectors(d: Design) -> np.ndarray:
    return np.stack([d.num("tag_x_m") - d.num("anchor_x_m"), d.num("tag_y_m") - d.num("anchor_y_m"),
                     d.num("tag_z_m") - d.num("anchor_z_m")], axis=1)


def _anchor_offset(v: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Exact range offset ``||a + delta - t|| - ||a - t||`` with ``v = t - a`` (the registered effect's)."""
    return np.linalg.norm(delta - v, axis=1) - np.linalg.norm(v, axis=1)


#: fitted parameter sets a :class:`Design` keeps (least recently used out); each is a small dict
FIT_CACHE_ENTRIES = 4096
#: mechanisms whose fits :func:`fit_hypothesis` keeps (besides every ``region`` scope)
CACHED_FITS = frozenset({"step", "anchor_position"})


def _fit_key(h: Hypothesis, y: np.ndarray, idx: np.ndarray) -> tuple:
    """What a fit depends on besides the design: the hypothesis, the rows and the residual on
    them (every mechanism reads ``y`` only on ``idx``), as 128-bit digests of the bytes."""
    rows = np.ascontiguousarray(idx, np.int64)
    return (h, rows.size, hashlib.blake2b(rows.tobytes(), digest_size=16).digest(),
            hashlib.blake2b(np.ascontiguousarray(y[rows], np.float64).tobytes(), digest_size=16).digest())


def fit_hypothesis(h: Hypothesis, d: Design, y: np.ndarray, idx: np.ndarray,
                   frozen: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Fit ``h`` to residual ``y`` (m) on rows ``idx``; see :func:`_fit`.

    The diagnosis asks for the same fit many times (a pair's first backfitting sweep refits
    its first part on the plain residual; a score's held-out predictions are recomputed when
    read), so ``d`` keeps the last :data:`FIT_CACHE_ENTRIES` results by hypothesis, rows and
    the residual's bytes on them: a repeated fit returns a copy of the same numbers.
    Only the costly fits are kept (:data:`CACHED_FITS`: the region scans, change-point scans and
    the anchor-position Gauss-Newton; the linear fits cost about what the key and copy would);
    fits with ``frozen`` parameters are not kept either.
    """
    if frozen is not None or not (h.scope == "region" or h.mechanism in CACHED_FITS):
        return _fit(h, d, y, idx, frozen)
    idx = np.asarray(idx)
    key = _fit_key(h, np.asarray(y, float), idx)
    fits = d._fits
    if key in fits:
        fits.move_to_end(key)
        return copy.deepcopy(fits[key])
    out = _fit(h, d, y, idx, None)
    fits[key] = copy.deepcopy(out)
    if len(fits) > FIT_CACHE_ENTRIES:
        fits.popitem(last=False)
    return out


def _fit(h: Hypothesis, d: Design, y: np.ndarray, idx: np.ndarray,
         frozen: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Fit ``h`` to residual ``y`` (m) on rows ``idx``; plain-JSON parameters.

    Linear mechanisms return ``{"default": [...], "levels": {level: [...]},
    "counts": {level: rows}}`` (plus ``"change"`` / ``"default_change"`` for a
    step); ``anchor_position`` ``{"deltas_m": {anchor: [dx, dy, dz|None]}}``;
    ``two_ray`` ``{"reflection_coefficient", "amplitude"}``.  ``frozen``: the same
    hypothesis' earlier parameters, whose nonlinear part (a region's shape, a step's change
    times) is kept while the linear coefficients are refitted (the later backfitting sweeps).
    """
    y = np.asarray(y, float)
    if frozen is not None and h.scope == "region":  # the region kept, its two offsets refitted
        x, yy = d.num("tag_x_m"), d.num("tag_y_m")
        rows = idx[np.isfinite(x[idx]) & np.isfinite(yy[idx])]
        if frozen.get("anchor") is not None:
            codes, labels = d.codes("anchor_id")
            k = labels.index(str(frozen["anchor"])) if str(frozen["anchor"]) in labels else -1
            rows = rows[codes[rows] == k]
        inside = region_inside(frozen, x[rows], yy[rows])
        return {**frozen, "inside": float(y[rows][inside].mean()) if inside.any() else 0.0,
                "outside": float(y[rows][~inside].mean()) if (~inside).any() else 0.0}
    if h.scope == "region":
        return fit_region(d, y, idx)
    if h.mechanism == "two_ray":
        best = None
        for g in GROUND_GAMMAS:
            s = d.ground_shift_m(g)
            den = float(s[idx] @ s[idx])
            a = float(s[idx] @ y[idx] / den) if den > 0 else 0.0
            sse = float(np.sum((y[idx] - a * s[idx]) ** 2))
            if best is None or sse < best[0]:
                best = (sse, g, a)
        return {"reflection_coefficient": best[1], "amplitude": best[2]}
    codes, labels = h.codes(d)
    L = len(labels)
    if h.mechanism == "anchor_position":
        v = _anchor_vectors(d)
        has_z = np.isfinite(v[:, 2])
        z_level = np.bincount(codes[idx], weights=has_z[idx], minlength=L) == np.bincount(codes[idx], minlength=L)
        vv = np.nan_to_num(v)
        deltas = np.zeros((L, 3))
        ok = idx[np.linalg.norm(vv[idx], axis=1) > 1e-6]
        for _ in range(ANCHOR_GN_ITERATIONS):  # Gauss-Newton on the exact model, every anchor at once
            dr = deltas[codes]
            w = dr - vv
            jac = w / np.linalg.norm(w, axis=1, keepdims=True).clip(1e-9)
            jac[:, 2] = np.where(z_level[codes], jac[:, 2], 0.0)
            res = y - _anchor_offset(vv, dr)
            _, step, _ = grouped_fit(jac, res, codes, L, ok, shrink_rows=0.0, prior=np.zeros(3))
            deltas = deltas + step
            if np.max(np.abs(step)) < 1e-6:
                break
        counts = np.bincount(codes[idx], minlength=L)
        return {"deltas_m": {lab: [float(deltas[i, 0]), float(deltas[i, 1]), float(deltas[i, 2]) if z_level[i] else None]
                             for i, lab in enumerate(labels) if counts[i] >= 5}}
    out: dict[str, Any] = {}
    if h.mechanism == "step":
        t = d.num(h.covariate)
        if frozen is not None:  # the change times kept, the levels refitted
            dc = frozen.get("default_change")
            c0 = np.nan if dc is None else float(dc)
            per = np.array([frozen["change"].get(lab, c0) for lab in labels], float)
        else:
            c0 = float(scan_change_points(t, y, np.zeros(d.n, np.int64), 1, idx)[0])
            per = scan_change_points(t, y, codes, L, idx) if L > 1 else np.array([c0])
        per = np.where(np.isfinite(per), per, c0)
        own = np.arange(idx.size)  # the step's basis is built on the fit rows only
        B0 = h.basis(d, change=np.full(idx.size, c0), rows=idx)
        beta0, _, _ = grouped_fit(B0, y[idx], np.zeros(idx.size, np.int64), 1, own)
        B = h.basis(d, change=per[codes[idx]], rows=idx)
        _, betas, counts = grouped_fit(B, y[idx], codes[idx], L, own, prior=beta0)
        out["default_change"] = c0 if np.isfinite(c0) else None
        out["change"] = {lab: float(per[i]) for i, lab in enumerate(labels) if np.isfinite(per[i])}
    else:
        B = h.basis(d, rows=idx)  # the fit rows only (pre-sliced: the same values grouped_fit takes)
        beta0, betas, counts = grouped_fit(B, y[idx], codes[idx], L, np.arange(idx.size), penalty=_penalty(h) if
                                           h.mechanism in ("smooth", "level", "spatial") else None)
    out["default"] = [float(v) for v in beta0]
    out["levels"] = {lab: [float(v) for v in betas[i]] for i, lab in enumerate(labels) if counts[i] > 0} if L > 1 else {}
    out["counts"] = {lab: int(counts[i]) for i, lab in enumerate(labels)} if L > 1 else {}
    return out


def predict_hypothesis(h: Hypothesis, params: Mapping[str, Any], d: Design, rows: np.ndarray | None = None) -> np.ndarray:
    """Range offsets (m) of fitted ``h`` for the rows ``rows`` of ``d`` (all rows by default)."""
    sel = slice(None) if rows is None else rows
    if h.scope == "region":
        return _box_offset(params, d)[sel]
    if h.mechanism == "two_ray":
        return params["amplitude"] * d.ground_shift_m(params["reflection_coefficient"])[sel]
    codes, labels = h.codes(d)
    codes = codes[sel]
    if h.mechanism == "anchor_position":
        table = np.array([[0.0 if v is None else v for v in params["deltas_m"].get(lab, [0.0, 0.0, 0.0])]
                          for lab in labels]).reshape(len(labels), 3)
        return _anchor_offset(np.nan_to_num(_anchor_vectors(d)[sel]), table[codes])
    default = np.asarray(params["default"], float)
    coef = np.array([params["levels"].get(lab, default) for lab in labels], float).reshape(len(labels), -1)
    change = None
    if h.mechanism == "step":
        dc = params.get("default_change")
        ch = np.array([params["change"].get(lab, np.nan if dc is None else dc) for lab in labels], float)
        change = ch[codes]
    B = h.basis(d, change=change, rows=rows)
    return np.einsum("nk,nk->n", B, coef[codes])


def n_params(h: Hypothesis, params: Mapping[str, Any] | None = None, d: Design | None = None) -> int:
    """Free parameters: basis size times the levels fitted (plus one change time per level of a step)."""
    k = h.n_basis()
    if h.scope == "region":  # four edges, two offsets (and which anchor, if restricted)
        return 6 + (params is not None and params.get("anchor") is not None)
    if h.mechanism == "two_ray":
        return 2
    if h.mechanism == "anchor_position":
        if params is not None:
            return sum(sum(v is not None for v in dd) for dd in params["deltas_m"].values())
        return 3 * (len(h.codes(d)[1]) if d is not None else 1)
    levels = 1
    if h.scope != "global":
        levels = len(params["levels"]) if params is not None and params.get("levels") else (
            len(h.codes(d)[1]) if d is not None else 1)
    return levels * (k + (1 if h.mechanism == "step" else 0))


def hypothesis_spec(h: Hypothesis, params: Mapping[str, Any]) -> dict[str, Any]:
    """The registered simulator effect (``{name, params}``) that reproduces :func:`predict_hypothesis`."""
    if h.mechanism == "anchor_position":
        return {"name": "anchor_position_error",
                "params": {"per_anchor_m": {k: list(v) for k, v in params["deltas_m"].items()}}}
    if h.mechanism == "two_ray":
        return {"name": "ground_two_ray",
                "params": {"reflection_coefficient": float(params["reflection_coefficient"]),
                           "scale": float(params["amplitude"]), "ground_z_m": 0.0, "samples_per_sigma": 10,
                           "missing_heights": "zero"}}
    if h.scope == "region":
        if params.get("shape") == "ellipse":
            regions, inside = {"ellipse": [float(v) for v in params["ellipse"]]}, "in"
        else:
            b = [float(v) for v in params["box"]]
            regions, inside = {"x_cuts": b[:2], "y_cuts": b[2:]}, "r1_1"
        spec = {"mechanism": "offset", "scope": "region", "regions": regions,
                "coefficients": {inside: [float(params["inside"])]}, "default": [float(params["outside"])]}
        if params.get("anchor") is not None:
            spec["restrict"] = {"anchor_id": [str(params["anchor"])]}
        return {"name": "scoped_bias", "params": spec}
    p: dict[str, Any] = {"mechanism": h.mechanism, "scope": h.scope}
    if h.covariate and h.mechanism != "offset":
        p["covariate"] = h.covariate
    for key in ("knots", "knots_y"):
        if h.get(key):
            p[key] = [float(v) for v in h.get(key)]
    if h.mechanism == "drift":
        p["t_ref_s"] = float(h.get("t_ref_s", 0.0))
    p["coefficients"] = {k: [float(v) for v in vals] for k, vals in params.get("levels", {}).items()}
    p["default"] = [float(v) for v in params["default"]]
    if h.mechanism == "step":
        p["change"] = {k: float(v) for k, v in params.get("change", {}).items()}
        p["default_change"] = params.get("default_change")
    return {"name": "scoped_bias", "params": p}
