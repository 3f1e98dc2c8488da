"""Relations from geometry (ovsg.core.relations) on hand-made point sets whose truth is known."""

from __future__ import annotations

import numpy as np
import pytest

from ovsg.core.relations import SYMMETRIC, RelationParams, camera_up, estimate_up, scene_relations
from tests.synthetic.tabletop import KNOWN, NAMES, ROOM, cloud


def named(edges) -> set[tuple[str, str, str]]:
    """(source, relation, target); symmetric relations both ways."""
    out = {(NAMES[e.source], e.relation, NAMES[e.target]) for e in edges}
    return out | {(t, r, s) for s, r, t in out if r in SYMMETRIC}


@pytest.fixture(scope="module")
def edges():
    points, segment = cloud(ROOM)
    return scene_relations(points, segment, np.array([0.0, 0.0, 1.0]))


@pytest.mark.parametrize("expected", KNOWN)
def test_each_known_relation_is_found(edges, expected) -> None:
    assert expected in named(edges), sorted(named(edges))


@pytest.mark.parametrize(
    ("a", "b", "allowed"),
    [
        ("ball", "floor", set()),  # the ball is on the table, not the floor
        ("crate", "ball", set()),  # under the table, not (through it) under the ball on it
        ("crate", "table", {"under"}),  # beneath, not inside: the table has nothing under the crate
        ("cube", "bin", {"inside"}),  # inside wins over on
        ("box", "wall", {"next_to"}),
        ("cube", "floor", {"near"}),  # in the bin (which is on the floor), not on the floor
        ("chair", "table", {"near"}),
    ],
)
def test_a_pair_gets_only_its_own_relation(edges, a, b, allowed) -> None:
    got = {r for s, r, t in named(edges) if (s, t) == (a, b)}
    assert got == allowed


def test_distances_are_the_gaps_between_the_points(edges) -> None:
    by_pair = {(NAMES[e.source], NAMES[e.target]): e for e in edges}
    box_wall = by_pair.get(("wall", "box")) or by_pair[("box", "wall")]
    assert box_wall.distance == pytest.approx(0.05, abs=0.02)
    assert by_pair[("ball", "table")].distance <= 0.03
    for e in edges:
        assert 0 <= e.distance <= RelationParams().near_m


def test_symmetric_relations_appear_once_with_source_below_target(edges) -> None:
    for e in edges:
        if e.relation in ("next_to", "near"):
            assert e.source < e.target


def test_the_relations_follow_the_up_axis_not_the_coordinate_axes() -> None:
    """The same room with y up (the 7-Scenes convention) and tilted 10 degrees."""
    t = np.radians(10)
    tilt = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    z_to_minus_y = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])  # +z (up) goes to -y
    rotation = tilt @ z_to_minus_y
    points, segment = cloud(ROOM, rotation=rotation)
    up = rotation @ np.array([0.0, 0.0, 1.0])
    got = named(scene_relations(points, segment, up))
    assert {("ball", "on", "table"), ("cube", "inside", "bin"), ("table", "on", "floor")} <= got
    assert ("ball", "on", "floor") not in got


def test_up_comes_from_camera_poses_refined_by_horizontal_planes() -> None:
    """Cameras pitched down 30 degrees all facing one way (7-Scenes redkitchen: 25): their mean down
    axis is 30 degrees off vertical; the floor and the table tops bring it back."""
    pitch = np.radians(30)
    # OpenCV camera looking along +x, pitched down: its y axis (down) tilts towards +x.
    down = np.array([np.sin(pitch), 0.0, -np.cos(pitch)])
    forward = np.array([np.cos(pitch), 0.0, -np.sin(pitch)])
    right = np.cross(down, forward)
    poses = np.tile(np.eye(4), (10, 1, 1))
    poses[:, :3, :3] = np.column_stack([right, down, forward])
    hint = camera_up(poses)
    assert np.degrees(np.arccos(hint @ [0, 0, 1])) == pytest.approx(30, abs=0.5)

    points, segment = cloud(ROOM)
    axis = estimate_up(points, segment, hint)
    assert axis.source == "planes"
    assert np.degrees(np.arccos(np.clip(np.dot(axis.up, [0, 0, 1]), -1, 1))) < 1.0

    hint_far = np.array([1.0, 1.0, 1.0])  # 55 degrees from every plane of the room
    assert estimate_up(points, segment, hint_far).source == "poses"


def test_no_objects_or_one_object_gives_no_edges() -> None:
    assert scene_relations(np.zeros((0, 3)), np.zeros(0, int), np.array([0, 0, 1.0])) == []
    points, segment = cloud({"floor": ROOM["floor"]})
    assert scene_relations(points, segment, np.array([0, 0, 1.0])) == []
    unassigned = np.full(len(points), -1)
    assert scene_relations(points, unassigned, np.array([0, 0, 1.0])) == []
