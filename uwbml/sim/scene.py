"""Scenes: anchors, walls, people, obstacles and tag positions, as frozen config.

A :class:`Scene` is validated data loaded from ``configs/scenes/<name>.yaml``.
:func:`scene_links` turns it into a :class:`~uwbml.sim.links.LinkBatch` with one
link per (tag position, anchor) and the propagation ``condition`` of each link
decided geometrically: the straight 3-D path from the anchor to the tag is
intersected with every wall (a vertical planar segment with an optional height
range), every person (a vertical cylinder) and every other obstacle (a
vertical segment or an axis-aligned box).  The condition is the material of the
obstruction with the highest priority (:data:`MATERIAL_PRIORITY`), ``"los"``
when nothing is crossed.

:func:`assign_nlos_fraction` is the other way of choosing conditions, used by
P4 (sec. IV): per tag position a fixed share of the anchors is NLOS, drawn at
random and regardless of geometry.

Links are ordered epoch-major: link ``e * n_anchors + i`` joins tag position
``e`` (its epoch) to anchor ``i`` in the order the scene lists them.  The
session of every link is the scene name.

Geometry conventions
--------------------
* A path whose end point lies on a wall plane does not cross that wall (an
  anchor mounted on a wall is not behind it); a path that touches a wall's end
  edge does.  A path parallel to a wall never crosses it.
* The thickness crossed in a wall is ``thickness_m / cos(incidence)``, the
  incidence angle being measured from the wall normal in 3-D, capped at the
  link length (a near-grazing path cannot run longer inside the wall than the
  whole link).
* For people and boxes the thickness crossed is the chord of the path inside
  the solid; an end point inside the solid counts.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from ..config_files import format_validation_error, read_yaml_mapping
from ..errors import ConfigError, InvalidTypeError, InvalidValueError
from ..paths import config_dir
from ..rng import RNGLike, as_generator
from .geometry import GEOM_TOL_M as _GEOM_TOL_M
from .geometry import box_chords, cylinder_chords, wall_crossings
from .links import LinkBatch

__all__ = [
    "MATERIAL_PRIORITY",
    "Anchor",
    "Wall",
    "Person",
    "BoxObstacle",
    "TagPoints",
    "TagGrid",
    "TagTrajectory",
    "Scene",
    "load_scene",
    "scene_from_dict",
    "list_scenes",
    "scene_links",
    "check_link_distances",
    "assign_nlos_fraction",
    "wall_crossings",
    "cylinder_chords",
    "box_chords",
]

#: Obstruction materials, highest priority first.  When a path crosses several
#: obstructions the link's condition is the first of their materials in this
#: order: a missing direct path dominates everything, then the materials by
#: how much they typically delay and attenuate UWB (metal reflects almost all
#: of the signal; concrete and the human body cause the large positive errors
#: of P2 Table VII; wood, glass and drywall cause small ones -- drywall errors
#: stay within centimetres of LOS, P2 sec. IV-C).
MATERIAL_PRIORITY: tuple[str, ...] = (
    "ndp",
    "metal",
    "concrete",
    "human",
    "wood",
    "glass",
    "drywall",
)

# metres; below this a crossing/chord is a numerical touch, not an obstruction
# more tag positions than this is almost surely a unit mistake (step in cm?)
_MAX_TAG_POSITIONS = 5_000_000
# links per chunk of the links x obstructions broadcasting
_LINK_CHUNK = 1 << 15

#: a coordinate: finite (NaN and inf are refused with the field's name)
Coord = Annotated[float, Field(allow_inf_nan=False)]
Vec2 = tuple[Coord, Coord]
Vec3 = tuple[Coord, Coord, Coord]
#: closest a tag position may come to an anchor (metres): a range needs two distinct nodes
MIN_LINK_DISTANCE_M = 1e-3


def _check_material(value: str) -> str:
    if value not in MATERIAL_PRIORITY:
        raise InvalidValueError(
            f"unknown material {value!r}; known materials: {', '.join(MATERIAL_PRIORITY)}"
        )
    return value


def _check_range(value: tuple[float, float] | None, what: str) -> tuple[float, float] | None:
    if value is not None and not value[0] < value[1]:
        raise InvalidValueError(f"{what} must be (low, high) with low < high; got {value}")
    return value


Material = Annotated[str, AfterValidator(_check_material)]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


# ---------------------------------------------------------------------------
# scene elements
# ---------------------------------------------------------------------------
class Anchor(_Frozen):
    """A fixed node.

    Attributes
    ----------
    id : str
    position_m : (x, y, z), metres
    """

    id: str = Field(min_length=1)
    position_m: Vec3


class Wall(_Frozen):
    """A vertical planar wall segment (also a door, window or panel).

    Attributes
    ----------
    start_m, end_m : (x, y), metres
        End points of the segment in the floor plan; must differ.
    z_m : (z_min, z_max) or None, metres
        Height range; None means unbounded (floor to ceiling and beyond).
    material : str
        One of :data:`MATERIAL_PRIORITY`.
    thickness_m : float
        Physical thickness, metres (> 0).
    name : str
        Free label for reports.
    kind : "segment"
        Discriminator when the wall is listed under ``obstacles``.
    """

    kind: Literal["segment"] = "segment"
    start_m: Vec2
    end_m: Vec2
    z_m: tuple[float, float] | None = None
    material: Material
    thickness_m: float = Field(gt=0)
    name: str = ""

    @field_validator("z_m")
    @classmethod
    def _z_ordered(cls, v):
        return _check_range(v, "z_m")

    @model_validator(mode="after")
    def _non_degenerate(self) -> Wall:
        if (
            np.hypot(self.end_m[0] - self.start_m[0], self.end_m[1] - self.start_m[1])
            <= _GEOM_TOL_M
        ):
            raise InvalidValueError(
                f"wall {self.name or ''} has zero length (start_m == end_m == {self.start_m}); "
                "give two distinct end points"
            )
        return self


class Person(_Frozen):
    """A standing person, modelled as a vertical cylinder.

    Attributes
    ----------
    centre_m : (x, y), metres
    radius_m : float, metres (default 0.2)
    height_m : float, metres (default 1.75)
    base_z_m : float, metres (floor level, default 0)
    material : str (default "human")
    name : str
    """

    centre_m: Vec2
    radius_m: float = Field(default=0.2, gt=0)
    height_m: float = Field(default=1.75, gt=0)
    base_z_m: float = 0.0
    material: Material = "human"
    name: str = ""


class BoxObstacle(_Frozen):
    """An axis-aligned box (cabinet, pillar, furniture).

    Attributes
    ----------
    min_m, max_m : (x, y, z), metres
        Opposite corners, ``min_m < max_m`` on every axis.
    material : str
    name : str
    kind : "box"
    """

    kind: Literal["box"] = "box"
    min_m: Vec3
    max_m: Vec3
    material: Material
    name: str = ""

    @model_validator(mode="after")
    def _ordered(self) -> BoxObstacle:
        if not all(lo < hi for lo, hi in zip(self.min_m, self.max_m, strict=True)):
            raise InvalidValueError(
                f"box {self.name or ''} needs min_m < max_m on every axis; got {self.min_m}, {self.max_m}"
            )
        return self


Obstacle = Annotated[Wall | BoxObstacle, Field(discriminator="kind")]


# ---------------------------------------------------------------------------
# tag positions
# ---------------------------------------------------------------------------
class TagPoints(_Frozen):
    """An explicit list of tag positions, one epoch each.

    Attributes
    ----------
    positions_m : sequence of (x, y, z), metres
    interval_s : float
        Time between epochs, s (default 0.1: P4's 100 ms update period).
    """

    kind: Literal["points"] = "points"
    positions_m: tuple[Vec3, ...] = Field(min_length=1)
    interval_s: float = Field(default=0.1, gt=0)

    def positions(self, rng: RNGLike = None) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(m, 3)`` in metres and times ``(m,)`` in seconds."""
        pos = np.asarray(self.positions_m, dtype=float)
        return pos, np.arange(len(pos)) * self.interval_s


class TagGrid(_Frozen):
    """A rectangular grid of tag positions at one height.

    Points are ``x_min + i * step_m <= x_max`` (and likewise in y), ordered with
    x varying slowest.

    Attributes
    ----------
    x_m, y_m : (min, max), metres
    step_m : float, metres
    z_m : float, metres
    interval_s : float, s between epochs
    jitter_m : float, metres
        Half-width of a uniform random offset added to x and y of every point
        (0: the exact grid; the only random element of a scene).
    """

    kind: Literal["grid"] = "grid"
    x_m: tuple[float, float]
    y_m: tuple[float, float]
    step_m: float = Field(gt=0)
    z_m: float
    interval_s: float = Field(default=0.1, gt=0)
    jitter_m: float = Field(default=0.0, ge=0)

    @field_validator("x_m", "y_m")
    @classmethod
    def _ordered(cls, v, info):
        if not v[0] <= v[1]:
            raise InvalidValueError(f"{info.field_name} must be (min, max) with min <= max; got {v}")
        return v

    @model_validator(mode="after")
    def _not_huge(self) -> TagGrid:
        n = self._count(self.x_m) * self._count(self.y_m)
        if n > _MAX_TAG_POSITIONS:
            raise InvalidValueError(
                f"grid has {n} points (> {_MAX_TAG_POSITIONS}); step_m={self.step_m} is in metres -- "
                "is it too small?"
            )
        return self

    def _count(self, r: tuple[float, float]) -> int:
        return int(np.floor((r[1] - r[0]) / self.step_m + 1e-9)) + 1

    def positions(self, rng: RNGLike = None) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(m, 3)`` in metres and times ``(m,)`` in seconds."""
        xs = self.x_m[0] + self.step_m * np.arange(self._count(self.x_m))
        ys = self.y_m[0] + self.step_m * np.arange(self._count(self.y_m))
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        pos = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, float(self.z_m))])
        if self.jitter_m > 0:
            pos[:, :2] += as_generator(rng).uniform(
                -self.jitter_m, self.jitter_m, size=(len(pos), 2)
            )
        return pos, np.arange(len(pos)) * self.interval_s


class TagTrajectory(_Frozen):
    """A tag moving at constant speed along a polyline, sampled at a fixed rate.

    Attributes
    ----------
    waypoints_m : sequence of (x, y, z), metres
        At least two, consecutive ones distinct.
    speed_m_s : float, m/s
    rate_hz : float, Hz (one epoch per sample)
    start_time_s : float, s
    """

    kind: Literal["trajectory"] = "trajectory"
    waypoints_m: tuple[Vec3, ...] = Field(min_length=2)
    speed_m_s: float = Field(gt=0)
    rate_hz: float = Field(gt=0)
    start_time_s: float = 0.0

    @model_validator(mode="after")
    def _distinct(self) -> TagTrajectory:
        seg = np.linalg.norm(np.diff(np.asarray(self.waypoints_m, dtype=float), axis=0), axis=1)
        if np.any(seg <= _GEOM_TOL_M):
            i = int(np.flatnonzero(seg <= _GEOM_TOL_M)[0])
            raise InvalidValueError(f"waypoints {i} and {i + 1} coincide; remove the duplicate")
        n = self._samples(float(seg.sum()))
        if n > _MAX_TAG_POSITIONS:
            raise InvalidValueError(
                f"trajectory has {n} samples (> {_MAX_TAG_POSITIONS}); check speed_m_s and rate_hz"
            )
        return self

    def _samples(self, length_m: float) -> int:
        return int(np.floor(length_m / self.speed_m_s * self.rate_hz + 1e-9)) + 1

    def positions(self, rng: RNGLike = None) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(m, 3)`` in metres and times ``(m,)`` in seconds.

        Samples are at ``t_k = k / rate_hz`` while the tag is on the path, the
        first at the first waypoint; the last waypoint is included only when
        the travel time is a whole number of sample periods.
        """
        wp = np.asarray(self.waypoints_m, dtype=float)
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))])
        t = np.arange(self._samples(float(cum[-1]))) / self.rate_hz
        s = np.minimum(self.speed_m_s * t, cum[-1])
        pos = np.column_stack([np.interp(s, cum, wp[:, k]) for k in range(3)])
        return pos, self.start_time_s + t


TagSpec = Annotated[TagPoints | TagGrid | TagTrajectory, Field(discriminator="kind")]


class Scene(_Frozen):
    """A ranging scene: anchors, obstructions and where the tag is.

    Attributes
    ----------
    name : str
        Also the ``session`` of every link.
    description : str
    anchors : sequence of Anchor (unique ids, at least one)
    walls : sequence of Wall
    people : sequence of Person
    obstacles : sequence of Wall (``kind: segment``) or BoxObstacle (``kind: box``)
    tags : TagPoints, TagGrid or TagTrajectory (``kind: points | grid | trajectory``)
    tag_id : str
    """

    name: str = Field(min_length=1)
    description: str = ""
    anchors: tuple[Anchor, ...] = Field(min_length=1)
    walls: tuple[Wall, ...] = ()
    people: tuple[Person, ...] = ()
    obstacles: tuple[Obstacle, ...] = ()
    tags: TagSpec
    tag_id: str = "T0"

    @model_validator(mode="after")
    def _unique_anchor_ids(self) -> Scene:
        ids = [a.id for a in self.anchors]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise InvalidValueError(f"anchor ids must be unique; repeated: {dup}")
        return self

    @property
    def anchor_ids(self) -> np.ndarray:
        """Anchor ids, ndarray of str, shape (n_anchors,)."""
        return np.array([a.id for a in self.anchors], dtype=str)

    @property
    def anchor_positions_m(self) -> np.ndarray:
        """Anchor positions, ndarray of shape (n_anchors, 3), metres."""
        return np.array([a.position_m for a in self.anchors], dtype=float)


# ---------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------
def scene_from_dict(raw: object, source: str = "<dict>") -> Scene:
    """Validate a mapping as a :class:`Scene`.

    Raises
    ------
    ConfigError
        Naming ``source`` and every invalid field.
    """
    if not isinstance(raw, dict):
        raise ConfigError(f"scene config {source} must be a mapping, got {type(raw).__name__}")
    try:
        return Scene.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(f"invalid scene config {source}: {format_validation_error(exc)}") from exc


def load_scene(path_or_name: str | Path) -> Scene:
    """Load a scene from a YAML file, or by name from ``configs/scenes``.

    Parameters
    ----------
    path_or_name : str or Path
        A path to a ``.yaml`` file, or the stem of a file in ``configs/scenes``
        (e.g. ``"office_4anchor"``).

    Raises
    ------
    ConfigError
        Unreadable file, unknown name (with the known names), invalid content.
    """
    path = Path(path_or_name)
    if not path.suffix and not path.exists():
        path = config_dir("scenes") / f"{path_or_name}.yaml"
        if not path.is_file():
            raise ConfigError(
                f"unknown scene {str(path_or_name)!r}; known scenes: {', '.join(list_scenes())}. "
                "Pass a path to a YAML file or add configs/scenes/<name>.yaml."
            )
    return scene_from_dict(read_yaml_mapping(path, "scene config"), str(path))


def list_scenes() -> list[str]:
    """Names of the scenes in ``configs/scenes``, sorted."""
    return sorted(p.stem for p in config_dir("scenes").glob("*.yaml"))


# ---------------------------------------------------------------------------
# links
# ---------------------------------------------------------------------------
def _material_labels() -> np.ndarray:
    """Joined material names for every bit mask over MATERIAL_PRIORITY."""
    k = len(MATERIAL_PRIORITY)
    labels = [
        "+".join(m for i, m in enumerate(MATERIAL_PRIORITY) if mask >> i & 1)
        for mask in range(1 << k)
    ]
    return np.array(labels, dtype=str)


_MATERIAL_LABELS = _material_labels()
_CONDITIONS = np.array(MATERIAL_PRIORITY + ("los",), dtype=str)


def _obstruction_tables(scene: Scene):
    walls = [*scene.walls, *(o for o in scene.obstacles if isinstance(o, Wall))]
    boxes = [o for o in scene.obstacles if isinstance(o, BoxObstacle)]
    people = list(scene.people)
    rank = np.array(
        [MATERIAL_PRIORITY.index(o.material) for o in (*walls, *people, *boxes)], dtype=np.int64
    )
    wall_args = (
        np.array([w.start_m for w in walls], dtype=float).reshape(-1, 2),
        np.array([w.end_m for w in walls], dtype=float).reshape(-1, 2),
        np.array([w.z_m or (-np.inf, np.inf) for w in walls], dtype=float).reshape(-1, 2),
        np.array([w.thickness_m for w in walls], dtype=float),
    )
    person_args = (
        np.array([p.centre_m for p in people], dtype=float).reshape(-1, 2),
        np.array([p.radius_m for p in people], dtype=float),
        np.array([(p.base_z_m, p.base_z_m + p.height_m) for p in people], dtype=float).reshape(
            -1, 2
        ),
    )
    box_args = (
        np.array([b.min_m for b in boxes], dtype=float).reshape(-1, 3),
        np.array([b.max_m for b in boxes], dtype=float).reshape(-1, 3),
    )
    return rank, wall_args, person_args, box_args


def _chunks(n: int) -> Iterator[slice]:
    for lo in range(0, n, _LINK_CHUNK):
        yield slice(lo, min(lo + _LINK_CHUNK, n))


def _obstructions(scene: Scene, anchor_pos: np.ndarray, tag_pos: np.ndarray):
    """Per link: condition, number of obstructions, joined materials, thickness."""
    rank, wall_args, person_args, box_args = _obstruction_tables(scene)
    n = len(anchor_pos)
    best = np.full(n, len(MATERIAL_PRIORITY), dtype=np.int64)
    count = np.zeros(n, dtype=np.int64)
    mask = np.zeros(n, dtype=np.int64)
    thick = np.zeros(n)
    if rank.size:
        for sl in _chunks(n):
            a, t = anchor_pos[sl], tag_pos[sl]
            crossed_w, len_w = wall_crossings(a, t, *wall_args)
            len_p = cylinder_chords(a, t, *person_args)
            len_b = box_chords(a, t, *box_args)
            crossed = np.concatenate([crossed_w, len_p > 0, len_b > 0], axis=1)
            length = np.concatenate([len_w, len_p, len_b], axis=1)
            best[sl] = np.where(crossed, rank, len(MATERIAL_PRIORITY)).min(axis=1)
            count[sl] = crossed.sum(axis=1)
            mask[sl] = np.bitwise_or.reduce(np.where(crossed, 1 << rank, 0), axis=1)
            thick[sl] = length.sum(axis=1)
    return _CONDITIONS[best], count, _MATERIAL_LABELS[mask], thick


def scene_links(scene: Scene, rng: RNGLike = None) -> LinkBatch:
    """All anchor x tag-position links of a scene, conditions from geometry.

    Parameters
    ----------
    scene : Scene
    rng : Generator, int or None
        Used only by random scene elements (``TagGrid.jitter_m``); a scene
        without them gives the same links for any ``rng``.

    Returns
    -------
    LinkBatch
        ``n_positions * n_anchors`` links, epoch-major.  ``condition`` is the
        highest-priority material crossed (:data:`MATERIAL_PRIORITY`) or
        ``"los"``.  ``extra`` holds, per link: ``n_obstructions`` (int64),
        ``obstacle_materials`` (the distinct materials crossed, by priority,
        joined with ``"+"``; ``""`` for LOS), ``obstacle_thickness_m`` (total
        material crossed along the path, metres) and ``condition_source``
        (``"geometry"``).

    Examples
    --------
    >>> scene = scene_from_dict({
    ...     "name": "demo",
    ...     "anchors": [{"id": "A0", "position_m": [0, 0, 1]}],
    ...     "walls": [{"start_m": [2, -1], "end_m": [2, 1], "material": "concrete", "thickness_m": 0.3}],
    ...     "tags": {"kind": "points", "positions_m": [[1, 0, 1], [3, 0, 1]]},
    ... })
    >>> scene_links(scene).condition.tolist()
    ['los', 'concrete']
    """
    if not isinstance(scene, Scene):
        raise InvalidTypeError(f"scene must be a Scene (see load_scene); got {type(scene).__name__}")
    positions, times = scene.tags.positions(as_generator(rng))
    n_anchor = len(scene.anchors)
    n_pos = len(positions)
    n = n_pos * n_anchor
    anchor_pos = np.tile(scene.anchor_positions_m, (n_pos, 1))
    tag_pos = np.repeat(positions, n_anchor, axis=0)
    condition, count, materials, thickness = _obstructions(scene, anchor_pos, tag_pos)
    return LinkBatch(
        anchor_pos_m=anchor_pos,
        tag_pos_m=tag_pos,
        anchor_id=np.tile(scene.anchor_ids, n_pos),
        tag_id=np.full(n, scene.tag_id),
        condition=condition,
        session=np.full(n, scene.name),
        epoch=np.repeat(np.arange(n_pos, dtype=np.int64), n_anchor),
        time_s=np.repeat(np.asarray(times, dtype=np.float64), n_anchor),
        extra={
            "n_obstructions": count,
            "obstacle_materials": materials,
            "obstacle_thickness_m": thickness,
            "condition_source": np.full(n, "geometry"),
        },
    )



def check_link_distances(scene: Scene, links: LinkBatch) -> None:
    """Refuse a tag position on (within :data:`MIN_LINK_DISTANCE_M` of) an anchor: no range exists there.

    Raises
    ------
    ConfigError
        Naming the scene, the tag position, the anchor and how many links break it.
    """
    n_anchor = len(scene.anchors)
    anchor_pos, tag_pos = links.anchor_pos_m, links.tag_pos_m
    n = len(links)
    gap = np.linalg.norm(anchor_pos - tag_pos, axis=1)
    bad = ~(gap >= MIN_LINK_DISTANCE_M)  # NaN too (a trajectory that computes one)
    if bad.any():
        i = int(np.argmax(bad))
        raise ConfigError(
            f"scene {scene.name!r}: tag position {i // n_anchor} {tuple(round(float(v), 4) for v in tag_pos[i])} "
            f"is {'not finite' if not np.isfinite(gap[i]) else f'{gap[i]:.3g} m from'} anchor "
            f"{str(links.anchor_id[i])!r}; a range needs the tag at least {MIN_LINK_DISTANCE_M:g} m from "
            f"every anchor ({int(bad.sum())} of {n} links)"
        )


# ---------------------------------------------------------------------------
# P4-style random NLOS share per epoch
# ---------------------------------------------------------------------------
def _nlos_count(q: float, n: np.ndarray, rounding: str) -> np.ndarray:
    x = q * n
    # the 1e-9 keeps 0.29 * 100 = 28.999999999999996 at 29
    if rounding == "round":
        return np.floor(x + 0.5 + 1e-9).astype(np.int64)
    return np.floor(x + 1e-9).astype(np.int64)


def assign_nlos_fraction(
    links: LinkBatch,
    q: float,
    rng: RNGLike = None,
    *,
    materials: tuple[str, ...] = ("human", "concrete"),
    rounding: Literal["round", "floor"] = "round",
) -> LinkBatch:
    """Make a fixed share of the anchors NLOS at every epoch, at random (P4 sec. IV).

    For every (session, epoch) group of ``N`` links, ``k`` links chosen
    uniformly at random get an NLOS condition, with the material drawn
    uniformly from ``materials``; the others become ``"los"``.  Geometry is
    ignored: this replaces whatever condition the links had.

    Parameters
    ----------
    links : LinkBatch
    q : float
        Share of NLOS anchors per epoch, in [0, 1] (P4: 0, 0.3, 0.5).
    rng : Generator, int or None
    materials : tuple of str
        NLOS materials to draw from (default: P4's database, human body and
        concrete wall).
    rounding : {"round", "floor"}
        ``k = round(q * N)`` with halves rounded up (1.5 -> 2, 2.5 -> 3; unlike
        Python's ``round``), or ``"floor"``: ``k = floor(q * N)``, the text of
        P4 sec. IV.

    Returns
    -------
    LinkBatch
        With new ``condition`` and ``extra`` entries ``n_obstructions`` (1 or
        0), ``obstacle_materials`` (the material or ``""``),
        ``obstacle_thickness_m`` (NaN for NLOS: not modelled; 0 for LOS) and
        ``condition_source`` (``"fraction"``).

    Examples
    --------
    >>> lb = LinkBatch.from_positions(np.zeros((10, 3)), [5.0, 0.0, 1.0], epoch=np.repeat([0, 1], 5))
    >>> out = assign_nlos_fraction(lb, 0.4, rng=0)
    >>> [int((out.condition[out.epoch == e] != "los").sum()) for e in (0, 1)]
    [2, 2]
    """
    if not isinstance(links, LinkBatch):
        raise InvalidTypeError(f"links must be a LinkBatch; got {type(links).__name__}")
    q = float(q)
    if not 0.0 <= q <= 1.0:
        raise InvalidValueError(f"q is the share of NLOS anchors per epoch and must be in [0, 1]; got {q}")
    if rounding not in ("round", "floor"):
        raise InvalidValueError(f"rounding must be 'round' or 'floor'; got {rounding!r}")
    materials = tuple(materials)
    if not materials:
        raise InvalidValueError("materials must name at least one NLOS material")
    for m in materials:
        if m not in MATERIAL_PRIORITY:
            raise InvalidValueError(
                f"unknown material {m!r} in materials; known materials: {', '.join(MATERIAL_PRIORITY)}"
            )
    gen = as_generator(rng)
    n = len(links)
    _, session_code = np.unique(links.session, return_inverse=True)
    epoch = np.asarray(links.epoch, dtype=np.int64)
    span = int(epoch.max() - epoch.min()) + 1 if n else 1
    _, group = np.unique(
        session_code.ravel() * span + (epoch - (epoch.min() if n else 0)), return_inverse=True
    )
    group = group.ravel()
    size = np.bincount(group)
    k = _nlos_count(q, size, rounding)

    # random order within each group: the first k of every group are NLOS
    u = gen.random(n)
    order = np.lexsort((u, group))
    starts = np.concatenate([[0], np.cumsum(size)[:-1]])
    rank = np.arange(n) - starts[group[order]]
    nlos = np.empty(n, dtype=bool)
    nlos[order] = rank < k[group[order]]
    material = np.asarray(materials, dtype=str)[gen.integers(len(materials), size=n)]

    extra = dict(links.extra)
    extra.update(
        n_obstructions=nlos.astype(np.int64),
        obstacle_materials=np.where(nlos, material, ""),
        obstacle_thickness_m=np.where(nlos, np.nan, 0.0),
        condition_source=np.full(n, "fraction"),
    )
    return links.with_(condition=np.where(nlos, material, "los"), extra=extra)
