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
``final_ok``: final RMSE <= ``tol`` x reference.  ``matched`` (per component): some step
names it with the expected ``explained`` label, or is ``"ambiguous"`` and names it itself
or through one of its ``alternatives``; a hypothesis names a component when its
``(mechanism, scope)`` is accepted (and, for a component that lists covariates, one of
them is among the hypothesis's; a joint hypothesis ``"scale + offset"`` /
``"anchor_id + region"`` names what any of its parts names).  ``wrong``: steps labelled
``"library"`` with a part that names no component and is no background step.
``ok = final_ok and all(matched) and not wrong``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from uwbml.paths import data_root
from uwbml.rng import RNGLike, as_generator, child_seed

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

DATASET = "open_world"
DEVICE = "dw1000"
#: std of the injected white noise, m (drawn uniformly per case)
NOISE_RANGE_M = (0.02, 0.05)
#: size of an effect where it acts, in units of the noise std
AMPLITUDE_RATIO = (2.0, 8.0)
#: least RMS over all rows of every injected component, in units of the noise std
MIN_RMS_RATIO = 1.0
#: room side, m
ROOM_RANGE_M = (8.0, 25.0)
#: expected rows of a generated frame (binomial anchor polling adds ~1 % spread)
ROWS_RANGE = (3500, 9500)
#: shortest walk of a tag in a session, s (paths long enough to cover the room)
MIN_WALK_S = 150.0
#: ranges shorter than this are not generated (the tag keeps clear of the anchors), m
MIN_RANGE_M = 1.0
#: injected RMS of a real-data case, in units of the clean residual's robust spread
REAL_AMPLITUDE_RATIO = (1.2, 2.0)
#: most rows of a real frame
REAL_MAX_ROWS = 10_000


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
            raise ValueError(
                f"accept must be a non-empty tuple of (mechanism, scope) pairs from the report "
                f"contract; got {self.accept!r} (mechanisms: {sorted(MECHANISMS)}, scopes: "
                f"{sorted(SCOPES)})"
            )
        if self.explained not in _EXPLAINED:
            raise ValueError(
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


# ---- geometry -----------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Layout:
    """A drawn room, anchors, tags and schedule (:func:`draw_layout`).

    Attributes
    ----------
    room_m : (float, float)
        Room size in x and y, m.
    anchor_xyz_m : ndarray of shape (n_anchors, 3)
        Anchor positions, m.
    n_tags, n_sessions : int
    consecutive : bool
        Sessions share one clock (True) or each restarts near 0 s (False).
    dt_s : float
        Time between epochs of one tag, s.
    n_samples : int
        Epochs per tag and session.
    keep_prob : float
        Probability that an anchor is ranged in an epoch (polling and packet loss).
    """

    room_m: tuple[float, float]
    anchor_xyz_m: np.ndarray
    n_tags: int
    n_sessions: int
    consecutive: bool
    dt_s: float
    n_samples: int
    keep_prob: float

    @property
    def anchor_ids(self) -> tuple[str, ...]:
        return tuple(f"A{i}" for i in range(len(self.anchor_xyz_m)))

    def describe(self) -> str:
        clock = "consecutive sessions" if self.consecutive else "own time base per session"
        return (
            f"room {self.room_m[0]:.1f} x {self.room_m[1]:.1f} m, {len(self.anchor_xyz_m)} anchors, "
            f"{self.n_tags} tag(s), {self.n_sessions} session(s) ({clock}), dt {self.dt_s:.2f} s, "
            f"{self.n_samples} epochs per tag and session, anchor kept with p={self.keep_prob:.2f}"
        )


def _anchor_positions(gen: np.random.Generator, n: int, lx: float, ly: float) -> np.ndarray:
    """Anchors: 70 % on a wall (0.1 m inside), the rest on tripods inside; >= 0.2 x side apart."""
    min_sep = 0.2 * min(lx, ly)
    out: list[np.ndarray] = []
    for _ in range(200 * n):  # rejection sampling over anchors, not rows
        if gen.random() < 0.7:
            s = gen.uniform(0.0, 2 * (lx + ly))  # position along the perimeter
            x = np.clip(
                np.interp(s, [0, lx, lx + ly, 2 * lx + ly, 2 * (lx + ly)], [0, lx, lx, 0, 0]),
                0.1,
                lx - 0.1,
            )
            y = np.clip(
                np.interp(s, [0, lx, lx + ly, 2 * lx + ly, 2 * (lx + ly)], [0, 0, ly, ly, 0]),
                0.1,
                ly - 0.1,
            )
            z = gen.uniform(1.5, 3.0)
        else:
            x, y, z = gen.uniform(1.0, lx - 1.0), gen.uniform(1.0, ly - 1.0), gen.uniform(1.0, 2.5)
        p = np.array([x, y, z])
        if all(np.hypot(*(p[:2] - q[:2])) >= min_sep for q in out):
            out.append(p)
            if len(out) == n:
                break
    else:  # pragma: no cover - 200 tries per anchor always suffice for these sizes
        raise RuntimeError(
            f"could not place {n} anchors {min_sep:.1f} m apart in {lx:.1f} x {ly:.1f} m"
        )
    return np.array(out)


def draw_layout(
    rng: RNGLike = None,
    *,
    min_tags: int = 1,
    min_sessions: int = 1,
    consecutive: bool | None = None,
) -> Layout:
    """Draw a room, anchors, tags and a schedule.

    Parameters
    ----------
    rng : Generator, int or None
        Random state.
    min_tags, min_sessions : int, default 1
        Lower ends of the tag (up to 3) and session (up to 5) counts.
    consecutive : bool or None
        Force the session clock; None draws it (probability 0.5).

    Returns
    -------
    Layout
    """
    gen = as_generator(rng)
    lx, ly = (float(v) for v in gen.uniform(*ROOM_RANGE_M, size=2))
    n_anchors = int(gen.integers(4, 9))
    anchors = _anchor_positions(gen, n_anchors, lx, ly)
    n_tags = int(gen.integers(min_tags, 4))
    n_sessions = int(gen.integers(min_sessions, 6))
    consec = bool(gen.random() < 0.5) if consecutive is None else bool(consecutive)
    dt = float(gen.uniform(0.1, 0.5))
    target = float(gen.uniform(*ROWS_RANGE))
    per_epoch = n_anchors * n_tags * n_sessions
    n_samples = max(int(round(target / per_epoch)), math.ceil(MIN_WALK_S / dt))
    keep = min(1.0, target / (per_epoch * n_samples)) * (1.0 - float(gen.uniform(0.0, 0.05)))
    return Layout((lx, ly), anchors, n_tags, n_sessions, consec, dt, n_samples, keep)


def _path(gen: np.random.Generator, s: np.ndarray, side_m: float, margin_m: float) -> np.ndarray:
    """A smooth random coordinate in [margin, side - margin] of the path parameter ``s`` (s).

    Three sinusoids with frequencies ``U(0.3, 1.5) / (pi * side)`` Hz give a walking speed
    of roughly 0.3-1.5 m/s along each axis.
    """
    f = gen.uniform(0.3, 1.5, 3) / (np.pi * side_m)
    c = gen.uniform(0.2, 1.0, 3)
    phi = gen.uniform(0, 2 * np.pi, 3)
    u = (c[:, None] * np.sin(2 * np.pi * f[:, None] * s[None, :] + phi[:, None])).sum(0) / c.sum()
    return margin_m + (side_m - 2 * margin_m) * (0.5 + 0.5 * u)


def _env_series(
    gen: np.random.Generator, t: np.ndarray, span_s: float, centre: float, amp: float
) -> np.ndarray:
    """An environment reading cycling about ``centre`` (HVAC), one session.

    ``centre + U(-0.1, 0.1) amp + amp (0.8 sin(2 pi t / P1 + phi1) + 0.2 sin(2 pi t / P2 + phi2))``
    with ``P1`` in 0.2-0.5 and ``P2`` in 0.1-0.3 session spans: several cycles per session,
    so every session covers about the same range while the phase differs (the reading is
    not a function of the time).
    """
    period = np.array([gen.uniform(0.2, 0.5), gen.uniform(0.1, 0.3)]) * max(span_s, 1.0)
    phi = gen.uniform(0, 2 * np.pi, 2)
    wave = (
        np.array([0.8, 0.2])[:, None]
        * np.sin(2 * np.pi * t[None, :] / period[:, None] + phi[:, None])
    ).sum(0)
    return centre + amp * (gen.uniform(-0.1, 0.1) + wave)


def _diag_column(values: Mapping[str, np.ndarray]) -> pd.Series:
    """A ``diag`` map column (one dict per row) built in Arrow, without a Python loop over rows."""
    keys = list(values)
    n = len(next(iter(values.values())))
    k = len(keys)
    offsets = pa.array(np.arange(0, n * k + 1, k, dtype=np.int32))
    key_arr = pa.array(np.tile(np.array(keys, dtype=object), n), type=pa.string())
    items = pa.array(np.column_stack([np.asarray(values[c], float) for c in keys]).ravel())
    arr = pa.MapArray.from_arrays(offsets, key_arr, items)
    return pd.Series(arr.to_pandas(maps_as_pydicts="strict"), name="diag")


def geometry_frame(layout: Layout, rng: RNGLike = None) -> pd.DataFrame:
    """Data-contract rows of a layout, with ``measured_distance_m`` equal to the truth.

    Parameters
    ----------
    layout : Layout
    rng : Generator, int or None
        Random state (paths, dwell segments, polling, power, sensors).

    Returns
    -------
    pandas.DataFrame
        One row per (epoch, ranged anchor), without ranges shorter than :data:`MIN_RANGE_M`
        (0-2 % of them); ``epoch`` numbers the tag positions over the
        whole frame; anchors of one epoch are ranged in TDMA slots ``dt / (n_tags n_anchors)``
        apart.  ``rx_power_dbm = P_1m + g_anchor - 10 n log10(d) + shadowing``
        (``P_1m`` in -62..-56 dBm, ``n`` in 1.6..2.4, per-anchor gain N(0, 1.5) dB,
        shadowing N(0, 1..3 dB)); ``fp_power_dbm`` is 0-5 dB lower (LOS).
    """
    gen = as_generator(rng)
    lx, ly = layout.room_m
    anchors = layout.anchor_xyz_m
    n_a, n, dt = len(anchors), layout.n_samples, layout.dt_s
    span = n * dt
    if layout.consecutive:
        gaps = gen.uniform(30.0, 600.0, layout.n_sessions)
        starts = np.concatenate([[0.0], np.cumsum(span + gaps[1:])])
    else:
        starts = gen.uniform(0.0, 5.0, layout.n_sessions)
    hum_c, hum_a = gen.uniform(40.0, 60.0), gen.uniform(10.0, 20.0)  # %RH
    temp_c, temp_a = gen.uniform(19.0, 25.0), gen.uniform(0.5, 2.0)  # degC
    parts = []
    for s in range(layout.n_sessions):
        t_env = np.arange(n) * dt
        humidity = np.clip(_env_series(gen, t_env, span, hum_c, hum_a), 5.0, 95.0)
        temperature = _env_series(gen, t_env, span, temp_c, temp_a)
        for j in range(layout.n_tags):
            idx = np.arange(n)
            n_dwell = int(gen.integers(0, 4))
            d0 = gen.integers(0, n, n_dwell)[:, None]
            d1 = d0 + (gen.uniform(0.05, 0.2, n_dwell) * n).astype(int)[:, None]
            dwell = ((idx >= d0) & (idx < d1)).any(axis=0)
            # path parameter (s): stops during dwells
            path_s = np.cumsum(~dwell) * dt + gen.uniform(0.0, 1e4)
            xyz = np.column_stack(
                [
                    _path(gen, path_s, lx, 0.5),
                    _path(gen, path_s, ly, 0.5),
                    gen.uniform(0.3, 1.8)
                    + 0.05 * np.sin(2 * np.pi * path_s / gen.uniform(1.0, 3.0)),
                ]
            )
            slot = dt / (layout.n_tags * n_a)
            t = starts[s] + idx[:, None] * dt + j * n_a * slot + np.arange(n_a)[None, :] * slot
            keep = gen.random((n, n_a)) < layout.keep_prob
            e, a = np.nonzero(keep)
            parts.append(
                pd.DataFrame(
                    {
                        "session": f"s{s}",
                        "tag": j,
                        "sample": e,
                        "a": a,
                        "time_s": t[e, a],
                        "tag_x_m": xyz[e, 0],
                        "tag_y_m": xyz[e, 1],
                        "tag_z_m": xyz[e, 2],
                        "humidity_pct": np.round(humidity[e], 1),
                        "temperature_c": np.round(temperature[e], 2),
                    }
                )
            )
    g = pd.concat(parts, ignore_index=True)
    # no ranges closer than MIN_RANGE_M: a walker does not brush a tripod, and a negative
    # injected offset must never make a measured range negative
    g = g[
        np.linalg.norm(g[["tag_x_m", "tag_y_m", "tag_z_m"]].to_numpy() - anchors[g["a"]], axis=1)
        >= MIN_RANGE_M
    ]
    g = g.reset_index(drop=True)
    epoch = g.groupby(["session", "tag", "sample"], sort=False).ngroup().to_numpy(np.int64)
    a = g["a"].to_numpy()
    tag_xyz = g[["tag_x_m", "tag_y_m", "tag_z_m"]].to_numpy()
    d = np.linalg.norm(tag_xyz - anchors[a], axis=1)
    p1m, n_pl, sh = gen.uniform(-62.0, -56.0), gen.uniform(1.6, 2.4), gen.uniform(1.0, 3.0)
    gain = gen.normal(0.0, 1.5, n_a)
    rx = p1m + gain[a] - 10.0 * n_pl * np.log10(np.maximum(d, 0.1)) + gen.normal(0.0, sh, len(d))
    fp = rx - gen.gamma(4.0, 0.5, len(d)).clip(0.0, 5.0)
    ids = np.array(layout.anchor_ids, dtype=object)
    frame = pd.DataFrame(
        {
            "dataset": DATASET,
            "session": g["session"].to_numpy(object),
            "epoch": epoch,
            "time_s": g["time_s"].to_numpy(float),
            "device": DEVICE,
            "anchor_id": ids[a],
            "anchor_x_m": anchors[a, 0],
            "anchor_y_m": anchors[a, 1],
            "anchor_z_m": anchors[a, 2],
            "measured_distance_m": d,
            "tag_id": np.array([f"T{j}" for j in range(layout.n_tags)], dtype=object)[
                g["tag"].to_numpy()
            ],
            "tag_x_m": tag_xyz[:, 0],
            "tag_y_m": tag_xyz[:, 1],
            "tag_z_m": tag_xyz[:, 2],
            "true_distance_m": d,
            "los": True,
            "condition": "los",
            "rx_power_dbm": rx.astype(np.float32),
            "fp_power_dbm": fp.astype(np.float32),
        }
    )
    frame["diag"] = _diag_column(
        {
            "humidity_pct": g["humidity_pct"].to_numpy(),
            "temperature_c": g["temperature_c"].to_numpy(),
        }
    )
    return frame


# ---- effect shapes (plain numpy; deliberately not uwbml.sim.effects) ----------------
def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _to_rms(shape: np.ndarray, rms_m: float, where: np.ndarray | None = None) -> np.ndarray:
    """``shape`` scaled so that its RMS over the rows ``where`` (default all) is ``rms_m``."""
    ref = _rms(shape if where is None else shape[where])
    if ref == 0.0:
        raise ValueError("an effect shape is zero on every row it should act on")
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


def diag_values(diag: pd.Series, key: str) -> np.ndarray:
    """Values of one ``diag`` key per row (NaN where absent), via Arrow (no loop over rows).

    Parameters
    ----------
    diag : pandas.Series of dict (or lists of (key, value) pairs, or None)
    key : str

    Returns
    -------
    ndarray of float64, shape (n_rows,)
    """
    arr = pa.array(diag, type=pa.map_(pa.string(), pa.float64()), from_pandas=True)
    lengths = np.diff(arr.offsets.to_numpy()) * arr.is_valid().to_numpy(zero_copy_only=False)
    row = np.repeat(np.arange(len(arr)), lengths)
    keys = arr.keys.to_numpy(zero_copy_only=False)
    items = arr.items.to_numpy(zero_copy_only=False)
    out = np.full(len(arr), np.nan)
    hit = keys == key
    out[row[hit]] = items[hit]
    return out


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
        raise ValueError(f"unknown open-world family {name!r}; choose one of {', '.join(FAMILIES)}")
    return FAMILIES[name](int(seed))


# ---- real data with an injected effect ------------------------------------------------
#: (dataset, effect) pairs of :func:`inject_real`
#: (dataset, effect) pairs run by the tests.  Hanyang 2025 has one anchor and its clean
#: residual already depends on the distance in a nonlinear way, so an injected range scale
#: there (``inject_real("hanyang2025", "anchor_scale", ...)``, still available) is not
#: identifiable: clean ``g(d)`` plus ``k d`` is just another smooth of the distance.
REAL_CASES: tuple[tuple[str, str], ...] = (
    ("hanyang2025", "time_step"),
    ("hanyang2025", "time_drift"),
    ("kolakowski2018", "anchor_scale"),
    ("kolakowski2018", "time_step"),
)
_REAL_DATASETS = ("hanyang2025", "kolakowski2018")
_REAL_EFFECTS = ("anchor_scale", "time_step", "time_drift")


@lru_cache(maxsize=4)
def _load_real(dataset: str, root: str) -> pd.DataFrame | None:
    from uwbml.io.importers import read_hanyang2025_static, read_kolakowski2018

    folder = Path(root) / dataset
    if not folder.is_dir():
        return None
    if dataset == "hanyang2025":
        frame = read_hanyang2025_static(folder, errors="skip").frame
    else:
        frame = read_kolakowski2018(folder).frame.drop(columns=["cir_re", "cir_im"])
    # deterministic subsample: every k-th range of each session (in time order), so that
    # every geometry and the whole of each session's time span stay represented
    frame = frame.sort_values(["session", "time_s"], kind="stable")
    k = math.ceil(len(frame) / REAL_MAX_ROWS)
    frame = frame[frame.groupby("session", sort=False).cumcount().to_numpy() % k == 0]
    return frame.reset_index(drop=True)


def _check_real(dataset: str, effect: str | None = None) -> None:
    if dataset not in _REAL_DATASETS:
        raise ValueError(
            f"unknown real dataset {dataset!r}; choose one of {', '.join(_REAL_DATASETS)}"
        )
    if effect is not None and effect not in _REAL_EFFECTS:
        raise ValueError(
            f"unknown injected effect {effect!r}; choose one of {', '.join(_REAL_EFFECTS)}"
        )


def real_frame(dataset: str, root: str | Path | None = None) -> pd.DataFrame | None:
    """A shared measured dataset as the clean frame of the real-data cases.

    Parameters
    ----------
    dataset : {"hanyang2025", "kolakowski2018"}
        Hanyang 2025 static ranges (``errors="skip"``), subsampled to at most
        :data:`REAL_MAX_ROWS` rows (every k-th range of each session); Kolakowski 2018
        without ``cir_re`` / ``cir_im``.
    root : path, optional
        Data root; default :func:`uwbml.paths.data_root` (``required=False``).

    Returns
    -------
    pandas.DataFrame or None
        A copy (the parsed files are cached); None when the data root or the dataset's
        folder is absent.
    """
    _check_real(dataset)
    root = data_root(required=False) if root is None else Path(root)
    if root is None:
        return None
    frame = _load_real(dataset, str(root))
    return None if frame is None else frame.copy()


def inject_real(
    dataset: str, effect: str, seed: int, *, root: str | Path | None = None
) -> OpenWorldCase | None:
    """A shared measured dataset with one generated effect added to its measured ranges.

    Parameters
    ----------
    dataset : {"hanyang2025", "kolakowski2018"}
        See :func:`real_frame`.
    effect : {"anchor_scale", "time_step", "time_drift"}
        ``anchor_scale``: per-anchor range scale ``k_a * d`` (centred as in the
        ``anchor_scale`` family when there are several anchors; Hanyang has one, so it is a
        global scale there, confounded with its clean distance structure: see
        :data:`REAL_CASES`).  ``time_step``: every range steps at a time since its
        session's start drawn in 30-70 % of the median session length.  ``time_drift``:
        every range drifts as ``b * (time since its session's start)`` (warm-up).
    seed : int
        Draws the effect's parameters (sign, size, scales, change time).
    root : path, optional
        Data root.

    Returns
    -------
    OpenWorldCase or None
        ``noise_m`` is NaN: the reference is the loop's final RMSE on :func:`real_frame`
        (pass it to :func:`check_case` as ``reference_m``, with that report's steps as
        ``background``).  The injected RMS over all rows is 1.2-2x the clean residual's
        robust spread (1.4826 MAD of measured - true).  None when the data are absent.
    """
    _check_real(dataset, effect)
    clean = real_frame(dataset, root)
    if clean is None:
        return None
    gen = np.random.default_rng(seed)
    resid = clean["measured_distance_m"].to_numpy(float) - clean["true_distance_m"].to_numpy(float)
    spread = 1.4826 * float(np.median(np.abs(resid - np.median(resid))))
    rms = float(gen.uniform(*REAL_AMPLITUDE_RATIO)) * spread
    measured = clean["measured_distance_m"].to_numpy(float)
    if effect == "anchor_scale":
        several = clean["anchor_id"].nunique() > 1
        off, _ = _anchor_scale(gen, clean, rms, centre=several)
        accept = [("scale", "anchor_id")] + ([] if several else [("scale", "global")])
        off = off if (measured + off).min() >= 0 else -off  # keep every range >= 0
        a, ids = _codes(clean["anchor_id"])
        d = clean["true_distance_m"].to_numpy(float)
        k = np.bincount(a, off * d, len(ids)) / np.bincount(a, d**2, len(ids))
        effects = [_component(off, accept, _scale_text(ids, k))]
    else:
        t = pd.to_numeric(clean["time_s"]).to_numpy(float)
        t_in = t - clean.groupby("session")["time_s"].transform("min").to_numpy(float)
        span = float(np.median(clean.groupby("session")["time_s"].agg(np.ptp)))
        sign = float(gen.choice([-1.0, 1.0]))
        t0 = float(gen.uniform(0.3, 0.7)) * span
        on = t_in > t0
        shape = (
            np.where(on, 1.0 / math.sqrt(on.mean()), 0.0)
            if effect == "time_step"
            else t_in / _rms(t_in)
        )
        if (measured - rms * shape).min() < 0:  # keep every range >= 0
            sign = 1.0
        off = sign * rms * shape
        if effect == "time_step":
            text = f"every range steps by {off.max() + off.min():+.3f} m at {t0:.1f} s after its session's start"
            effects = [_component(off, _STEP_ACCEPT, text)]
        else:
            text = f"every range drifts by {1e3 * sign * rms / _rms(t_in):+.2f} mm/s from its session's start"
            effects = [_component(off, _DRIFT_ACCEPT, text)]
    desc = (
        f"real {dataset} ({len(clean)} rows, clean robust spread {spread:.3f} m) with an "
        f"injected {effect}"
    )
    return _finish(
        f"real-{dataset}-{effect}-{seed}",
        f"real:{dataset}",
        seed,
        clean,
        math.nan,
        effects,
        gen,
        desc,
    )


# ---- checking a report against the truth -----------------------------------------------
def _pairs(hyp: Mapping[str, Any]) -> list[tuple[str, str]]:
    """The (mechanism, scope) pairs of a hypothesis.

    A joint hypothesis written ``mechanism="scale + offset", scope="anchor_id + region"``
    gives one pair per part (a single scope is shared by every part).
    """
    mechs = [m.strip() for m in str(hyp.get("mechanism")).split("+")]
    scopes = [c.strip() for c in str(hyp.get("scope")).split("+")]
    if len(scopes) == 1:
        scopes = scopes * len(mechs)
    if len(scopes) != len(mechs):
        return [(m, c) for m in mechs for c in scopes]
    return list(zip(mechs, scopes, strict=True))


def _names(
    comp: TruthComponent, hyp: Mapping[str, Any], pair: tuple[str, str] | None = None
) -> bool:
    """Whether a hypothesis (a step or an alternative; or one ``pair`` of it) names ``comp``."""
    if not any(p in comp.accept for p in ([pair] if pair else _pairs(hyp))):
        return False
    if not comp.covariates:
        return True
    covs = [str(c) for c in (hyp.get("covariates") or [])]
    return any(want in c for want in comp.covariates for c in covs)


def _step_text(step: Mapping[str, Any]) -> str:
    mech = step.get("mechanism", step.get("effect", "?"))
    covs = ",".join(map(str, step.get("covariates") or []))
    text = f"{mech}/{step.get('scope', '?')}[{covs}]:{step.get('explained', '?')}"
    alts = step.get("alternatives") or []
    if alts:
        text += " (alt " + ", ".join(f"{a.get('mechanism')}/{a.get('scope')}" for a in alts) + ")"
    return text


def summarize_steps(rep: Mapping[str, Any]) -> list[str]:
    """One ``mechanism/scope[covariates]:explained (alt ...)`` string per step of a report."""
    return [_step_text(s) for s in rep.get("steps") or []]


def check_case(
    rep: Mapping[str, Any],
    case: OpenWorldCase,
    *,
    tol: float = 1.3,
    reference_m: float | None = None,
    background: Iterable[Mapping[str, Any]] = (),
) -> dict[str, Any]:
    """Compare a diagnosis report with a case's truth.

    Parameters
    ----------
    rep : dict
        ``diagnose(case.frame, ...)``: ``final.rmse_m`` and ``steps`` (each with
        ``mechanism``, ``scope``, ``covariates``, ``explained``, ``alternatives``).
    case : OpenWorldCase
    tol : float, default 1.3
        Largest accepted ratio of the final RMSE to the reference.
    reference_m : float, optional
        The reference when ``case.noise_m`` is NaN (real data: the loop's final RMSE on
        the clean frame), m.
    background : iterable of dict, default ()
        Steps that are not wrong answers although no component accepts them (for real
        data: the clean frame's report steps; compared by (mechanism, scope)).

    Returns
    -------
    dict
        ``ok`` (``final_ok and all(matched) and not wrong``); ``final_ok``; ``final_m``,
        ``reference_m``, ``ratio``, ``tol``; ``matched`` (one bool per component: some step
        with the component's expected ``explained`` label names it, or an ``"ambiguous"``
        step names it itself or through one of its ``alternatives``; "names" = its
        (mechanism, scope) is accepted and, where the component lists covariates, one of
        them appears in the step's; a joint hypothesis ``"scale + offset"`` /
        ``"anchor_id + region"`` names what any of its parts names); ``matched_step`` (index
        of that step or None);
        ``wrong`` (texts of the steps labelled ``"library"`` with a part that names no
        component and is not background: a wrong claimed explanation); ``steps`` (:func:`summarize_steps`);
        ``message`` (all of it in one line, for assertion messages).

    Raises
    ------
    ValueError
        No finite reference (a real case without ``reference_m``).
    """
    ref = case.noise_m if np.isfinite(case.noise_m) else reference_m
    if ref is None or not np.isfinite(ref) or ref <= 0:
        raise ValueError(
            f"{case.name}: no reference RMSE; noise_m is {case.noise_m} so pass reference_m "
            "(the loop's final RMSE on the clean frame, real_frame())"
        )
    final = float(rep["final"]["rmse_m"])
    steps = list(rep.get("steps") or [])
    matched_step: list[int | None] = []
    for comp in case.components:
        hit = None
        for i, s in enumerate(steps):
            ex = s.get("explained")
            alts = s.get("alternatives") or []
            if (ex == comp.explained and _names(comp, s)) or (
                ex == "ambiguous" and (_names(comp, s) or any(_names(comp, a) for a in alts))
            ):
                hit = i
                break
        matched_step.append(hit)
    bg = {p for s in background for p in _pairs(s)}
    wrong = [
        _step_text(s)
        for s in steps
        if s.get("explained") == "library"
        and any(
            p not in bg and not any(_names(c, s, p) for c in case.components) for p in _pairs(s)
        )
    ]
    ratio = final / float(ref)
    final_ok = bool(ratio <= tol)
    matched = [m is not None for m in matched_step]
    ok = final_ok and all(matched) and not wrong
    comps = (
        "; ".join(
            f"[{'found' if m else 'MISSED'}] {c.description} (rms {c.amplitude_m:.3f} m, accept "
            f"{', '.join('/'.join(p) for p in c.accept)}: {c.explained})"
            for c, m in zip(case.components, matched, strict=True)
        )
        or "none (null case)"
    )
    text = summarize_steps(rep)
    message = (
        f"{case.name}: final {final:.4f} m vs reference {ref:.4f} m (x{ratio:.2f}, tol x{tol}"
        f"{'' if final_ok else ', TOO HIGH'}); baseline {rep.get('baseline', {}).get('rmse_m', math.nan):.4f} m; "
        f"verdict {rep.get('verdict', '?')}; steps: {text or 'none'}; components: {comps}"
        + (f"; WRONG library claims: {wrong}" if wrong else "")
        + f"; case: {case.description}"
    )
    return {
        "ok": bool(ok),
        "final_ok": final_ok,
        "final_m": final,
        "reference_m": float(ref),
        "ratio": ratio,
        "tol": tol,
        "matched": matched,
        "matched_step": matched_step,
        "wrong": wrong,
        "steps": text,
        "message": message,
    }
