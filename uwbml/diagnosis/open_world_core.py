"""The open-world case types and the helpers every case maker shares (see :mod:`.open_world`).

:class:`TruthComponent` and :class:`OpenWorldCase`, the report-contract constants, the
RMS / region / anchor-scale draws and ``_finish`` (noise plus measured ranges).  A module of
its own so the generator (:mod:`.open_world`), the checker (:mod:`.open_world_check`) and the
real-data cases (:mod:`.open_world_real`) all build on it without importing each other.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..errors import InvalidValueError

__all__ = [
    "AMPLITUDE_RATIO",
    "MECHANISMS",
    "MIN_RMS_RATIO",
    "NOISE_RANGE_M",
    "SCOPES",
    "OpenWorldCase",
    "TruthComponent",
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
