"""Relations from geometry (ovsg.core.relations) on hand-made point sets whose truth is known."""

from __future__ import annotations

import numpy as np
import pytest

from ovsg.core.relations import SYMMETRIC, RelationParams, camera_up, estimate_up, scene_relations

RNG = np.random.default_rng(0)
STEP = 0.01


def plane(origin, u, v) -> np.ndarray:
    """Points every 1 cm on origin + a u + b v, a, b in [0, 1]."""
    origin, u, v = (np.asarray(x, float) for x in (origin, u, v))
    a = np.arange(0, 1 + 1e-9, STEP / np.linalg.norm(u))
    b = np.arange(0, 1 + 1e-9, STEP / np.linalg.norm(v))
    aa, bb = np.meshgrid(a, b)
    return origin + aa.reshape(-1, 1) * u + bb.reshape(-1, 1) * v


def box(lo, hi, top: bool = True, bottom: bool = False) -> np.ndarray:
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    dx, dy, dz = (x1 - x0, 0, 0), (0, y1 - y0, 0), (0, 0, z1 - z0)
    faces = [
        plane((x0, y0, z0), dx, dz),
        plane((x0, y1, z0), dx, dz),
        plane((x0, y0, z0), dy, dz),
        plane((x1, y0, z0), dy, dz),
    ]
    if top:
        faces.append(plane((x0, y0, z1), dx, dy))
    if bottom:
        faces.append(plane((x0, y0, z0), dx, dy))
    return np.concatenate(faces)


def sphere(centre, radius: float) -> np.ndarray:
    n = int(4 * np.pi * radius**2 / STEP**2)
    d = RNG.normal(size=(n, 3))
    return np.asarray(centre) + radius * d / np.linalg.norm(d, axis=1, keepdims=True)


def table(x0, y0, x1, y1, height: float) -> np.ndarray:
    slab = box((x0, y0, height - 0.03), (x1, y1, height), bottom=True)
    legs = [
        box((x, y, 0), (x + 0.05, y + 0.05, height - 0.03)) for x in (x0, x1 - 0.05) for y in (y0, y1 - 0.05)
    ]
    return np.concatenate([slab, *legs])


def unseen_under(points: np.ndarray, lo, hi) -> np.ndarray:
    """Drop the floor points a camera cannot see under a closed-bottom object."""
    inside = np.all((points[:, :2] > lo) & (points[:, :2] < hi), axis=1)
    return points[~inside]


OBJECTS = {
    "floor": unseen_under(plane((-2, -2, 0), (4, 0, 0), (0, 4, 0)), (0.5, 1.0), (0.9, 1.4)),
    "wall": plane((2, -2, 0), (0, 4, 0), (0, 0, 2.5)),
    "table": table(-1.0, -0.3, 0.0, 0.3, 0.7),
    "ball": sphere((-0.5, 0.0, 0.8), 0.1),
    "box": box((1.55, -0.2, 0.0), (1.95, 0.2, 0.4)),  # 5 cm from the wall
    "bin": np.concatenate(
        [box((0.5, 1.0, 0.0), (0.9, 1.4, 0.3), top=False), plane((0.5, 1.0, 0.02), (0.4, 0, 0), (0, 0.4, 0))]
    ),
    "cube": box((0.65, 1.15, 0.02), (0.75, 1.25, 0.12)),  # on the bin's floor
    "crate": box((-0.7, -0.2, 0.0), (-0.4, 0.1, 0.3)),  # on the floor, under the table top
    "chair": box((0.3, -0.2, 0.0), (0.7, 0.2, 0.45)),  # 30 cm from the table
}
NAMES = list(OBJECTS)


def cloud(objects: dict[str, np.ndarray], noise: float = 0.003, rotation: np.ndarray | None = None):
    points = np.concatenate(list(objects.values()))
    segment = np.concatenate([np.full(len(p), i) for i, p in enumerate(objects.values())])
    points = points + RNG.normal(scale=noise, size=points.shape)
    if rotation is not None:
        points = points @ rotation.T
    return points.astype(np.float32), segment.astype(np.int32)


def named(edges) -> set[tuple[str, str, str]]:
    """(source, relation, target); symmetric relations both ways."""
    out = {(NAMES[e.source], e.relation, NAMES[e.target]) for e in edges}
    return out | {(t, r, s) for s, r, t in out if r in SYMMETRIC}


@pytest.fixture(scope="module")
def edges():
    points, segment = cloud(OBJECTS)
    return scene_relations(points, segment, np.array([0.0, 0.0, 1.0]))


@pytest.mark.parametrize(
    "expected",
    [
        ("ball", "on", "table"),
        ("table", "under", "ball"),
        ("table", "on", "floor"),
        ("floor", "under", "table"),
        ("box", "on", "floor"),
        ("box", "next_to", "wall"),
        ("cube", "inside", "bin"),
        ("bin", "on", "floor"),
        ("crate", "on", "floor"),
        ("crate", "under", "table"),
    ],
)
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
    points, segment = cloud(OBJECTS, rotation=rotation)
    up = rotation @ np.array([0.0, 0.0, 1.0])
    got = named(scene_relations(points, segment, up))
    assert {("ball", "on", "table"), ("cube", "inside", "bin"), ("table", "on", "floor")} <= got
    assert ("ball", "on", "floor") not in got


def test_up_comes_from_camera_poses_refined_by_horizontal_planes() -> None:
    """Cameras pitched down 15 degrees all facing one way: their mean down axis is 15 degrees off
    vertical; the floor and the table tops bring it back."""
    pitch = np.radians(15)
    # OpenCV camera looking along +x, pitched down: its y axis (down) tilts towards +x.
    down = np.array([np.sin(pitch), 0.0, -np.cos(pitch)])
    forward = np.array([np.cos(pitch), 0.0, -np.sin(pitch)])
    right = np.cross(down, forward)
    poses = np.tile(np.eye(4), (10, 1, 1))
    poses[:, :3, :3] = np.column_stack([right, down, forward])
    hint = camera_up(poses)
    assert np.degrees(np.arccos(hint @ [0, 0, 1])) == pytest.approx(15, abs=0.5)

    points, segment = cloud(OBJECTS)
    axis = estimate_up(points, segment, hint)
    assert axis.source == "planes"
    assert np.degrees(np.arccos(np.clip(np.dot(axis.up, [0, 0, 1]), -1, 1))) < 1.0

    hint_far = np.array([1.0, 1.0, 1.0])  # 55 degrees from every plane of the room
    assert estimate_up(points, segment, hint_far).source == "poses"


def test_no_objects_or_one_object_gives_no_edges() -> None:
    assert scene_relations(np.zeros((0, 3)), np.zeros(0, int), np.array([0, 0, 1.0])) == []
    points, segment = cloud({"floor": OBJECTS["floor"]})
    assert scene_relations(points, segment, np.array([0, 0, 1.0])) == []
    unassigned = np.full(len(points), -1)
    assert scene_relations(points, unassigned, np.array([0, 0, 1.0])) == []
