"""Random multi-room floor plans with moving people, for the anchor-selection environment.

A :class:`FloorPlan` is a rectangular building split into a grid of rooms by
interior walls (concrete or drywall, each with one doorway per room boundary),
closed by concrete exterior walls, with anchors mounted on the room walls.
:func:`random_floor_plan` draws one from a generator; everything about the
building (size, rooms, materials, doorways, anchors) is a function of that
generator only, so a floor plan is identified by its seed
(:data:`FLOOR_PLAN_SEEDS` splits the seeds into disjoint training and
evaluation ranges).

:func:`walk` draws a path through the rooms (via the doorways) sampled at a
fixed rate -- the tag's trajectory and those of the people walking around --
and :func:`link_obstructions` decides, per (epoch, anchor) link, what the
straight anchor-tag path crosses: the walls (:func:`uwbml.sim.geometry.wall_crossings`)
and the people, who move every epoch (:func:`uwbml.sim.geometry.cylinder_chords`
in each person's frame).  The link's condition is the crossed material of
highest priority (:data:`uwbml.sim.scene.MATERIAL_PRIORITY`, as
:func:`uwbml.sim.scene.scene_links` decides it), ``"los"`` when nothing is
crossed.  :meth:`FloorPlan.scene` gives the same building as a static
:class:`~uwbml.sim.scene.Scene` (people frozen at one epoch), for the simulator
and for checking the dynamic conditions against :func:`~uwbml.sim.scene.scene_links`.

Materials are those with a fitted error distribution in the empirical error
table (P2 TABLE VII: ``concrete``, ``drywall``, ``human``), so the fast
empirical measurement mode covers every link; thicknesses are the thesis P2
setup's (concrete 29 cm, gypsum 12.5 cm; ``configs/obstacles/materials.yaml``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InvalidValueError
from ..rng import RNGLike, as_generator
from ..sim.geometry import cylinder_chords, wall_crossings
from ..sim.scene import MATERIAL_PRIORITY, Anchor, Person, Scene, TagPoints, Wall

__all__ = [
    "FLOOR_PLAN_SEEDS",
    "WALL_THICKNESS_M",
    "FloorPlan",
    "LinkGeometry",
    "random_floor_plan",
    "floor_plan_from_seed",
    "walk",
    "carrier_positions",
    "link_obstructions",
]

#: Disjoint seed ranges ``[low, high)`` of the training and the evaluation floor plans.
FLOOR_PLAN_SEEDS: dict[str, tuple[int, int]] = {
    "train": (0, 1_000_000),
    "eval": (1_000_000, 2_000_000),
}

#: Wall thickness per material, metres (thesis P2 setup: gypsum 12.5 cm, concrete 29 cm).
WALL_THICKNESS_M: dict[str, float] = {"concrete": 0.29, "drywall": 0.125}

_MIN_ROOM_M = 3.0  # narrowest room side
_DOOR_WIDTH_M = (0.9, 1.2)
_DOOR_MARGIN_M = 0.3  # door edge to wall end
_ANCHOR_INSET_M = 0.15  # anchor to its wall
_ANCHOR_HEIGHT_M = (0.4, 2.7)
_WALK_INSET_M = 0.6  # walkers keep this far from the walls
_DOOR_APPROACH_M = 0.5  # walkers line up this far in front of a doorway


@dataclass(frozen=True)
class FloorPlan:
    """A building: rooms, walls with materials and doorways, anchors.

    Attributes
    ----------
    width_m, depth_m, height_m : float
        Outer size (x, y) and storey height, metres.
    rooms : ndarray of shape (n_rooms, 4)
        ``(x_min, y_min, x_max, y_max)`` per room, metres.
    doors : ndarray of shape (n_doors, 2)
        Doorway centres ``(x, y)``, metres.
    door_rooms : ndarray of int, shape (n_doors, 2)
        The two rooms each doorway joins.
    door_normal : ndarray of shape (n_doors, 2)
        Unit normal of the doorway's wall, pointing from ``door_rooms[:, 0]`` to ``door_rooms[:, 1]``.
    wall_start_m, wall_end_m : ndarray of shape (n_walls, 2)
        Wall segments (doorways are gaps between segments), metres.
    wall_material : ndarray of str, shape (n_walls,)
    wall_thickness_m : ndarray of shape (n_walls,)
    anchor_positions_m : ndarray of shape (n_anchors, 3)
    anchor_room : ndarray of int, shape (n_anchors,)
    seed : int or None
        The seed it was drawn from (:func:`floor_plan_from_seed`), if any.
    """

    width_m: float
    depth_m: float
    height_m: float
    rooms: np.ndarray
    doors: np.ndarray
    door_rooms: np.ndarray
    door_normal: np.ndarray
    wall_start_m: np.ndarray
    wall_end_m: np.ndarray
    wall_material: np.ndarray
    wall_thickness_m: np.ndarray
    anchor_positions_m: np.ndarray
    anchor_room: np.ndarray
    seed: int | None = None

    @property
    def n_anchors(self) -> int:
        return int(len(self.anchor_positions_m))

    @property
    def n_rooms(self) -> int:
        return int(len(self.rooms))

    @property
    def wall_rank(self) -> np.ndarray:
        """Priority index (:data:`MATERIAL_PRIORITY`) of every wall's material."""
        return np.array([MATERIAL_PRIORITY.index(m) for m in self.wall_material], dtype=np.int64)

    def room_of(self, xy_m: np.ndarray) -> np.ndarray:
        """Room index of each point ``(..., 2)`` (-1 outside every room)."""
        xy = np.asarray(xy_m, dtype=float)
        r = self.rooms
        inside = (
            (xy[..., None, 0] >= r[:, 0])
            & (xy[..., None, 0] <= r[:, 2])
            & (xy[..., None, 1] >= r[:, 1])
            & (xy[..., None, 1] <= r[:, 3])
        )
        return np.where(inside.any(-1), inside.argmax(-1), -1)

    def scene(
        self,
        tag_positions_m: np.ndarray,
        people_xy_m: np.ndarray | None = None,
        *,
        name: str = "floorplan",
        person_radius_m: float = 0.2,
        person_height_m: float = 1.75,
    ) -> Scene:
        """This building as a static :class:`~uwbml.sim.scene.Scene`.

        Parameters
        ----------
        tag_positions_m : ndarray of shape (m, 3)
            One epoch per position.
        people_xy_m : ndarray of shape (n_people, 2), optional
            People standing still at these floor positions.
        """
        walls = [
            Wall(start_m=tuple(s), end_m=tuple(e), material=str(m), thickness_m=float(t), name=f"w{i}")
            for i, (s, e, m, t) in enumerate(
                zip(self.wall_start_m, self.wall_end_m, self.wall_material, self.wall_thickness_m, strict=True)
            )
        ]
        people = [
            Person(centre_m=tuple(c), radius_m=person_radius_m, height_m=person_height_m, name=f"p{i}")
            for i, c in enumerate(np.zeros((0, 2)) if people_xy_m is None else np.asarray(people_xy_m))
        ]
        anchors = [Anchor(id=f"A{i}", position_m=tuple(p)) for i, p in enumerate(self.anchor_positions_m)]
        return Scene(
            name=name,
            anchors=tuple(anchors),
            walls=tuple(walls),
            people=tuple(people),
            tags=TagPoints(positions_m=tuple(map(tuple, np.asarray(tag_positions_m, dtype=float)))),
        )


def _splits(rng: np.random.Generator, length_m: float, n: int) -> np.ndarray:
    """``n + 1`` boundaries from 0 to ``length_m`` with every part >= _MIN_ROOM_M."""
    free = length_m - n * _MIN_ROOM_M
    parts = _MIN_ROOM_M + free * rng.dirichlet(np.full(n, 4.0))
    return np.concatenate([[0.0], np.cumsum(parts)])


def random_floor_plan(
    rng: RNGLike,
    n_anchors: int,
    n_rooms: int | None = None,
    *,
    p_concrete: float = 0.35,
    seed: int | None = None,
) -> FloorPlan:
    """Draw a multi-room floor plan with anchors on the room walls.

    The building is ``width x depth`` (10-22 m x 8-14 m, 3 m high), split into
    a grid of ``n_rooms`` rooms (one row up to 3 rooms, two rows beyond; the
    last row may hold fewer rooms than the grid has columns, its last room then
    being wider).  Every boundary between two rooms is a wall with one doorway
    (0.9-1.2 m wide, at a random place); interior walls are concrete with
    probability ``p_concrete`` and drywall otherwise, exterior walls concrete.
    Anchors are spread over the rooms (as evenly as the count allows), each
    0.15 m inside a wall at an evenly spaced, jittered place along its room's
    perimeter and a random height in 0.4-2.7 m (varied heights keep 3-D
    fixes non-coplanar).

    Parameters
    ----------
    rng : Generator, int or None
    n_anchors : int
        8 to 16 (the environment's range); at least 4 here.
    n_rooms : int, optional
        1 to 8; default drawn uniformly from 2-6.
    p_concrete : float
        Share of concrete interior walls, in [0, 1].
    seed : int, optional
        Recorded as :attr:`FloorPlan.seed`.

    Returns
    -------
    FloorPlan

    Examples
    --------
    >>> plan = random_floor_plan(0, 12, n_rooms=4)
    >>> plan.n_anchors, plan.n_rooms, sorted(set(plan.wall_material.tolist()))[:1]
    (12, 4, ['concrete'])
    """
    gen = as_generator(rng)
    n_anchors = int(n_anchors)
    if n_anchors < 4:
        raise InvalidValueError(f"n_anchors must be >= 4 for a 3-D fix, got {n_anchors}")
    if n_rooms is None:
        n_rooms = int(gen.integers(2, 7))
    if not 1 <= int(n_rooms) <= 8:
        raise InvalidValueError(f"n_rooms must be in 1..8, got {n_rooms}")
    if not 0.0 <= p_concrete <= 1.0:
        raise InvalidValueError(f"p_concrete must be in [0, 1], got {p_concrete}")
    n_rooms = int(n_rooms)
    n_rows = 1 if n_rooms <= 3 else 2
    n_cols = int(np.ceil(n_rooms / n_rows))
    width = max(float(gen.uniform(10.0, 22.0)), n_cols * _MIN_ROOM_M + 1.0)
    depth = max(float(gen.uniform(8.0, 14.0)), n_rows * _MIN_ROOM_M + 1.0)
    ys = _splits(gen, depth, n_rows)
    rooms: list[tuple[float, float, float, float]] = []
    row_cols: list[np.ndarray] = []
    for j in range(n_rows):
        cols = n_cols if j < n_rows - 1 else n_rooms - n_cols * (n_rows - 1)
        xs = _splits(gen, width, cols)
        row_cols.append(xs)
        rooms.extend((xs[i], ys[j], xs[i + 1], ys[j + 1]) for i in range(cols))
    rooms_a = np.array(rooms)

    starts: list[tuple[float, float]] = []
    ends: list[tuple[float, float]] = []
    mats: list[str] = []
    doors, door_rooms, normals = [], [], []

    def wall_with_door(p0, p1, room_a, room_b, normal):
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        length = float(np.linalg.norm(p1 - p0))
        unit = (p1 - p0) / length
        w = float(gen.uniform(*_DOOR_WIDTH_M))
        lo = _DOOR_MARGIN_M
        hi = max(lo, length - _DOOR_MARGIN_M - w)
        s = float(gen.uniform(lo, hi))
        material = "concrete" if gen.random() < p_concrete else "drywall"
        for a, b in ((0.0, s), (s + w, length)):
            if b - a > 1e-3:
                starts.append(tuple(p0 + a * unit))
                ends.append(tuple(p0 + b * unit))
                mats.append(material)
        doors.append(p0 + (s + 0.5 * w) * unit)
        door_rooms.append((room_a, room_b))
        normals.append(normal)

    room_index = 0
    first_of_row = []
    for j in range(n_rows):
        first_of_row.append(room_index)
        xs = row_cols[j]
        for i in range(1, len(xs) - 1):  # vertical walls between neighbours in a row
            wall_with_door((xs[i], ys[j]), (xs[i], ys[j + 1]), room_index + i - 1, room_index + i, (1.0, 0.0))
        room_index += len(xs) - 1
    for j in range(n_rows - 1):  # horizontal walls between rows: one piece per overlap
        below, above = row_cols[j], row_cols[j + 1]
        cuts = np.unique(np.concatenate([below, above]))
        cuts = cuts[(cuts >= 0) & (cuts <= width)]
        for x0, x1 in zip(cuts[:-1], cuts[1:], strict=True):
            if x1 - x0 < 1e-6:
                continue
            mid = 0.5 * (x0 + x1)
            ra = first_of_row[j] + int(np.searchsorted(below, mid) - 1)
            rb = first_of_row[j + 1] + int(np.searchsorted(above, mid) - 1)
            if x1 - x0 >= 2 * _DOOR_MARGIN_M + _DOOR_WIDTH_M[1]:
                wall_with_door((x0, ys[j + 1]), (x1, ys[j + 1]), ra, rb, (0.0, 1.0))
            else:  # too short for a door: a plain wall piece
                starts.append((x0, ys[j + 1]))
                ends.append((x1, ys[j + 1]))
                mats.append("concrete" if gen.random() < p_concrete else "drywall")
    corners = [(0.0, 0.0), (width, 0.0), (width, depth), (0.0, depth), (0.0, 0.0)]
    for a, b in zip(corners[:-1], corners[1:], strict=True):
        starts.append(a)
        ends.append(b)
        mats.append("concrete")

    # anchors: as even a share per room as possible, spread along each room's perimeter
    per_room = np.full(n_rooms, n_anchors // n_rooms)
    per_room[gen.permutation(n_rooms)[: n_anchors % n_rooms]] += 1
    anchor_pos, anchor_room = [], []
    for r, m in enumerate(per_room):
        if m == 0:
            continue
        x0, y0, x1, y1 = rooms_a[r] + np.array([1, 1, -1, -1]) * _ANCHOR_INSET_M
        w, h = x1 - x0, y1 - y0
        perim = 2 * (w + h)
        s = (gen.random() + np.arange(m) + gen.uniform(-0.25, 0.25, m)) / m % 1.0 * perim
        x = np.select([s < w, s < w + h, s < 2 * w + h], [x0 + s, x1, x1 - (s - w - h)], x0)
        y = np.select([s < w, s < w + h, s < 2 * w + h], [y0, y0 + (s - w), y1], y1 - (s - 2 * w - h))
        z = gen.uniform(*_ANCHOR_HEIGHT_M, m)
        anchor_pos.append(np.column_stack([x, y, z]))
        anchor_room.append(np.full(m, r))
    mats_a = np.array(mats, dtype=str)
    return FloorPlan(
        width_m=width,
        depth_m=depth,
        height_m=3.0,
        rooms=rooms_a,
        doors=np.array(doors, dtype=float).reshape(-1, 2),
        door_rooms=np.array(door_rooms, dtype=np.int64).reshape(-1, 2),
        door_normal=np.array(normals, dtype=float).reshape(-1, 2),
        wall_start_m=np.array(starts, dtype=float),
        wall_end_m=np.array(ends, dtype=float),
        wall_material=mats_a,
        wall_thickness_m=np.array([WALL_THICKNESS_M[m] for m in mats_a]),
        anchor_positions_m=np.concatenate(anchor_pos),
        anchor_room=np.concatenate(anchor_room),
        seed=seed,
    )


def floor_plan_from_seed(seed: int, n_anchors: int, n_rooms: int | None = None) -> FloorPlan:
    """The floor plan of ``seed`` (same seed and arguments: same building)."""
    return random_floor_plan(np.random.default_rng(int(seed)), n_anchors, n_rooms, seed=int(seed))


def _room_point(gen: np.random.Generator, room: np.ndarray) -> np.ndarray:
    x0, y0, x1, y1 = room
    m = _WALK_INSET_M
    return np.array([gen.uniform(x0 + m, x1 - m), gen.uniform(y0 + m, y1 - m)])


def walk(
    plan: FloorPlan,
    rng: RNGLike,
    n_samples: int,
    *,
    rate_hz: float = 10.0,
    speed_m_s: tuple[float, float] = (0.6, 1.4),
    p_change_room: float = 0.5,
) -> np.ndarray:
    """A walk through the building sampled at ``rate_hz``: floor positions ``(n_samples, 2)``.

    Waypoints are random points in a room (0.6 m from its walls); after each, the
    walker moves on to a neighbouring room with probability ``p_change_room``,
    passing its doorway straight (0.5 m in front of it, its centre, 0.5 m
    behind it), so the path never goes through a wall.  The speed is constant,
    drawn from ``speed_m_s``.
    """
    gen = as_generator(rng)
    speed = float(gen.uniform(*speed_m_s))
    need = speed * n_samples / rate_hz + 1.0
    room = int(gen.integers(plan.n_rooms))
    pts = [_room_point(gen, plan.rooms[room])]
    length = 0.0
    while length < need:
        nxt: list[np.ndarray] = []
        doors = np.flatnonzero((plan.door_rooms == room).any(axis=1))
        if doors.size and gen.random() < p_change_room:
            d = int(doors[gen.integers(0, len(doors))])  # gen.choice(doors)'s draw, without its overhead
            sign = 1.0 if plan.door_rooms[d, 0] == room else -1.0
            n = plan.door_normal[d] * sign
            nxt += [plan.doors[d] - _DOOR_APPROACH_M * n, plan.doors[d], plan.doors[d] + _DOOR_APPROACH_M * n]
            room = int(plan.door_rooms[d, 1] if sign > 0 else plan.door_rooms[d, 0])
        nxt.append(_room_point(gen, plan.rooms[room]))
        for p in nxt:
            length += float(np.linalg.norm(p - pts[-1]))
            pts.append(p)
    wp = np.array(pts)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))])
    s = speed * np.arange(n_samples) / rate_hz
    return np.column_stack([np.interp(s, cum, wp[:, 0]), np.interp(s, cum, wp[:, 1])])


def carrier_positions(tag_xy_m: np.ndarray, offset_m: float = 0.3) -> np.ndarray:
    """Floor position of the person carrying the tag: ``offset_m`` behind it.

    The tag is held in front of the body, so the carrier stands behind it along
    the walking direction (the direction of the next sample; the last sample
    keeps the previous one's).
    """
    xy = np.asarray(tag_xy_m, dtype=float)
    step = np.diff(xy, axis=0)
    step = np.concatenate([step, step[-1:]]) if len(step) else np.zeros_like(xy)
    norm = np.linalg.norm(step, axis=1, keepdims=True)
    heading = np.divide(step, norm, out=np.tile([1.0, 0.0], (len(xy), 1)), where=norm > 1e-9)
    return xy - offset_m * heading


@dataclass(frozen=True)
class LinkGeometry:
    """What every (epoch, anchor) link crosses; arrays of shape (n_epochs, n_anchors).

    Attributes
    ----------
    condition : ndarray of str
        Highest-priority material crossed, ``"los"`` if none.
    true_distance_m : ndarray
    wall_crossed : ndarray of bool, shape (n_epochs, n_anchors, n_walls)
    human_crossed : ndarray of int
        Number of people on the path.
    thickness_m : ndarray
        Total material crossed along the path (walls at their incidence + body chords), metres.
    """

    condition: np.ndarray
    true_distance_m: np.ndarray
    wall_crossed: np.ndarray
    human_crossed: np.ndarray
    thickness_m: np.ndarray

    @property
    def los(self) -> np.ndarray:
        return self.condition == "los"


_CONDITIONS = np.array(MATERIAL_PRIORITY + ("los",), dtype=str)
_HUMAN_RANK = MATERIAL_PRIORITY.index("human")


def link_obstructions(
    plan: FloorPlan,
    tag_positions_m: np.ndarray,
    people_xy_m: np.ndarray,
    *,
    person_radius_m: float = 0.2,
    person_height_m: float = 1.75,
) -> LinkGeometry:
    """Geometric NLOS of every (epoch, anchor) link with walls and moving people.

    Parameters
    ----------
    plan : FloorPlan
    tag_positions_m : ndarray of shape (T, 3)
    people_xy_m : ndarray of shape (T, P, 2)
        Floor position of every person at every epoch (P may be 0).

    Returns
    -------
    LinkGeometry
        Arrays of shape (T, N); conditions by :data:`MATERIAL_PRIORITY` like
        :func:`uwbml.sim.scene.scene_links`.
    """
    tag = np.asarray(tag_positions_m, dtype=float)
    people = np.asarray(people_xy_m, dtype=float).reshape(len(tag), -1, 2)
    n_t, n_a = len(tag), plan.n_anchors
    a = np.broadcast_to(plan.anchor_positions_m, (n_t, n_a, 3)).reshape(-1, 3)
    t = np.repeat(tag, n_a, axis=0)
    walls_z = np.tile([-np.inf, np.inf], (len(plan.wall_start_m), 1))
    crossed, in_wall = wall_crossings(a, t, plan.wall_start_m, plan.wall_end_m, walls_z, plan.wall_thickness_m)
    rank = np.where(crossed, plan.wall_rank, len(MATERIAL_PRIORITY)).min(axis=1)
    n_human = np.zeros(len(a), dtype=np.int64)
    chord_sum = np.zeros(len(a))
    n_p = people.shape[1]
    if n_p:
        # every person in its own frame (it moves every epoch): the path's ends minus the
        # person's floor position, one cylinder at the origin.  All (link, person) pairs go
        # through one call: the same elementwise operations as one call per person, so the
        # same values; the sums over people stay in person order
        shift = np.zeros((len(a), n_p, 3))
        shift[..., :2] = np.repeat(people, n_a, axis=0)
        chords = cylinder_chords(
            (a[:, None, :] - shift).reshape(-1, 3), (t[:, None, :] - shift).reshape(-1, 3),
            np.zeros((1, 2)), np.array([person_radius_m]), np.array([[0.0, person_height_m]]),
        ).reshape(len(a), n_p)
        for p in range(n_p):
            n_human += chords[:, p] > 0
            chord_sum += chords[:, p]
    rank = np.where(n_human > 0, np.minimum(rank, _HUMAN_RANK), rank)
    shape = (n_t, n_a)
    return LinkGeometry(
        condition=_CONDITIONS[rank].reshape(shape),
        true_distance_m=np.linalg.norm(a - t, axis=1).reshape(shape),
        wall_crossed=crossed.reshape(n_t, n_a, -1),
        human_crossed=n_human.reshape(shape),
        thickness_m=(in_wall.sum(axis=1) + chord_sum).reshape(shape),
    )
