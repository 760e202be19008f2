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

from collections.abc import Callable

import numpy as np

from uwbml.rng import child_seed

from ..errors import InvalidValueError
from .open_world_core import (
    _DRIFT_ACCEPT,
    _REGION_ACCEPT,
    _REGION_ANCHOR_ACCEPT,
    _STEP_ACCEPT,
    AMPLITUDE_RATIO,
    MECHANISMS,
    MIN_RMS_RATIO,
    NOISE_RANGE_M,
    SCOPES,
    Effect,
    OpenWorldCase,
    TruthComponent,
    _anchor_scale,
    _codes,
    _component,
    _finish,
    _local_size,
    _region,
    _rms,
    _session_time_point,
    _to_rms,
)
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
