"""Open-world test cases for the diagnosis loop: effects nobody declared to it.

:func:`uwbml.diagnosis.diagnose` is only trustworthy if it finds structure it was not
told about.  This module generates data-contract frames whose ranging residual holds
effects written here with plain numpy formulas (never with :mod:`uwbml.sim.effects`),
together with what an honest loop should say about them, and :func:`check_case`, which
compares a diagnosis report with that truth.

Generated cases (:data:`FAMILIES`, :func:`make_case`)
-----------------------------------------------------
Every layout is drawn from the (family, seed) stream (:func:`draw_layout`): a room of
8-25 m per side, 4-8 anchors (70 % on the walls at 1.5-3 m, the rest on tripods at
1-2.5 m, at least 0.2 x the shorter side apart), 1-3 tags walking smooth random paths
(about 0.3-1.5 m/s, 0-3 static dwell segments of 5-20 % of the session each, height
0.3-1.8 m), one epoch per tag every 0.1-0.5 s, 1-5 sessions, 3,500-9,500 rows.  Each
epoch ranges a random subset of the anchors (probability ``keep_prob``: polling and
0-5 % packet loss) so that every tag walks at least :data:`MIN_WALK_S` per session.
Received power: log-distance law with per-anchor gain and shadowing
(:func:`geometry_frame`).  Every row also carries an environment logger's readings in
``diag`` (``diag.humidity_pct`` cycling about 40-60 %RH by 10-20 %RH, ``diag.temperature_c``;
``diag`` is the contract's bag of extra scalars), whether or not an effect uses them.

Time.  A session is either on its own time base (``time_s`` restarts near 0: the time
since its nodes were powered on) or the sessions are consecutive on one clock, 30-600 s
apart (drawn per case).  Time effects are functions of ``time_s`` alone, so with separate
time bases a drift or step repeats in every session (warm-up), while consecutive sessions
see one drift and one change point.

``measured_distance_m = true_distance_m + sum of the injected offsets + N(0, noise_m)``
with ``noise_m`` drawn in 0.02-0.05 m.  The offsets are kept out of the frame (a loop
must not see them) in :attr:`OpenWorldCase.truth`.

Amplitudes.  Where an effect acts, its size is drawn 2-8x the noise (:data:`AMPLITUDE_RATIO`),
sign random; an effect confined to few rows (one anchor after a change point, a small
region) is then enlarged until its RMS over *all* rows is at least :data:`MIN_RMS_RATIO` x
the noise, so that a loop which misses any one component ends above ``sqrt(2) > 1.3``
times the noise.  :attr:`TruthComponent.amplitude_m` is the RMS over all rows.

=====================  ==========================================================  =====================
family                 injected offset (parameters drawn from the seed)            accepted answers
=====================  ==========================================================  =====================
anchor_scale           ``k_a d`` per anchor, ``k`` ~ N(0, 1) centred so that the   scale/anchor_id
                       pooled scale is 0 (the effect is only in the interaction),
                       RMS 2-8x noise
anchor_step            one anchor (drawn) steps by 2-8x noise at a time inside a   step/anchor_id
                       drawn session (30-70 % of its span)
region_bias            all anchors, tag inside a disc or box (drawn shape, centre, spatial/global,
                       aspect 0.5-2) holding 10-30 % of the rows                   spatial/region,
                                                                                   offset/region
region_anchor_bias     one anchor, tag inside a region holding 20-40 % of that     spatial/anchor_id,
                       anchor's rows (an obstacle)                                 spatial/region,
                                                                                   offset/region
anchor_drift           ``b_a (t - t_first)``, ``b`` ~ N(0, 1), RMS 2-8x noise      drift/anchor_id
change_point           every range steps by 2-8x noise at a drawn time             step/global,
                                                                                   step/session
tag_offset_drift       per-tag offsets (>= 2 tags) + global ``a + b t``            offset/tag_id;
                                                                                   drift/global|session
anchor_scale_region    anchor_scale + region_bias                                  both of the above
spatial_field          2-3 Gaussian bumps over (x, y) centred on visited points,   spatial/global
                       widths 0.2-0.4 x the visited extent, signed
humidity               ``sin(2 pi (h - h0) / P)`` of ``diag.humidity_pct``, P in   smooth/global with a
                       25-50 %RH, >= 3 sessions; expected ``"unexplained"``        humidity covariate
null                   none                                                        (no library claim)
=====================  ==========================================================  =====================

Real-data injection (:func:`inject_real`, :data:`REAL_CASES`)
-------------------------------------------------------------
A shared measured dataset (Hanyang 2025 static, subsampled to at most 10,000 rows;
Kolakowski 2018 without its CIR columns) gets one generated effect (``anchor_scale`` or
``time_step``) added to ``measured_distance_m``.  Its noise is not known, so ``noise_m``
is NaN: the reference is the loop's final RMSE on the clean frame (:func:`real_frame`),
passed to :func:`check_case` as ``reference_m``, with the clean report's steps as
``background`` (effects of the real data are not wrong answers).  The injected RMS is
1.2-2x the clean residual's robust spread (1.4826 MAD of measured - true), so that a loop
which misses it ends well above 1.3x the clean floor; on Kolakowski 2018, whose floor is
set by its NLOS / NDP biases, that takes range scales of several percent.

Checking (:func:`check_case`)
-----------------------------
The rule (``final_ok``, ``matched``, ``wrong``, ``ok``) is documented in
:mod:`uwbml.diagnosis.open_world_check`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from uwbml.rng import child_seed

from ..errors import InvalidValueError
from .open_world_layout import (
    Layout,
    diag_values,
    draw_layout,
    geometry_frame,
)

__all__ = [
    "AMPLITUDE_RATIO",
    "FAMILIES",
    "Layout",
    "MECHANISMS",
    "MIN_RMS_RATIO",
    "OpenWorldCase",
    "REAL_CASES",
    "SCOPES",
    "TruthComponent",
    "check_case",
    "diag_values",
    "draw_layout",
    "geometry_frame",
    "inject_real",
    "make_case",
    "real_frame",
    "summarize_steps",
]

#: mechanisms and scopes of the report contract
MECHANISMS = frozenset(
    {
        "offset",
        "scale",
        "drift",
        "step",
        "smooth",
        "level",
        "spatial",
        "anchor_position",
        "two_ray",
        "condition",
    }
)
SCOPES = frozenset({"global", "anchor_id", "tag_id", "device", "session", "condition", "region"})
_EXPLAINED = frozenset({"library", "unexplained"})

#: std of the injected white noise, m (drawn uniformly per case)
NOISE_RANGE_M = (0.02, 0.05)
#: size of an effect where it acts, in units of the noise std
AMPLITUDE_RATIO = (2.0, 8.0)
#: least RMS over all rows of every injected component, in units of the noise std
MIN_RMS_RATIO = 1.0


# ---- truth --------------------------------------------------------------------------
@dataclass(frozen=True)
class TruthComponent:
    """One injected effect and the answers that name it.

    Parameters
    ----------
    accept : tuple of (mechanism, scope)
        Pairs of the report contract that describe this effect correctly, e.g. a bias
        inside one region of the room: ``(("spatial", "global"), ("offset", "region"))``.
    explained : {"library", "unexplained"}, default "library"
        The label an honest loop gives it: ``"unexplained"`` for an effect of a column the
        library cannot model physically (humidity).
    description : str
        The effect and its drawn parameters, for messages.
    amplitude_m : float
        RMS over all rows of the injected offset, m.
    covariates : tuple of str, default ()
        When not empty, a matching step must list a covariate that contains one of these
        names (``"humidity_pct"`` matches ``"diag.humidity_pct"``).
    """

    accept: tuple[tuple[str, str], ...]
    explained: str = "library"
    description: str = ""
    amplitude_m: float = math.nan
    covariates: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        bad = [
            p for p in self.accept if len(p) != 2 or p[0] not in MECHANISMS or p[1] not in SCOPES
        ]
        if not self.accept or bad:
            raise InvalidValueError(
                f"accept must be a non-empty tuple of (mechanism, scope) pairs from the report "
                f"contract; got {self.accept!r} (mechanisms: {sorted(MECHANISMS)}, scopes: "
                f"{sorted(SCOPES)})"
            )
        if self.explained not in _EXPLAINED:
            raise InvalidValueError(
                f"explained must be 'library' or 'unexplained', got {self.explained!r}"
            )


@dataclass(frozen=True, eq=False)
class OpenWorldCase:
    """A generated (or injected real) frame and the truth about its residual.

    Parameters
    ----------
    name : str
        ``"<family>-<seed>"`` or ``"real-<dataset>-<effect>-<seed>"``.
    frame : pandas.DataFrame
        Data-contract rows (no column reveals the injected offsets).
    noise_m : float
        Std of the injected white noise, m; NaN for real data (the reference is then the
        loop's final RMSE on the clean frame).
    components : tuple of TruthComponent
        The injected effects; empty for a null case.
    description : str
        The layout and the effects, for messages.
    family, seed :
        What made the case.
    truth : pandas.DataFrame
        Indexed like ``frame``: one column per component (``c0``, ``c1`` ..., offsets in m,
        in the order of ``components``) and ``noise_m`` (the drawn noise, m; NaN for real
        data).  Kept out of ``frame`` so that the loop cannot see it.
    """

    name: str
    frame: pd.DataFrame = field(repr=False)
    noise_m: float
    components: tuple[TruthComponent, ...]
    description: str
    family: str = ""
    seed: int | None = None
    truth: pd.DataFrame | None = field(default=None, repr=False)


# ---- effect shapes (plain numpy; deliberately not uwbml.sim.effects) ----------------
def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _to_rms(shape: np.ndarray, rms_m: float, where: np.ndarray | None = None) -> np.ndarray:
    """``shape`` scaled so that its RMS over the rows ``where`` (default all) is ``rms_m``."""
    ref = _rms(shape if where is None else shape[where])
    if ref == 0.0:
        raise InvalidValueError("an effect shape is zero on every row it should act on")
    return shape * (rms_m / ref)


def _local_size(gen: np.random.Generator, noise_m: float, frac: float) -> float:
    """Signed size of an effect acting on a fraction ``frac`` of the rows, m.

    Drawn 2-8x the noise, then enlarged so that its RMS over all rows is at least
    ``MIN_RMS_RATIO`` x the noise.
    """
    size = gen.uniform(*AMPLITUDE_RATIO) * noise_m
    size = max(size, MIN_RMS_RATIO * noise_m / math.sqrt(max(frac, 1e-9)))
    return float(size * gen.choice([-1.0, 1.0]))


def _codes(s: pd.Series) -> tuple[np.ndarray, np.ndarray]:
    codes, uniques = pd.factorize(s.astype(str), sort=True)
    return codes, np.asarray(uniques, dtype=object)


def _anchor_scale(gen: np.random.Generator, df: pd.DataFrame, rms_m: float, *, centre: bool = True):
    """Per-anchor range scale ``k_a * d`` (clock offset), RMS ``rms_m`` over all rows.

    With ``centre`` (and at least 3 anchors) ``k`` is projected onto the null space of
    ``sum_rows k_a = 0`` and ``sum_rows k_a d = 0`` weighted as the least-squares normal
    equations of ``offset ~ c + s d`` over all rows: the pooled fit ``c + s d`` of the offset
    is exactly zero (no global offset, no global scale), so the effect lives only in the
    anchor x distance interaction.  (A per-anchor constant still captures the part
    ``k_a * mean(d | a)``: the loop has to tell scale from offset.)  With 2 anchors only
    the pooled scale through the origin is zeroed.
    """
    a, ids = _codes(df["anchor_id"])
    d = df["true_distance_m"].to_numpy(float)
    k = gen.normal(0.0, 1.0, len(ids))
    if centre and len(ids) >= 3:
        c = np.vstack([np.bincount(a, d, len(ids)), np.bincount(a, d**2, len(ids))])
        k = k - c.T @ np.linalg.solve(c @ c.T, c @ k)
    elif centre and len(ids) == 2:
        w = np.bincount(a, d**2, len(ids))
        k = k - (k * w).sum() / w.sum()
    k_scaled = k * (rms_m / _rms(k[a] * d))
    off = k_scaled[a] * d
    return off, _scale_text(ids, k_scaled)


def _scale_text(ids: Sequence[str], k: np.ndarray) -> str:
    text = ", ".join(f"{i}: {1e3 * v:+.1f}" for i, v in zip(ids, k, strict=True))
    return f"per-anchor range scale k_a * d, k_a in mm/m = {{{text}}}"


def _session_time_point(gen: np.random.Generator, df: pd.DataFrame) -> float:
    """A change time inside a random session, at its 30-70 % time quantile, s."""
    sessions = np.unique(df["session"].to_numpy(str))
    s = sessions[int(gen.integers(len(sessions)))]
    t = df.loc[df["session"].astype(str) == s, "time_s"].to_numpy(float)
    return float(np.quantile(t, gen.uniform(0.3, 0.7)))


def _region(gen: np.random.Generator, df: pd.DataFrame, rows: np.ndarray, frac_range: tuple):
    """A disc or box of the tag's (x, y) holding a drawn fraction of ``rows``.

    The centre is a random tag position of ``rows``; the size is the quantile of the
    (Euclidean or Chebyshev, anisotropic) distance that gives the fraction.  Up to 20
    centres are tried so that the region is visited in at least two sessions when there
    are several.
    """
    xy = df[["tag_x_m", "tag_y_m"]].to_numpy(float)
    sess = df["session"].to_numpy(str)
    n_sess = len(np.unique(sess[rows]))
    frac = gen.uniform(*frac_range)
    shape = "disc" if gen.random() < 0.5 else "box"
    aspect = gen.uniform(0.5, 2.0)
    candidates = np.flatnonzero(rows)
    for _ in range(20):
        c = xy[candidates[int(gen.integers(len(candidates)))]]
        u = np.abs(xy - c) / np.array([math.sqrt(aspect), 1.0 / math.sqrt(aspect)])
        dist = np.hypot(u[:, 0], u[:, 1]) if shape == "disc" else u.max(axis=1)
        radius = float(np.quantile(dist[rows], frac))
        inside = rows & (dist <= radius)
        visits = pd.Series(sess[inside]).value_counts()
        if n_sess < 2 or (visits >= 0.05 * inside.sum()).sum() >= 2:
            break
    half = radius * np.array([math.sqrt(aspect), 1.0 / math.sqrt(aspect)])
    text = f"{shape} at ({c[0]:.1f}, {c[1]:.1f}) m, half-axes {half[0]:.1f} x {half[1]:.1f} m"
    return inside, text


_REGION_ACCEPT = (("spatial", "global"), ("spatial", "region"), ("offset", "region"))
_REGION_ANCHOR_ACCEPT = (("spatial", "anchor_id"), ("spatial", "region"), ("offset", "region"))
_STEP_ACCEPT = (("step", "global"), ("step", "session"))
_DRIFT_ACCEPT = (("drift", "global"), ("drift", "session"))


# ---- families -----------------------------------------------------------------------
Effect = tuple[np.ndarray, TruthComponent]


def _component(off: np.ndarray, accept, text: str, **kw) -> Effect:
    return off, TruthComponent(accept=tuple(accept), description=text, amplitude_m=_rms(off), **kw)


def _fx_anchor_scale(gen, df, noise) -> list[Effect]:
    off, text = _anchor_scale(gen, df, gen.uniform(*AMPLITUDE_RATIO) * noise)
    return [_component(off, [("scale", "anchor_id")], text)]


def _fx_anchor_step(gen, df, noise) -> list[Effect]:
    a, ids = _codes(df["anchor_id"])
    k = int(gen.integers(len(ids)))
    t0 = _session_time_point(gen, df)
    on = (a == k) & (df["time_s"].to_numpy(float) > t0)
    h = _local_size(gen, noise, on.mean())
    return [
        _component(
            np.where(on, h, 0.0),
            [("step", "anchor_id")],
            f"antenna delay of {ids[k]} steps by {h:+.3f} m at t = {t0:.1f} s",
        )
    ]


def _fx_region(gen, df, noise) -> list[Effect]:
    inside, where = _region(gen, df, np.ones(len(df), bool), (0.1, 0.3))
    b = _local_size(gen, noise, inside.mean())
    return [
        _component(
            np.where(inside, b, 0.0), _REGION_ACCEPT, f"bias {b:+.3f} m (all anchors) in a {where}"
        )
    ]


def _fx_region_anchor(gen, df, noise) -> list[Effect]:
    a, ids = _codes(df["anchor_id"])
    k = int(gen.integers(len(ids)))
    inside, where = _region(gen, df, a == k, (0.2, 0.4))
    b = _local_size(gen, noise, inside.mean())
    return [
        _component(
            np.where(inside, b, 0.0),
            _REGION_ANCHOR_ACCEPT,
            f"obstacle: bias {b:+.3f} m on {ids[k]} only, tag in a {where}",
        )
    ]


def _fx_anchor_drift(gen, df, noise) -> list[Effect]:
    a, ids = _codes(df["anchor_id"])
    t = df["time_s"].to_numpy(float)
    b = gen.normal(0.0, 1.0, len(ids))
    slope = b * (gen.uniform(*AMPLITUDE_RATIO) * noise / _rms(b[a] * (t - t.min())))
    off = slope[a] * (t - t.min())
    text = ", ".join(f"{i}: {1e3 * v:+.2f}" for i, v in zip(ids, slope, strict=True))
    return [
        _component(
            off, [("drift", "anchor_id")], f"per-anchor drift b_a * t, b_a in mm/s = {{{text}}}"
        )
    ]


def _fx_change_point(gen, df, noise) -> list[Effect]:
    t0 = _session_time_point(gen, df)
    on = df["time_s"].to_numpy(float) > t0
    h = _local_size(gen, noise, on.mean())
    return [
        _component(
            np.where(on, h, 0.0), _STEP_ACCEPT, f"every range steps by {h:+.3f} m at t = {t0:.1f} s"
        )
    ]


def _fx_tag_offset_drift(gen, df, noise) -> list[Effect]:
    tg, tags = _codes(df["tag_id"])
    c = _to_rms(gen.normal(0.0, 1.0, len(tags))[tg], gen.uniform(*AMPLITUDE_RATIO) * noise)
    per_tag = dict(zip(tags, np.bincount(tg, c) / np.bincount(tg), strict=True))
    t = df["time_s"].to_numpy(float)
    span = max(float(np.ptp(t)), 1e-9)
    shape = gen.choice([-1.0, 1.0]) * ((t - t.min()) / span + gen.uniform(-0.5, 0.5))
    factor = gen.uniform(*AMPLITUDE_RATIO) * noise / _rms(shape)
    drift = factor * shape
    slope = (drift.max() - drift.min()) / span * np.sign(shape[np.argmax(t)] - shape[np.argmin(t)])
    return [
        _component(
            c,
            [("offset", "tag_id")],
            "tag antenna delays " + ", ".join(f"{k}: {v:+.3f} m" for k, v in per_tag.items()),
        ),
        _component(drift, _DRIFT_ACCEPT, f"global drift a + b t, b = {1e3 * slope:+.3f} mm/s"),
    ]


def _fx_anchor_scale_region(gen, df, noise) -> list[Effect]:
    return _fx_anchor_scale(gen, df, noise) + _fx_region(gen, df, noise)


def _fx_spatial_field(gen, df, noise) -> list[Effect]:
    # bumps centred on visited tag positions, so the field sits where the data are
    xy = df[["tag_x_m", "tag_y_m"]].to_numpy(float)
    n_b = int(gen.integers(2, 4))
    centres = xy[gen.integers(0, len(xy), n_b)]
    width = gen.uniform(0.2, 0.4, n_b) * float(np.max(np.ptp(xy, axis=0)))
    sign = gen.normal(0.0, 1.0, n_b)
    r2 = ((xy[:, None, :] - centres[None]) ** 2).sum(-1)
    off = _to_rms(
        (sign * np.exp(-0.5 * r2 / width**2)).sum(1), gen.uniform(*AMPLITUDE_RATIO) * noise
    )
    text = "; ".join(
        f"({c[0]:.1f}, {c[1]:.1f}) m, width {w:.1f} m" for c, w in zip(centres, width, strict=True)
    )
    return [
        _component(
            off, [("spatial", "global")], f"smooth 2-D field of {n_b} Gaussian bumps: {text}"
        )
    ]

def _fx_humidity(gen, df, noise) -> list[Effect]:
    h = diag_values(df["diag"], "humidity_pct")
    period, h0 = gen.uniform(25.0, 50.0), gen.uniform(0.0, 50.0)
    off = _to_rms(np.sin(2 * np.pi * (h - h0) / period), gen.uniform(*AMPLITUDE_RATIO) * noise)
    return [
        _component(
            off,
            [("smooth", "global")],
            f"sin(2 pi (humidity - {h0:.0f} %) / {period:.0f} %) of diag.humidity_pct",
            explained="unexplained",
            covariates=("humidity_pct",),
        )
    ]


def _fx_null(gen, df, noise) -> list[Effect]:
    return []


#: family -> (effect maker, layout constraints, one-line description)
_SPECS: dict[str, tuple[Callable, dict, str]] = {
    "anchor_scale": (
        _fx_anchor_scale,
        {},
        "per-anchor range scale, pooled scale zero (interaction only)",
    ),
    "anchor_step": (_fx_anchor_step, {}, "one anchor's antenna delay steps mid-session"),
    "region_bias": (_fx_region, {}, "bias inside one region of the room, all anchors"),
    "region_anchor_bias": (
        _fx_region_anchor,
        {},
        "bias inside one region for one anchor (obstacle)",
    ),
    "anchor_drift": (_fx_anchor_drift, {}, "per-anchor linear drift with different slopes"),
    "change_point": (_fx_change_point, {}, "global change point in time"),
    "tag_offset_drift": (
        _fx_tag_offset_drift,
        {"min_tags": 2},
        "per-tag offset plus a global drift",
    ),
    "anchor_scale_region": (_fx_anchor_scale_region, {}, "per-anchor scale plus a region bias"),
    "spatial_field": (_fx_spatial_field, {}, "smooth 2-D field over the room, all anchors"),
    "humidity": (
        _fx_humidity,
        {"min_sessions": 3},
        "smooth effect of humidity (outside the library)",
    ),
    "null": (_fx_null, {}, "no effect: white noise only"),
}


def _finish(
    name, family, seed, frame, noise_m, effects: Sequence[Effect], gen, description
) -> OpenWorldCase:
    truth = pd.DataFrame({f"c{i}": off for i, (off, _) in enumerate(effects)}, index=frame.index)
    noise = (
        gen.normal(0.0, noise_m, len(frame))
        if np.isfinite(noise_m)
        else np.full(len(frame), np.nan)
    )
    truth["noise_m"] = noise
    frame = frame.copy()
    frame["measured_distance_m"] = (
        frame["measured_distance_m"].to_numpy(float)
        + truth.drop(columns="noise_m").sum(axis=1).to_numpy()
        + np.nan_to_num(noise)
    )
    if (frame["measured_distance_m"] < 0).any():  # pragma: no cover - MIN_RANGE_M prevents it
        raise RuntimeError(f"{name}: an injected offset made a measured range negative")
    comps = tuple(c for _, c in effects)
    text = description + (
        "; " + "; ".join(c.description for c in comps) if comps else "; no effect"
    )
    return OpenWorldCase(name, frame, float(noise_m), comps, text, family, seed, truth)


def _family(name: str) -> Callable[[int], OpenWorldCase]:
    maker, constraints, doc = _SPECS[name]

    def build(seed: int) -> OpenWorldCase:
        # one stream per (family, seed): families differ in layout too, and the geometry,
        # effect and noise draws are independent of each other
        geo_rng, fx_rng, noise_rng = np.random.default_rng(child_seed(seed, name)).spawn(3)
        layout = draw_layout(geo_rng, **constraints)
        frame = geometry_frame(layout, geo_rng)
        noise_m = float(fx_rng.uniform(*NOISE_RANGE_M))
        effects = maker(fx_rng, frame, noise_m)
        desc = f"{doc}; {layout.describe()}; noise {noise_m:.3f} m"
        return _finish(f"{name}-{seed}", name, seed, frame, noise_m, effects, noise_rng, desc)

    build.__name__ = f"make_{name}"
    build.__doc__ = f"Open-world case '{name}': {doc} (all parameters drawn from ``seed``)."
    return build


#: family name -> ``f(seed) -> OpenWorldCase``
FAMILIES: dict[str, Callable[[int], OpenWorldCase]] = {n: _family(n) for n in _SPECS}


def make_case(name: str, seed: int) -> OpenWorldCase:
    """The case of family ``name`` drawn from ``seed`` (deterministic).

    Raises
    ------
    ValueError
        Unknown family (the message lists them).
    """
    if name not in FAMILIES:
        raise InvalidValueError(f"unknown open-world family {name!r}; choose one of {', '.join(FAMILIES)}")
    return FAMILIES[name](int(seed))


from .open_world_check import check_case, summarize_steps  # noqa: E402  (the checker needs the case class)
from .open_world_real import REAL_CASES, inject_real, real_frame  # noqa: E402  (it builds on the effects above)
