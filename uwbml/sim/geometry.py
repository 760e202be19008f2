"""Intersections of straight radio paths with walls, cylinders and boxes (vectorised).

Pure geometry on arrays of links x obstructions, used by :mod:`uwbml.sim.scene` to
decide which links are obstructed and how much material they cross.
"""

from __future__ import annotations

import numpy as np

__all__ = ["wall_crossings", "cylinder_chords", "box_chords", "GEOM_TOL_M"]

#: geometric tolerance (m): a path ending on a plane does not cross it
GEOM_TOL_M = 1e-9
_GEOM_TOL_M = GEOM_TOL_M

# ---------------------------------------------------------------------------
# geometry kernels (pure, vectorised over links x obstructions)
# ---------------------------------------------------------------------------
def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def wall_crossings(
    start_pos_m: np.ndarray,
    end_pos_m: np.ndarray,
    wall_start_m: np.ndarray,
    wall_end_m: np.ndarray,
    wall_z_m: np.ndarray,
    thickness_m: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Which straight paths cross which vertical walls, and how much wall.

    Parameters
    ----------
    start_pos_m, end_pos_m : ndarray of shape (n_links, 3), metres
        Path end points (anchor and tag).
    wall_start_m, wall_end_m : ndarray of shape (n_walls, 2), metres
        Wall end points in the floor plan.
    wall_z_m : ndarray of shape (n_walls, 2), metres
        ``(z_min, z_max)`` per wall; use ``-inf, inf`` for unbounded.
    thickness_m : ndarray of shape (n_walls,), metres

    Returns
    -------
    crossed : ndarray of bool, shape (n_links, n_walls)
    path_in_wall_m : ndarray of shape (n_links, n_walls), metres
        ``thickness / cos(incidence)`` where crossed (capped at the link
        length), 0 elsewhere.
    """
    p0 = np.asarray(start_pos_m, dtype=float)[:, None, :]
    d3 = np.asarray(end_pos_m, dtype=float)[:, None, :] - p0
    w0 = np.asarray(wall_start_m, dtype=float)[None, :, :]
    e = np.asarray(wall_end_m, dtype=float)[None, :, :] - w0
    z = np.asarray(wall_z_m, dtype=float)[None, :, :]
    d2 = d3[..., :2]
    len_d2 = np.linalg.norm(d2, axis=-1)
    len_d3 = np.linalg.norm(d3, axis=-1)
    len_e = np.linalg.norm(e, axis=-1)
    denom = _cross2(d2, e)
    rel = w0 - p0[..., :2]
    parallel = np.abs(denom) <= 1e-12 * len_d2 * len_e
    with np.errstate(divide="ignore", invalid="ignore"):
        safe = np.where(parallel, 1.0, denom)
        s = _cross2(rel, e) / safe  # fraction along the path
        u = _cross2(rel, d2) / safe  # fraction along the wall
        s_tol = _GEOM_TOL_M / len_d2
        u_tol = _GEOM_TOL_M / len_e
        crossed = ~parallel & (s > s_tol) & (s < 1.0 - s_tol) & (u >= -u_tol) & (u <= 1.0 + u_tol)
        # walls of unbounded height pass every finite crossing height; a crossing with a finite
        # s (all those kept: s > s_tol) is at a finite height when the ends' heights are finite
        unbounded = bool(np.all(z[..., 0] == -np.inf) and np.all(z[..., 1] == np.inf))
        if not (unbounded and np.isfinite(p0[..., 2]).all() and np.isfinite(d3[..., 2]).all()):
            z_cross = p0[..., 2] + s * d3[..., 2]
            crossed &= (z_cross >= z[..., 0]) & (z_cross <= z[..., 1])
        # |cos| of the angle between the path and the wall's horizontal normal
        cos_inc = np.abs(denom) / (len_e * len_d3)
        length = np.minimum(np.asarray(thickness_m, dtype=float)[None, :] / cos_inc, len_d3)
    return crossed, np.where(crossed, length, 0.0)


def _interval_chords(lo: np.ndarray, hi: np.ndarray, len_d3: np.ndarray) -> np.ndarray:
    lo = np.maximum(lo, 0.0)
    hi = np.minimum(hi, 1.0)
    chord = np.maximum(hi - lo, 0.0) * len_d3
    return np.where(chord > _GEOM_TOL_M, chord, 0.0)


def cylinder_chords(
    start_pos_m: np.ndarray,
    end_pos_m: np.ndarray,
    centre_m: np.ndarray,
    radius_m: np.ndarray,
    z_m: np.ndarray,
) -> np.ndarray:
    """Length of each straight path inside each vertical cylinder.

    Parameters
    ----------
    start_pos_m, end_pos_m : ndarray of shape (n_links, 3), metres
    centre_m : ndarray of shape (n_cyl, 2), metres
    radius_m : ndarray of shape (n_cyl,), metres
    z_m : ndarray of shape (n_cyl, 2), metres (bottom, top)

    Returns
    -------
    ndarray of shape (n_links, n_cyl), metres (0 where the path misses)
    """
    p0 = np.asarray(start_pos_m, dtype=float)[:, None, :]
    d3 = np.asarray(end_pos_m, dtype=float)[:, None, :] - p0
    c = np.asarray(centre_m, dtype=float)[None, :, :]
    r = np.asarray(radius_m, dtype=float)[None, :]
    z = np.asarray(z_m, dtype=float)[None, :, :]
    d2 = d3[..., :2]
    f = p0[..., :2] - c
    # |f + s d2|^2 = r^2  ->  a s^2 + b s + q = 0
    a = (d2**2).sum(-1)
    b = 2.0 * (f * d2).sum(-1)
    q = (f**2).sum(-1) - r**2
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = b**2 - 4.0 * a * q
        root = np.sqrt(np.maximum(disc, 0.0))
        vertical = a <= 0.0
        s1 = np.where(vertical, np.where(q < 0, -np.inf, np.inf), (-b - root) / (2.0 * a))
        s2 = np.where(vertical, np.where(q < 0, np.inf, -np.inf), (-b + root) / (2.0 * a))
        miss = ~vertical & (disc <= 0.0)
        s1 = np.where(miss, np.inf, s1)
        s2 = np.where(miss, -np.inf, s2)
        lo_z, hi_z = _slab(p0[..., 2], d3[..., 2], z[..., 0], z[..., 1])
    return _interval_chords(np.maximum(s1, lo_z), np.minimum(s2, hi_z), np.linalg.norm(d3, axis=-1))


def _slab(p, d, lo, hi):
    """Parameter interval where ``p + s d`` lies in ``[lo, hi]`` (empty as (inf, -inf))."""
    flat = d == 0.0
    inside = (p >= lo) & (p <= hi)
    safe = np.where(flat, 1.0, d)
    t1 = (lo - p) / safe
    t2 = (hi - p) / safe
    s_lo = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    s_hi = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    return s_lo, s_hi


def box_chords(
    start_pos_m: np.ndarray,
    end_pos_m: np.ndarray,
    box_min_m: np.ndarray,
    box_max_m: np.ndarray,
) -> np.ndarray:
    """Length of each straight path inside each axis-aligned box (slab method).

    Parameters
    ----------
    start_pos_m, end_pos_m : ndarray of shape (n_links, 3), metres
    box_min_m, box_max_m : ndarray of shape (n_boxes, 3), metres

    Returns
    -------
    ndarray of shape (n_links, n_boxes), metres (0 where the path misses)
    """
    p0 = np.asarray(start_pos_m, dtype=float)[:, None, :]
    d3 = np.asarray(end_pos_m, dtype=float)[:, None, :] - p0
    lo_b = np.asarray(box_min_m, dtype=float)[None, :, :]
    hi_b = np.asarray(box_max_m, dtype=float)[None, :, :]
    lo, hi = _slab(p0, d3, lo_b, hi_b)
    return _interval_chords(lo.max(axis=-1), hi.min(axis=-1), np.linalg.norm(d3, axis=-1))


