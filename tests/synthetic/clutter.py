"""A cluttered room of curved and composite objects, for measuring how whole the map's objects are.

6 x 6 x 2.6 m (z up), ray-cast like tests.synthetic.scene: a table (top on four legs) carrying a
ball, a bowl and a vase; a chair (seat, back, four legs) at the table; a stool (round seat, three
legs); a cushion and a big ball on the floor; a box; a side table with a small box on it. Positions,
yaws and sizes jitter with the seed. The six probe hues go to ball, bowl, vase, chair, stool and
cushion (so each is the one answer to its colour query); the rest are desaturated (the probe's "none").
Ids: floor 1, walls 2-5, ceiling 6, objects from 7 in the order of ``CLUTTER``.
"""

from __future__ import annotations

import math

import numpy as np
import open3d as o3d

from .meshes import box_mesh, cushion_mesh, cylinder_mesh, lathe_mesh, room_meshes, sphere_mesh
from .relations_room import STRUCTURE, _camera_path
from .scene import PROBE_COLORS, SceneObject, SyntheticScene, pinhole

EDGE = 0.03
# name -> colour name (a probe hue) or a desaturated RGB
CLUTTER: dict[str, str | tuple[int, int, int]] = {
    "table": (140, 128, 116),
    "ball": "yellow",
    "bowl": "cyan",
    "vase": "magenta",
    "chair": "red",
    "stool": "green",
    "cushion": "blue",
    "big_ball": (170, 170, 165),
    "box": (120, 120, 130),
    "side_table": (110, 105, 100),
    "small_box": (190, 185, 180),
}
_STRUCTURE_COLOURS = [(135, 128, 120), (205, 200, 190), (195, 200, 205), (200, 200, 200), (210, 205, 200)]


def _merged(parts: list[o3d.geometry.TriangleMesh]) -> o3d.geometry.TriangleMesh:
    mesh = parts[0]
    for part in parts[1:]:
        mesh += part
    mesh.compute_triangle_normals()
    return mesh


def _placed(mesh: o3d.geometry.TriangleMesh, yaw: float, xy: tuple[float, float], z: float = 0.0):
    mesh.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0.0, 0.0, yaw)), center=(0.0, 0.0, 0.0))
    mesh.translate((xy[0], xy[1], z))
    return mesh


def _table(sx: float, sy: float, height: float, leg: float = 0.05) -> o3d.geometry.TriangleMesh:
    top = box_mesh((0.0, 0.0), (sx, sy, 0.04), 0.0, EDGE).translate((0.0, 0.0, height - 0.04))
    legs = [
        box_mesh((x, y), (leg, leg, height - 0.04), 0.0, EDGE)
        for x in (-sx / 2 + leg, sx / 2 - leg)
        for y in (-sy / 2 + leg, sy / 2 - leg)
    ]
    return _merged([top, *legs])


def _chair(width: float, seat_height: float, back_height: float) -> o3d.geometry.TriangleMesh:
    """Seat facing -y, back along the +y edge, square legs; legs and back are what region growing
    cuts off first."""
    half, leg = width / 2, 0.035
    seat = box_mesh((0.0, 0.0), (width, width, 0.05), 0.0, EDGE).translate((0.0, 0.0, seat_height - 0.05))
    back = box_mesh((0.0, half - 0.02), (width, 0.04, back_height), 0.0, EDGE).translate((0, 0, seat_height))
    legs = [
        box_mesh((x, y), (leg, leg, seat_height - 0.05), 0.0, EDGE)
        for x in (-half + leg, half - leg)
        for y in (-half + leg, half - leg)
    ]
    return _merged([seat, back, *legs])


def _stool(radius: float, height: float) -> o3d.geometry.TriangleMesh:
    seat = cylinder_mesh((0.0, 0.0), radius, 0.04, EDGE).translate((0.0, 0.0, height - 0.04))
    legs = [
        box_mesh(
            (0.7 * radius * math.cos(a), 0.7 * radius * math.sin(a)), (0.035, 0.035, height - 0.04), a, EDGE
        )
        for a in (0.0, 2 * math.pi / 3, 4 * math.pi / 3)
    ]
    return _merged([seat, *legs])


def _bowl(radius: float, z: float, thickness: float = 0.01) -> o3d.geometry.TriangleMesh:
    """A spherical cap (open top), outside up to the rim and inside back down."""
    t = np.linspace(0.35, math.pi / 2, 12)
    outer = np.column_stack([radius * np.sin(t), radius * (1 - np.cos(t))])
    inner_r = radius - thickness
    inner = np.column_stack([inner_r * np.sin(t[::-1]), radius - inner_r * np.cos(t[::-1])])
    return lathe_mesh((0.0, 0.0, z - radius * (1 - math.cos(0.35))), np.concatenate([outer, inner]))


def _vase(radius: float, height: float, z: float) -> o3d.geometry.TriangleMesh:
    s = np.linspace(0.0, 1.0, 16)
    r = radius * (0.6 + 0.55 * np.sin(math.pi * s * 1.2) - 0.15 * s)
    outer = np.column_stack([r, height * s])
    inner = np.column_stack([r[-4:][::-1] - 0.008, height * s[-4:][::-1]])  # a little of the inside
    base = np.array([[0.0, 0.0]])
    return lathe_mesh((0.0, 0.0, z), np.concatenate([base, outer, inner]))


def make_cluttered_room(
    seed: int = 0, n_frames: int = 48, width: int = 320, height: int = 240, same_colour: bool = False
) -> SyntheticScene:
    """With same_colour, every object has the table's colour (colour tells nothing apart: a white
    mug on a white counter), as a check on what the segmenter does from shape alone."""
    rng = np.random.default_rng(seed)

    def jitter(xy: tuple[float, float], amount: float = 0.15) -> tuple[float, float]:
        return (xy[0] + rng.uniform(-amount, amount), xy[1] + rng.uniform(-amount, amount))

    def local(xy: tuple[float, float], yaw: float, offset: tuple[float, float]) -> tuple[float, float]:
        c, s = math.cos(yaw), math.sin(yaw)
        return (xy[0] + c * offset[0] - s * offset[1], xy[1] + s * offset[0] + c * offset[1])

    meshes: dict[str, o3d.geometry.TriangleMesh] = {}
    t_xy, t_yaw = jitter((-1.0, -0.9)), rng.uniform(-0.4, 0.4)
    t_size = (rng.uniform(0.9, 1.2), rng.uniform(0.6, 0.75), rng.uniform(0.7, 0.78))
    meshes["table"] = _placed(_table(*t_size), t_yaw, t_xy)
    top = t_size[2]
    r = rng.uniform(0.06, 0.1)
    meshes["ball"] = sphere_mesh((*local(t_xy, t_yaw, (0.3 * t_size[0], 0.1)), top + r), r)
    bowl = _bowl(rng.uniform(0.08, 0.11), 0.0)
    meshes["bowl"] = _placed(bowl, 0.0, local(t_xy, t_yaw, (-0.28 * t_size[0], 0.08)), top)
    vase = _vase(rng.uniform(0.05, 0.07), rng.uniform(0.2, 0.3), 0.0)
    meshes["vase"] = _placed(vase, 0.0, local(t_xy, t_yaw, (0.0, -0.12)), top)
    chair = _chair(rng.uniform(0.4, 0.48), rng.uniform(0.42, 0.47), rng.uniform(0.4, 0.5))
    meshes["chair"] = _placed(chair, t_yaw, local(t_xy, t_yaw, (0.0, t_size[1] / 2 + 0.45)))
    meshes["stool"] = _placed(
        _stool(rng.uniform(0.15, 0.2), rng.uniform(0.45, 0.6)), rng.uniform(0, 3), jitter((1.0, -1.2))
    )
    c_size = (rng.uniform(0.35, 0.5), rng.uniform(0.35, 0.5), rng.uniform(0.1, 0.16))
    meshes["cushion"] = cushion_mesh(jitter((1.1, 0.9)), c_size, rng.uniform(0, math.pi))
    big = rng.uniform(0.2, 0.3)
    meshes["big_ball"] = sphere_mesh((*jitter((-1.5, 1.3)), big), big)
    meshes["box"] = box_mesh(
        jitter((0.0, 1.9), 0.2), tuple(rng.uniform(0.3, 0.5, 3)), rng.uniform(0, math.pi), EDGE
    )
    s_xy, s_yaw, s_height = jitter((2.0, -0.3)), rng.uniform(0, math.pi), rng.uniform(0.5, 0.65)
    meshes["side_table"] = _placed(_table(0.55, 0.55, s_height, leg=0.04), s_yaw, s_xy)
    small = box_mesh((0.0, 0.0), (0.16, 0.12, rng.uniform(0.1, 0.16)), 0.0, EDGE / 2)
    meshes["small_box"] = _placed(small, s_yaw + 0.5, s_xy, s_height)
    assert list(meshes) == list(CLUTTER)

    room = room_meshes(6.0, 6.0, 2.6, EDGE * 2)
    objects = [
        SceneObject(i + 1, name, name.split("_")[0], colour, None, room[name])
        for i, (name, colour) in enumerate(
            zip(STRUCTURE, [*_STRUCTURE_COLOURS, (235, 235, 235)], strict=True)
        )
    ]
    for name, colour in CLUTTER.items():
        if same_colour:
            colour = CLUTTER["table"]
        hue = colour if isinstance(colour, str) else None
        rgb = PROBE_COLORS[colour] if isinstance(colour, str) else colour
        objects.append(SceneObject(len(objects) + 1, name, name, rgb, hue, meshes[name]))
    return SyntheticScene(objects, width, height, pinhole(width, height, 65.0), _camera_path(n_frames))
