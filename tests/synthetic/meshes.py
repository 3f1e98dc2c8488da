"""Triangle meshes of the synthetic room, tessellated to a target edge length.

Written by hand because open3d's primitives (create_box, create_cylinder) cannot be tessellated to an
edge length: their faces are one or two triangles (or long fans), and midpoint subdivision of those
gives slivers. Dense, near-uniform vertices matter because the Replica-style ground-truth mesh must
double as a ground-truth point set. Bottom faces are left out: they lie on the floor, are never seen,
and would give coplanar duplicates of the floor.
"""

from __future__ import annotations

import math

import numpy as np
import open3d as o3d

Part = tuple[np.ndarray, np.ndarray]  # (vertices (N, 3) float64, triangles (M, 3) int32)


def grid_rectangle(origin: np.ndarray, u: np.ndarray, v: np.ndarray, edge: float) -> Part:
    """Rectangle origin + a*u + b*v (a, b in [0, 1]); triangles wound so the normal is u x v."""
    nu = max(1, math.ceil(np.linalg.norm(u) / edge))
    nv = max(1, math.ceil(np.linalg.norm(v) / edge))
    a, b = np.meshgrid(np.linspace(0.0, 1.0, nu + 1), np.linspace(0.0, 1.0, nv + 1), indexing="ij")
    vertices = origin + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    p00 = (i * (nv + 1) + j).ravel()
    p10, p01 = p00 + nv + 1, p00 + 1
    p11 = p10 + 1
    triangles = np.concatenate([np.stack([p00, p10, p11], 1), np.stack([p00, p11, p01], 1)])
    return vertices, triangles.astype(np.int32)


def to_mesh(parts: list[Part]) -> o3d.geometry.TriangleMesh:
    """Concatenate parts (vertices on shared edges stay duplicated: harmless for ray casting)."""
    offsets = np.cumsum([0] + [len(vertices) for vertices, _ in parts[:-1]])
    vertices = np.concatenate([vertices for vertices, _ in parts])
    triangles = np.concatenate([tris + offset for (_, tris), offset in zip(parts, offsets, strict=True)])
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(triangles)
    )
    mesh.compute_triangle_normals()
    return mesh


def box_mesh(
    center_xy: tuple[float, float], size: tuple[float, ...], yaw: float, edge: float
) -> o3d.geometry.TriangleMesh:
    """Box of size (sx, sy, height) standing on z = 0, rotated by yaw about z; outward normals, no bottom."""
    a, b, h = size[0] / 2, size[1] / 2, size[2]
    x, y, z = np.eye(3)
    faces = [  # (origin, u, v) with u x v pointing outward
        ((-a, -b, h), 2 * a * x, 2 * b * y),  # top
        ((a, -b, 0), 2 * b * y, h * z),  # +x
        ((-a, b, 0), -2 * b * y, h * z),  # -x
        ((a, b, 0), -2 * a * x, h * z),  # +y
        ((-a, -b, 0), 2 * a * x, h * z),  # -y
    ]
    parts = [grid_rectangle(np.array(o, float), u, v, edge) for o, u, v in faces]
    mesh = to_mesh(parts)
    mesh.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0.0, 0.0, yaw)), center=(0.0, 0.0, 0.0))
    mesh.translate((center_xy[0], center_xy[1], 0.0))
    return mesh


def cylinder_mesh(
    center_xy: tuple[float, float], radius: float, height: float, edge: float, min_segments: int = 96
) -> o3d.geometry.TriangleMesh:
    """Upright cylinder on z = 0: side plus top cap as a polar grid; outward normals, no bottom.

    min_segments keeps neighbouring side facets within ~4 degrees, so normals estimated from the fused
    points vary smoothly and region growing keeps the side in one piece.
    """
    n = max(min_segments, math.ceil(2 * math.pi * radius / edge))
    rows = max(1, math.ceil(height / edge))
    rings = max(1, math.ceil(radius / edge))
    theta = 2 * math.pi * np.arange(n) / n
    rim = np.stack([np.cos(theta), np.sin(theta)], 1)
    k = np.arange(n)
    k1 = (k + 1) % n

    zs = np.linspace(0.0, height, rows + 1)
    side_v = np.concatenate([np.column_stack([radius * rim, np.full(n, z)]) for z in zs])
    side_t = []
    for j in range(rows):  # side: column k, row j -> index j * n + k
        lo, hi = j * n, (j + 1) * n
        side_t += [np.stack([lo + k, lo + k1, hi + k1], 1), np.stack([lo + k, hi + k1, hi + k], 1)]

    radii = radius * np.arange(1, rings + 1) / rings
    cap_v = np.concatenate(
        [[[0.0, 0.0, height]]] + [np.column_stack([r * rim, np.full(n, height)]) for r in radii]
    )
    cap_t = [np.stack([np.zeros(n, int), 1 + k, 1 + k1], 1)]  # centre fan
    for i in range(rings - 1):  # ring i -> indices 1 + i * n + k
        a, b = 1 + i * n, 1 + (i + 1) * n
        cap_t += [np.stack([a + k, b + k, b + k1], 1), np.stack([a + k, b + k1, a + k1], 1)]

    mesh = to_mesh(
        [(side_v, np.concatenate(side_t).astype(np.int32)), (cap_v, np.concatenate(cap_t).astype(np.int32))]
    )
    mesh.translate((center_xy[0], center_xy[1], 0.0))
    return mesh


def room_meshes(
    size_x: float, size_y: float, height: float, edge: float
) -> dict[str, o3d.geometry.TriangleMesh]:
    """Floor, ceiling and four walls of a room centred on the origin; normals point into the room."""
    hx, hy = size_x / 2, size_y / 2
    x, y, z = np.eye(3)
    parts = {
        "floor": ((-hx, -hy, 0.0), 2 * hx * x, 2 * hy * y),
        "ceiling": ((-hx, -hy, height), 2 * hy * y, 2 * hx * x),
    }
    for name, inward, half_depth, half_length in (
        ("wall_east", -x, hx, hy),
        ("wall_north", -y, hy, hx),
        ("wall_west", x, hx, hy),
        ("wall_south", y, hy, hx),
    ):
        tangent = np.cross(inward, z)  # so that (z, tangent) winds to the inward normal
        origin = -inward * half_depth - tangent * half_length
        parts[name] = (tuple(origin), height * z, 2 * half_length * tangent)
    return {
        name: to_mesh([grid_rectangle(np.array(o, float), u, v, edge)]) for name, (o, u, v) in parts.items()
    }


def lathe_mesh(
    center: tuple[float, float, float], profile: np.ndarray, segments: int = 96
) -> o3d.geometry.TriangleMesh:
    """Surface of revolution about the vertical axis through center: profile rows (radius, z), in order
    along the surface (a bowl's profile runs up the outside, over the rim, down the inside).

    Both windings are emitted, so the surface shades and ray-casts the same from either side.
    """
    profile = np.asarray(profile, float)
    theta = 2 * math.pi * np.arange(segments) / segments
    rim = np.stack([np.cos(theta), np.sin(theta)], 1)
    vertices = np.concatenate([np.column_stack([r * rim, np.full(segments, z)]) for r, z in profile])
    k = np.arange(segments)
    k1 = (k + 1) % segments
    triangles = []
    for j in range(len(profile) - 1):
        lo, hi = j * segments, (j + 1) * segments
        triangles += [np.stack([lo + k, lo + k1, hi + k1], 1), np.stack([lo + k, hi + k1, hi + k], 1)]
    tris = np.concatenate(triangles).astype(np.int32)
    mesh = to_mesh([(vertices, np.concatenate([tris, tris[:, ::-1]]))])
    mesh.translate(center)
    return mesh


def sphere_mesh(center: tuple[float, float, float], radius: float) -> o3d.geometry.TriangleMesh:
    mesh = o3d.geometry.TriangleMesh.create_sphere(radius, resolution=40)
    mesh.compute_triangle_normals()
    mesh.translate(center)
    return mesh


def cushion_mesh(
    center_xy: tuple[float, float], size: tuple[float, float, float], yaw: float
) -> o3d.geometry.TriangleMesh:
    """A rounded slab (superellipsoid, exponent 0.5 on a sphere) of size (sx, sy, height) on z = 0."""
    mesh = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=40)
    unit = np.asarray(mesh.vertices)
    squared = np.sign(unit) * np.abs(unit) ** 0.5
    half = np.asarray(size) / 2
    mesh.vertices = o3d.utility.Vector3dVector(squared * half + (0.0, 0.0, half[2] - 0.01))
    mesh.compute_triangle_normals()
    mesh.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0.0, 0.0, yaw)), center=(0.0, 0.0, 0.0))
    mesh.translate((center_xy[0], center_xy[1], 0.0))
    return mesh
