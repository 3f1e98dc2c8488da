"""A hand-made room as point sets, one per object, with relations known by construction: a ball on
a table, a crate under it, a box 5 cm from the wall, a cube inside a bin, a chair 30 cm from the
table. Points every 1 cm on the surfaces a camera could see, plus Gaussian noise (``cloud``)."""

from __future__ import annotations

import numpy as np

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


ROOM = {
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


def cloud(objects: dict[str, np.ndarray] = ROOM, noise: float = 0.003, rotation: np.ndarray | None = None):
    points = np.concatenate(list(objects.values()))
    segment = np.concatenate([np.full(len(p), i) for i, p in enumerate(objects.values())])
    points = points + RNG.normal(scale=noise, size=points.shape)
    if rotation is not None:
        points = points @ rotation.T
    return points.astype(np.float32), segment.astype(np.int32)


NAMES = list(ROOM)
# What the relations must find (symmetric ones listed one way), by name.
KNOWN = [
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
    ("chair", "near", "table"),
]
