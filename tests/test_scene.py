"""Scene geometry against closed-form intersections, tag layouts and NLOS shares."""

from __future__ import annotations

import numpy as np
import pytest

from uwbml.errors import ConfigError
from uwbml.sim.links import LinkBatch
from uwbml.sim.scene import (
    MATERIAL_PRIORITY,
    Scene,
    assign_nlos_fraction,
    box_chords,
    cylinder_chords,
    list_scenes,
    load_scene,
    scene_from_dict,
    scene_links,
    wall_crossings,
)

# lengths are a few float64 operations on metre-scale coordinates
GEOM_ATOL_M = 1e-12


def make_scene(**parts) -> Scene:
    raw = {
        "name": "t",
        "anchors": [{"id": "A0", "position_m": [0.0, 0.0, 1.0]}],
        "tags": {"kind": "points", "positions_m": [[4.0, 0.0, 1.0]]},
    }
    raw.update(parts)
    return scene_from_dict(raw)


def wall(x=2.0, material="concrete", thickness=0.3, z=None, half_length=10.0):
    w = {
        "start_m": [x, -half_length],
        "end_m": [x, half_length],
        "material": material,
        "thickness_m": thickness,
    }
    if z is not None:
        w["z_m"] = z
    return w


# ---------------------------------------------------------------------------
# geometry kernels
# ---------------------------------------------------------------------------
def test_wall_at_45_degrees_is_thickness_over_cos45():
    crossed, length = wall_crossings(
        np.array([[0.0, 0.0, 1.0]]),
        np.array([[4.0, 4.0, 1.0]]),
        np.array([[2.0, -10.0]]),
        np.array([[2.0, 10.0]]),
        np.array([[-np.inf, np.inf]]),
        np.array([0.3]),
    )
    assert crossed[0, 0]
    np.testing.assert_allclose(length[0, 0], 0.3 / np.cos(np.pi / 4), atol=GEOM_ATOL_M)


def test_wall_incidence_includes_elevation():
    # path (4, 0, 3): cos(incidence) against the x-normal is 4/5
    _, length = wall_crossings(
        np.array([[0.0, 0.0, 0.0]]),
        np.array([[4.0, 0.0, 3.0]]),
        np.array([[2.0, -1.0]]),
        np.array([[2.0, 1.0]]),
        np.array([[-np.inf, np.inf]]),
        np.array([0.2]),
    )
    np.testing.assert_allclose(length[0, 0], 0.2 * 5 / 4, atol=GEOM_ATOL_M)


def test_wall_misses_parallel_short_and_endpoint_paths():
    starts = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [0.0, 5.0, 1.0]])
    ends = np.array([[0.0, 4.0, 1.0], [1.9, 0.0, 1.0], [4.0, 0.0, 1.0], [4.0, 5.0, 1.0]])
    crossed, length = wall_crossings(
        starts,
        ends,
        np.array([[2.0, -1.0]]),
        np.array([[2.0, 1.0]]),
        np.array([[-np.inf, np.inf]]),
        np.array([0.1]),
    )
    # parallel; stops short; starts on the wall plane; passes beyond the wall's end
    np.testing.assert_array_equal(crossed[:, 0], [False, False, False, False])
    np.testing.assert_array_equal(length[:, 0], 0.0)


def test_unbounded_walls_skip_the_height_test_without_changing_a_value():
    """Walls of unbounded height skip the crossing-height test: the same crossings and lengths,
    bit for bit, as walls bounded far outside the paths; a path with a NaN height keeps the test
    (it crosses nothing either way)."""
    rng = np.random.default_rng(5)
    starts = rng.uniform(-5, 5, (400, 3))
    ends = rng.uniform(-5, 5, (400, 3))
    w0, w1 = rng.uniform(-5, 5, (12, 2)), rng.uniform(-5, 5, (12, 2))
    thick = rng.uniform(0.1, 0.3, 12)
    free = wall_crossings(starts, ends, w0, w1, np.tile([-np.inf, np.inf], (12, 1)), thick)
    tall = wall_crossings(starts, ends, w0, w1, np.tile([-1e6, 1e6], (12, 1)), thick)
    assert 0 < free[0].sum() < free[0].size  # some cross, some do not
    for a, b in zip(free, tall, strict=True):
        np.testing.assert_array_equal(a, b, strict=True)
    ends[0, 2] = np.nan
    crossed, length = wall_crossings(starts, ends, w0, w1, np.tile([-np.inf, np.inf], (12, 1)), thick)
    assert not crossed[0].any() and not length[0].any()
    np.testing.assert_array_equal(crossed[1:], free[0][1:])


def test_cylinder_chord_through_the_axis_is_the_diameter():
    chords = cylinder_chords(
        np.array([[0.0, 0.0, 1.0], [0.0, 0.3, 1.0], [0.0, 0.0, 2.0]]),
        np.array([[4.0, 0.0, 1.0], [4.0, 0.3, 1.0], [4.0, 0.0, 2.0]]),
        np.array([[2.0, 0.0]]),
        np.array([0.2]),
        np.array([[0.0, 1.75]]),
    )
    # through the axis; 0.3 m off-axis misses r = 0.2; above the head misses
    np.testing.assert_allclose(chords[:, 0], [0.4, 0.0, 0.0], atol=GEOM_ATOL_M)


def test_cylinder_chord_off_axis_closed_form():
    offset = 0.1
    chords = cylinder_chords(
        np.array([[0.0, offset, 1.0]]),
        np.array([[4.0, offset, 1.0]]),
        np.array([[2.0, 0.0]]),
        np.array([0.2]),
        np.array([[0.0, 1.75]]),
    )
    np.testing.assert_allclose(chords[0, 0], 2 * np.sqrt(0.2**2 - offset**2), atol=GEOM_ATOL_M)


def test_box_chord_slab_method():
    chords = box_chords(
        np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 3.0], [1.5, 0.0, 1.0]]),
        np.array([[4.0, 0.0, 1.0], [4.0, 0.0, 3.0], [4.0, 0.0, 1.0]]),
        np.array([[1.0, -1.0, 0.0]]),
        np.array([[2.0, 1.0, 2.0]]),
    )
    # straight through; above the box; starting inside the box
    np.testing.assert_allclose(chords[:, 0], [1.0, 0.0, 0.5], atol=GEOM_ATOL_M)


# ---------------------------------------------------------------------------
# conditions from scenes
# ---------------------------------------------------------------------------
def test_scene_wall_at_45_degrees_sets_condition_and_thickness():
    scene = make_scene(
        walls=[wall()], tags={"kind": "points", "positions_m": [[4.0, 4.0, 1.0], [1.0, 1.0, 1.0]]}
    )
    links = scene_links(scene, rng=0)
    np.testing.assert_array_equal(links.condition, ["concrete", "los"])
    np.testing.assert_allclose(
        links.extra["obstacle_thickness_m"], [0.3 * np.sqrt(2), 0.0], atol=GEOM_ATOL_M
    )
    np.testing.assert_array_equal(links.extra["n_obstructions"], [1, 0])
    np.testing.assert_array_equal(links.extra["obstacle_materials"], ["concrete", ""])


def test_path_above_a_half_wall_is_los():
    half = wall(material="wood", thickness=0.05, z=[0.0, 1.2])
    scene = make_scene(
        anchors=[
            {"id": "A0", "position_m": [0.0, 0.0, 2.5]},
            {"id": "A1", "position_m": [0.0, 0.0, 0.5]},
        ],
        walls=[half],
        tags={"kind": "points", "positions_m": [[4.0, 0.0, 2.0]]},
    )
    links = scene_links(scene)
    # A0: crosses x = 2 at z = 2.25 > 1.2; A1: at z = 1.25 > 1.2 too (just above)
    np.testing.assert_array_equal(links.condition, ["los", "los"])
    low = make_scene(walls=[half], tags={"kind": "points", "positions_m": [[4.0, 0.0, 0.5]]})
    # from z = 1.0 to 0.5 the path is at z = 0.75 on the wall
    assert scene_links(low).condition.tolist() == ["wood"]


def test_path_through_a_person_is_human():
    scene = make_scene(
        people=[{"centre_m": [2.0, 0.0]}],
        tags={"kind": "points", "positions_m": [[4.0, 0.0, 1.0], [4.0, 1.0, 1.0]]},
    )
    links = scene_links(scene)
    assert links.condition.tolist() == ["human", "los"]
    np.testing.assert_allclose(links.extra["obstacle_thickness_m"][0], 0.4, atol=GEOM_ATOL_M)


def test_priority_rule_and_joined_materials():
    scene = make_scene(
        walls=[wall(1.0, "drywall", 0.1), wall(2.0, "concrete", 0.3), wall(3.0, "glass", 0.01)],
        people=[{"centre_m": [2.5, 0.0]}],
    )
    links = scene_links(scene)
    assert links.condition.tolist() == ["concrete"]
    assert links.extra["obstacle_materials"].tolist() == ["concrete+human+glass+drywall"]
    assert links.extra["n_obstructions"].tolist() == [4]
    np.testing.assert_allclose(
        links.extra["obstacle_thickness_m"], [0.1 + 0.3 + 0.01 + 0.4], atol=GEOM_ATOL_M
    )

    metal_box = {
        "kind": "box",
        "min_m": [3.4, -0.5, 0.0],
        "max_m": [3.6, 0.5, 2.0],
        "material": "metal",
    }
    links = scene_links(make_scene(walls=[wall(2.0, "concrete", 0.3)], obstacles=[metal_box]))
    assert links.condition.tolist() == ["metal"]
    ndp = {
        "kind": "segment",
        "start_m": [1.0, -1.0],
        "end_m": [1.0, 1.0],
        "material": "ndp",
        "thickness_m": 0.5,
    }
    assert scene_links(make_scene(obstacles=[metal_box, ndp])).condition.tolist() == ["ndp"]


def test_material_priority_order_is_documented_order():
    assert MATERIAL_PRIORITY == ("ndp", "metal", "concrete", "human", "wood", "glass", "drywall")


def test_anchor_on_a_wall_is_not_behind_it():
    scene = make_scene(
        anchors=[{"id": "A0", "position_m": [2.0, 0.0, 2.0]}],
        walls=[wall(2.0, "concrete", 0.3)],
        tags={"kind": "points", "positions_m": [[4.0, 0.0, 1.0]]},
    )
    assert scene_links(scene).condition.tolist() == ["los"]


# ---------------------------------------------------------------------------
# tag layouts and link bookkeeping
# ---------------------------------------------------------------------------
def test_grid_size_order_and_times():
    scene = make_scene(
        anchors=[{"id": "A0", "position_m": [0, 0, 3]}, {"id": "A1", "position_m": [5, 0, 3]}],
        tags={
            "kind": "grid",
            "x_m": [0.0, 1.0],
            "y_m": [0.0, 2.0],
            "step_m": 0.5,
            "z_m": 1.2,
            "interval_s": 0.2,
        },
    )
    links = scene_links(scene)
    assert len(links) == 3 * 5 * 2
    np.testing.assert_array_equal(links.epoch, np.repeat(np.arange(15), 2))
    np.testing.assert_array_equal(links.anchor_id, ["A0", "A1"] * 15)
    np.testing.assert_allclose(links.time_s, np.repeat(np.arange(15) * 0.2, 2), atol=1e-12)
    np.testing.assert_allclose(links.tag_pos_m[2], [0.0, 0.5, 1.2])  # x varies slowest
    assert set(links.session) == {"t"} and set(links.tag_id) == {"T0"}


def test_trajectory_positions_and_times():
    scene = make_scene(
        tags={
            "kind": "trajectory",
            "waypoints_m": [[0, 0, 1], [3, 0, 1], [3, 4, 1]],
            "speed_m_s": 1.0,
            "rate_hz": 2.0,
            "start_time_s": 10.0,
        }
    )
    pos, t = scene.tags.positions()
    assert len(pos) == 15  # 7 m at 1 m/s sampled at 2 Hz, both ends included
    np.testing.assert_allclose(t, 10.0 + np.arange(15) / 2.0, atol=1e-12)
    np.testing.assert_allclose(pos[6], [3.0, 0.0, 1.0], atol=GEOM_ATOL_M)
    np.testing.assert_allclose(pos[10], [3.0, 2.0, 1.0], atol=GEOM_ATOL_M)
    np.testing.assert_allclose(pos[-1], [3.0, 4.0, 1.0], atol=GEOM_ATOL_M)
    links = scene_links(scene)
    np.testing.assert_allclose(links.time_s, t, atol=1e-12)


def test_shipped_scenes_load_and_office_wall_splits_the_area():
    assert {"ranging_1_10m", "office_4anchor", "p4_grid"} <= set(list_scenes())
    ranging = scene_links(load_scene("ranging_1_10m"))
    np.testing.assert_allclose(ranging.true_distance_m, np.arange(1.0, 11.0), atol=GEOM_ATOL_M)
    office = scene_links(load_scene("office_4anchor"))
    assert len(office) == 37 * 81 * 4
    assert set(office.session) == {"office_4anchor"}  # the full name, not truncated
    # tags in the meeting room (y > 13) are behind the wall for A0/A1 (y = 0), not for A2/A3
    tag_y = office.tag_pos_m[:, 1]
    behind = ((tag_y > 13) & np.isin(office.anchor_id, ["A0", "A1"])) | (
        (tag_y < 13) & np.isin(office.anchor_id, ["A2", "A3"])
    )
    np.testing.assert_array_equal(office.condition == "drywall", behind)
    p4 = scene_links(load_scene("p4_grid"))
    assert len(p4) == 44 * 99 * 9 and set(p4.condition) == {"los"}


def test_extras_survive_take():
    links = scene_links(
        make_scene(walls=[wall()], tags={"kind": "points", "positions_m": [[4, 0, 1], [1, 0, 1]]})
    )
    sub = links.take(np.array([1]))
    assert sub.extra["n_obstructions"].tolist() == [0] and sub.condition.tolist() == ["los"]


# ---------------------------------------------------------------------------
# P4-style NLOS share
# ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("q", "rounding", "expected"),
    [
        (0.0, "round", 0),
        (0.3, "round", 3),
        (0.5, "round", 5),
        (1.0, "round", 9),
        (0.3, "floor", 2),
        (0.5, "floor", 4),
    ],
)
def test_nlos_fraction_counts_exactly_per_epoch(q, rounding, expected):
    links = scene_links(load_scene("p4_grid")).take(np.arange(9 * 200))
    out = assign_nlos_fraction(links, q, rng=42, rounding=rounding)
    per_epoch = np.bincount(out.epoch, weights=out.condition != "los")
    np.testing.assert_array_equal(per_epoch, expected)
    assert set(out.condition) <= {"los", "human", "concrete"}
    np.testing.assert_array_equal(out.extra["n_obstructions"], out.condition != "los")
    assert set(out.extra["condition_source"]) == {"fraction"}


def test_nlos_fraction_counts_per_session_and_epoch():
    # two sessions that reuse epoch numbers are grouped separately
    a = LinkBatch.from_positions(
        np.zeros((6, 3)), [3.0, 0, 1], epoch=np.zeros(6, int), session="s1"
    )
    b = LinkBatch.from_positions(
        np.zeros((4, 3)), [3.0, 0, 1], epoch=np.zeros(4, int), session="s2"
    )
    both = LinkBatch(
        **{
            k: np.concatenate([getattr(a, k), getattr(b, k)])
            for k in (
                "anchor_pos_m",
                "tag_pos_m",
                "anchor_id",
                "tag_id",
                "condition",
                "session",
                "epoch",
                "time_s",
            )
        }
    )
    out = assign_nlos_fraction(both, 0.5, rng=1, materials=("metal",))
    assert (out.condition[:6] == "metal").sum() == 3 and (out.condition[6:] == "metal").sum() == 2


def test_nlos_fraction_is_deterministic_and_random_across_seeds():
    links = scene_links(load_scene("p4_grid")).take(np.arange(9 * 100))
    a = assign_nlos_fraction(links, 0.3, rng=7)
    b = assign_nlos_fraction(links, 0.3, rng=np.random.default_rng(7))
    c = assign_nlos_fraction(links, 0.3, rng=8)
    np.testing.assert_array_equal(a.condition, b.condition)
    assert not np.array_equal(a.condition, c.condition)
    # both materials are drawn: 300 draws of a fair choice cannot all be one (p = 2 ** -299)
    assert {"human", "concrete"} <= set(a.condition)


def test_grid_jitter_uses_the_rng():
    scene = make_scene(
        tags={
            "kind": "grid",
            "x_m": [0, 2],
            "y_m": [0, 2],
            "step_m": 1.0,
            "z_m": 1.0,
            "jitter_m": 0.1,
        }
    )
    p1 = scene_links(scene, rng=3).tag_pos_m
    p2 = scene_links(scene, rng=3).tag_pos_m
    p3 = scene_links(scene, rng=4).tag_pos_m
    np.testing.assert_array_equal(p1, p2)
    assert not np.array_equal(p1, p3)
    grid = scene_links(
        make_scene(tags={"kind": "grid", "x_m": [0, 2], "y_m": [0, 2], "step_m": 1.0, "z_m": 1.0})
    ).tag_pos_m
    assert np.all(np.abs(p1 - grid) <= 0.1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"q": 1.2}, r"must be in \[0, 1\]"),
        ({"q": 0.3, "materials": ("plasma",)}, "unknown material 'plasma'"),
        ({"q": 0.3, "materials": ()}, "at least one"),
        ({"q": 0.3, "rounding": "ceil"}, "rounding must be"),
    ],
)
def test_nlos_fraction_errors(kwargs, match):
    links = LinkBatch.from_positions(np.zeros((3, 3)), [1.0, 0, 0])
    with pytest.raises(ValueError, match=match):
        assign_nlos_fraction(links, **kwargs)


# ---------------------------------------------------------------------------
# malformed configs
# ---------------------------------------------------------------------------
GOOD_YAML = """
name: bad
anchors:
  - {id: A0, position_m: [0, 0, 1]}
walls:
  - {start_m: [1, -1], end_m: [1, 1], material: MATERIAL, thickness_m: 0.1}
tags: {kind: points, positions_m: [[2, 0, 1]]}
"""


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (GOOD_YAML.replace("MATERIAL", "unobtainium"), "unknown material 'unobtainium'"),
        (
            GOOD_YAML.replace("MATERIAL", "drywall").replace("end_m: [1, 1]", "end_m: [1, -1]"),
            "zero length",
        ),
        (
            GOOD_YAML.replace("MATERIAL", "drywall").replace("thickness_m: 0.1", "thickness_m: 0"),
            "thickness_m",
        ),
        (GOOD_YAML.replace("MATERIAL", "drywall").replace("{id: A0", "{ident: A0"), "ident"),
        (
            GOOD_YAML.replace("MATERIAL", "drywall").replace("kind: points", "kind: spiral"),
            "spiral",
        ),
        ("name: [unclosed", "cannot read scene config"),
        ("- just\n- a list\n", "must be a mapping"),
    ],
)
def test_malformed_yaml_raises_config_error(tmp_path, text, match):
    path = tmp_path / "scene.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_scene(path)


@pytest.mark.parametrize(
    ("parts", "match"),
    [
        (
            {
                "anchors": [
                    {"id": "A0", "position_m": [0, 0, 1]},
                    {"id": "A0", "position_m": [1, 0, 1]},
                ]
            },
            "unique",
        ),
        ({"anchors": []}, "anchors"),
        ({"walls": [wall(z=[2.0, 1.0])]}, "z_m must be"),
        (
            {
                "obstacles": [
                    {"kind": "box", "min_m": [0, 0, 0], "max_m": [1, -1, 1], "material": "metal"}
                ]
            },
            "min_m < max_m",
        ),
        ({"people": [{"centre_m": [1, 0], "radius_m": -0.2}]}, "radius_m"),
        (
            {"tags": {"kind": "grid", "x_m": [0, 10], "y_m": [0, 10], "step_m": 0.001, "z_m": 1}},
            "too small",
        ),
        (
            {"tags": {"kind": "grid", "x_m": [5, 0], "y_m": [0, 1], "step_m": 1, "z_m": 1}},
            "x_m must be",
        ),
        (
            {
                "tags": {
                    "kind": "trajectory",
                    "waypoints_m": [[0, 0, 1], [0, 0, 1]],
                    "speed_m_s": 1,
                    "rate_hz": 1,
                }
            },
            "coincide",
        ),
    ],
)
def test_invalid_scene_parts_raise_config_error(parts, match):
    with pytest.raises(ConfigError, match=match):
        make_scene(**parts)


def test_unknown_scene_name_lists_known_ones():
    with pytest.raises(ConfigError, match="known scenes: .*office_4anchor"):
        load_scene("no_such_scene")


def test_scene_links_rejects_non_scenes():
    with pytest.raises(TypeError, match="must be a Scene"):
        scene_links({"name": "x"})
