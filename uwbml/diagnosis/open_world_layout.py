"""Layouts of the open-world cases: rooms, anchors, walking tags, and their data-contract rows.

:func:`draw_layout` draws a room of 8-25 m per side, 4-8 anchors (70 % on the walls at
1.5-3 m, the rest on tripods at 1-2.5 m), 1-3 tags walking smooth random paths with static
dwell segments, one epoch per tag every 0.1-0.5 s and 1-5 sessions (on their own clocks or
consecutive on one); :func:`geometry_frame` turns it into data-contract rows whose
``measured_distance_m`` equals the truth (the cases in :mod:`uwbml.diagnosis.open_world`
add their effects and the noise), with a log-distance received power and an environment
logger's readings in ``diag``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd
import pyarrow as pa

from uwbml.rng import RNGLike, as_generator

__all__ = ["DATASET", "DEVICE", "Layout", "MIN_RANGE_M", "MIN_WALK_S", "ROOM_RANGE_M", "ROWS_RANGE",
           "diag_values", "draw_layout", "geometry_frame"]

DATASET = "open_world"
DEVICE = "dw1000"
#: room side, m
ROOM_RANGE_M = (8.0, 25.0)
#: expected rows of a generated frame (binomial anchor polling adds ~1 % spread)
ROWS_RANGE = (3500, 9500)
#: shortest walk of a tag in a session, s (paths long enough to cover the room)
MIN_WALK_S = 150.0
#: ranges shorter than this are not generated (the tag keeps clear of the anchors), m
MIN_RANGE_M = 1.0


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
    from uwbml.io import diag_arrow

    arr = diag_arrow(diag)
    if arr is None:
        arr = pa.array(diag, type=pa.map_(pa.string(), pa.float64()), from_pandas=True)
    lengths = np.diff(arr.offsets.to_numpy()) * arr.is_valid().to_numpy(zero_copy_only=False)
    row = np.repeat(np.arange(len(arr)), lengths)
    keys = arr.keys.to_numpy(zero_copy_only=False)
    items = arr.items.to_numpy(zero_copy_only=False)
    out = np.full(len(arr), np.nan)
    hit = keys == key
    out[row[hit]] = items[hit]
    return out
