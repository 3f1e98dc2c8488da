"""Synthetic rooms whose spatial relations are known, rendered by ray casting like tests.synthetic.scene.

A 6 x 6 x 2.6 m room (z up) with a table carrying a ball and a small box, a crate under that table, a
stool 30 cm from it, a second table with a mug, a box 5 cm from one wall, a cabinet 3 cm from another,
an open bin with a cube inside, and three small boxes of clutter on the floor. Positions, yaws and
sizes jitter with the seed. The truth of on / under / inside comes from how the room was built;
next_to / near from the gaps between densely sampled mesh surfaces, with the thresholds of
``ovsg.core.relations.RelationParams``. Floor, walls and ceiling count as objects, but pairs of two
of them (a wall on the floor) are left out of the truth and of the scores.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from .meshes import box_mesh, cylinder_mesh, grid_rectangle, room_meshes, to_mesh
from .scene import SceneObject, SyntheticScene, look_at, pinhole

STRUCTURE = ("floor", "wall_east", "wall_north", "wall_west", "wall_south", "ceiling")
ROOM_HALF = 3.0
EDGE = 0.04
Truth = set[tuple[str, str, str]]  # (source name, relation, target name); symmetric ones sorted


@dataclass
class RelationsRoom:
    scene: SyntheticScene
    names: dict[int, str]  # instance id -> name
    truth: Truth


def _rotated(mesh: o3d.geometry.TriangleMesh, yaw: float, xy: tuple[float, float], z: float = 0.0):
    mesh.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0.0, 0.0, yaw)), center=(0.0, 0.0, 0.0))
    mesh.translate((xy[0], xy[1], z))
    return mesh


def _box(size: tuple[float, float, float], yaw: float, xy: tuple[float, float], z: float = 0.0):
    return _rotated(box_mesh((0.0, 0.0), size, 0.0, EDGE), yaw, xy, z)


def _table(size: tuple[float, float, float], yaw: float, xy: tuple[float, float]):
    sx, sy, h = size
    slab = box_mesh((0.0, 0.0), (sx, sy, 0.04), 0.0, EDGE)
    slab.translate((0.0, 0.0, h - 0.04))
    parts = [slab]
    for x in (-sx / 2 + 0.04, sx / 2 - 0.04):
        for y in (-sy / 2 + 0.04, sy / 2 - 0.04):
            parts.append(box_mesh((x, y), (0.05, 0.05, h - 0.04), 0.0, EDGE))
    mesh = parts[0]
    for part in parts[1:]:
        mesh += part
    mesh.compute_triangle_normals()
    return _rotated(mesh, yaw, xy)


def _open_bin(size: tuple[float, float, float], floor_z: float, yaw: float, xy: tuple[float, float]):
    sx, sy, h = size
    a, b = sx / 2, sy / 2
    x, y, z = np.eye(3)
    faces = [
        ((-a, -b, floor_z), 2 * a * x, 2 * b * y),  # inner floor
        ((a, -b, 0), 2 * b * y, h * z),
        ((-a, b, 0), -2 * b * y, h * z),
        ((a, b, 0), -2 * a * x, h * z),
        ((-a, -b, 0), 2 * a * x, h * z),
    ]
    mesh = to_mesh([grid_rectangle(np.array(o, float), u, v, EDGE) for o, u, v in faces])
    return _rotated(mesh, yaw, xy)


def _sphere(radius: float, centre: tuple[float, float, float]):
    mesh = o3d.geometry.TriangleMesh.create_sphere(radius, resolution=40)
    mesh.compute_triangle_normals()
    mesh.translate(centre)
    return mesh


def _local(xy: tuple[float, float], yaw: float, offset: tuple[float, float]) -> tuple[float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return (xy[0] + c * offset[0] - s * offset[1], xy[1] + s * offset[0] + c * offset[1])


def make_relations_room(
    seed: int = 0, n_frames: int = 48, width: int = 320, height: int = 240
) -> RelationsRoom:
    rng = np.random.default_rng(seed)

    def jitter(xy: tuple[float, float], amount: float = 0.1) -> tuple[float, float]:
        return (xy[0] + rng.uniform(-amount, amount), xy[1] + rng.uniform(-amount, amount))

    meshes: dict[str, o3d.geometry.TriangleMesh] = {}
    truth: Truth = set()

    def on(a: str, b: str) -> None:
        truth.update({(a, "on", b), (b, "under", a)})

    t1_xy, t1_yaw, t1 = jitter((-1.2, -0.9)), rng.uniform(-0.3, 0.3), (1.0, 0.6, 0.72)
    meshes["table"] = _table(t1, t1_yaw, t1_xy)
    r = rng.uniform(0.06, 0.1)
    meshes["ball"] = _sphere(r, (*_local(t1_xy, t1_yaw, (0.25, 0.1)), t1[2] + r))
    small_xy = _local(t1_xy, t1_yaw, (-0.25, -0.1))
    meshes["small_box"] = _box((0.2, 0.15, rng.uniform(0.08, 0.15)), t1_yaw + 0.4, small_xy, t1[2])
    meshes["crate"] = _box((0.35, 0.3, 0.3), t1_yaw, _local(t1_xy, t1_yaw, (0.0, 0.0)))
    meshes["stool"] = _box((0.4, 0.4, 0.45), t1_yaw, _local(t1_xy, t1_yaw, (0.0, 0.3 + 0.3 + 0.2)))
    for above, below in [("ball", "table"), ("small_box", "table"), ("table", "floor"), ("crate", "floor")]:
        on(above, below)
    on("stool", "floor")
    truth.add(("crate", "under", "table"))

    t2_xy, t2_yaw = jitter((1.0, -1.1)), rng.uniform(-0.3, 0.3)
    t2_h = rng.uniform(0.55, 0.75)
    meshes["side_table"] = _table((0.8, 0.8, t2_h), t2_yaw, t2_xy)
    mug_xy = _local(t2_xy, t2_yaw, (0.1, 0.1))
    mug = cylinder_mesh((0.0, 0.0), 0.05, 0.12, EDGE / 2)
    mug.translate((mug_xy[0], mug_xy[1], t2_h))
    meshes["mug"] = mug
    on("side_table", "floor"), on("mug", "side_table")

    wall_box_x = rng.uniform(-1.5, 0.5)
    meshes["box"] = _box((0.5, 0.4, 0.5), 0.0, (wall_box_x, ROOM_HALF - 0.05 - 0.2))
    cab_y = rng.uniform(0.3, 1.5)
    meshes["cabinet"] = _box((0.4, 0.6, 1.0), 0.0, (ROOM_HALF - 0.03 - 0.2, cab_y))
    on("box", "floor"), on("cabinet", "floor")

    bin_xy, bin_yaw = jitter((1.0, 1.3)), rng.uniform(0, math.pi / 2)
    meshes["bin"] = _open_bin((0.45, 0.45, 0.35), 0.02, bin_yaw, bin_xy)
    meshes["cube"] = _box((0.12, 0.12, 0.12), bin_yaw + 0.3, _local(bin_xy, bin_yaw, (0.05, 0.05)), 0.02)
    on("bin", "floor")
    truth.add(("cube", "inside", "bin"))

    spots = [(-2.2, 1.8), (-0.3, 0.6), (2.2, -2.3), (-2.4, 0.3), (0.3, -2.4)]
    for k, index in enumerate(rng.choice(len(spots), 3, replace=False)):
        size = tuple(rng.uniform(0.1, 0.22, 3))
        name = f"clutter_{k}"
        meshes[name] = _box(size, rng.uniform(0, math.pi), jitter(spots[index], 0.15))  # type: ignore[arg-type]
        on(name, "floor")

    room = room_meshes(2 * ROOM_HALF, 2 * ROOM_HALF, 2.6, EDGE)
    grey = (150, 150, 150)
    objects = [SceneObject(i + 1, name, name, grey, None, room[name]) for i, name in enumerate(STRUCTURE)]
    palette = rng.integers(40, 230, size=(len(meshes), 3))
    for k, (name, mesh) in enumerate(meshes.items()):
        colour = tuple(int(c) for c in palette[k])
        objects.append(SceneObject(len(objects) + 1, name, name, colour, None, mesh))  # type: ignore[arg-type]
    names = {obj.id: obj.name for obj in objects}
    truth |= _lateral_truth(objects, truth)
    scene = SyntheticScene(objects, width, height, pinhole(width, height, 65.0), _camera_path(n_frames))
    return RelationsRoom(scene, names, truth)


def _camera_path(n_frames: int) -> list[np.ndarray]:
    """Two loops: across the room from near the walls, and outwards from near the centre, at
    alternating heights, so that every object is seen from several sides and from above."""
    poses = []
    for i in range(n_frames):
        angle = 2 * math.pi * i / (n_frames // 2)
        z = 1.3 if i % 2 else 1.9
        if i < n_frames // 2:
            eye = np.array([2.5 * math.cos(angle), 2.5 * math.sin(angle), z])
            target = np.array([1.2 * math.cos(angle + math.pi), 1.2 * math.sin(angle + math.pi), 0.3])
        else:
            eye = np.array([0.4 * math.cos(angle), 0.4 * math.sin(angle), z])
            target = np.array([2.6 * math.cos(angle), 2.6 * math.sin(angle), 0.3])
        poses.append(look_at(eye, target))
    return poses


def _surface_points(mesh: o3d.geometry.TriangleMesh) -> np.ndarray:
    """Vertices and triangle centres (deterministic, unlike open3d's sampling, which takes no seed)."""
    vertices = np.asarray(mesh.vertices)
    return np.concatenate([vertices, vertices[np.asarray(mesh.triangles)].mean(axis=1)])


def _mesh_gap(a: o3d.geometry.TriangleMesh, b: o3d.geometry.TriangleMesh) -> float:
    """Smallest distance between two surfaces: each one's samples against the other's exact triangles."""
    gaps = []
    for samples, other in ((a, b), (b, a)):
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(other))
        query = o3d.core.Tensor(_surface_points(samples).astype(np.float32))
        gaps.append(float(scene.compute_distance(query).numpy().min()))
    return min(gaps)


def _lateral_truth(objects: list[SceneObject], vertical: Truth) -> Truth:
    """next_to / near for the pairs with no vertical relation, from mesh surface gaps."""
    from ovsg.core.relations import RelationParams

    params = RelationParams()
    related = {frozenset((a, b)) for a, _, b in vertical}
    out: Truth = set()
    centres = {o.name: np.asarray(o.mesh.get_axis_aligned_bounding_box().get_center()) for o in objects}
    extents = {o.name: np.asarray(o.mesh.get_axis_aligned_bounding_box().get_extent()) for o in objects}
    for i, a in enumerate(objects):
        for b in objects[i + 1 :]:
            if (a.name in STRUCTURE and b.name in STRUCTURE) or frozenset((a.name, b.name)) in related:
                continue
            box_gap = np.abs(centres[a.name] - centres[b.name]) - (extents[a.name] + extents[b.name]) / 2
            if np.linalg.norm(np.maximum(box_gap, 0)) > params.near_m:
                continue
            gap = _mesh_gap(a.mesh, b.mesh)
            first, second = sorted((a.name, b.name))
            if gap <= params.next_to_m:
                out.add((first, "next_to", second))
            elif gap <= params.near_m:
                out.add((first, "near", second))
    return out
