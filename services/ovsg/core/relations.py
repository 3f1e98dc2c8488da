"""Spatial relations between objects, from their points alone: on, under, inside, next_to, near.

Points with a segment id per point go in, edges come out; nothing else of the pipeline is needed,
so a live map can call this again whenever its segments change. No language model: every relation
is a test on heights and footprints in a frame whose z axis is the world's up.

The up axis comes from the data (:func:`estimate_up`): the cameras' mean "down" axis (people and
robots hold RGB-D cameras upright, so the OpenCV y axis points roughly along gravity; on 7-Scenes
redkitchen its frames scatter 13 degrees around the mean), refined to the mean normal of the large
horizontal planes (floor, table tops, counters) within 20 degrees of it.

Relations of an ordered pair (A, B), at most one per pair, first match wins:

- ``inside``: at least ``inside_share`` of A lies over B's footprint and within B's height range,
  and B has material under A (a container's floor or a shelf board).
- ``on``: A rests on B: A's lowest points touch B's top surface (within ``contact_m``) over at
  least ``min_support`` of A's lowest cells; ``under`` is its inverse (B under A).
- ``under``: also A beneath B without contact (a bin under a desk): over ``min_support`` of A's
  footprint B lies above A, at most ``near_m`` higher.
- ``next_to`` (gap <= ``next_to_m``) and ``near`` (gap <= ``near_m``): symmetric, one edge per
  pair with source < target, for pairs with none of the above.

``distance`` is the smallest gap between the two objects' points (metres, after voxelising).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import cKDTree

RELATIONS = ("on", "under", "inside", "next_to", "near")
SYMMETRIC = frozenset({"next_to", "near"})

_PLANE_CONE_DEG = 20.0  # horizontal planes are looked for this close to the cameras' up axis
_PLANARITY = 0.01  # smallest covariance eigenvalue / trace below which a segment is a plane
_MIN_PLANE_POINTS = 200


@dataclass(frozen=True)
class RelationParams:
    voxel_m: float = 0.03  # points are voxelised per object first: bounded cost, even density
    cell_m: float = 0.04  # footprint grid in the horizontal plane
    contact_m: float = 0.05  # vertical gap that still counts as touching (sensor noise, voxels)
    min_support: float = 0.3  # share of A's lowest cells resting on B for "on"
    inside_share: float = 0.9
    next_to_m: float = 0.10
    near_m: float = 0.50


@dataclass(frozen=True)
class Edge:
    source: int
    target: int
    relation: str
    distance: float


@dataclass(frozen=True)
class UpAxis:
    up: tuple[float, float, float]
    source: str  # "planes" (refined by horizontal planes) or "poses" (the cameras' mean only)


def camera_up(world_T_cameras: np.ndarray) -> np.ndarray:
    """(F, 4, 4) OpenCV camera poses -> unit up vector: minus the mean of the cameras' y axes."""
    down = np.asarray(world_T_cameras, np.float64)[:, :3, 1].mean(axis=0)
    norm = np.linalg.norm(down)
    if norm < 1e-6:
        raise ValueError("camera y axes cancel out: no up direction in these poses")
    return -down / norm


def estimate_up(points: np.ndarray, segment: np.ndarray, hint: np.ndarray) -> UpAxis:
    """The world's up axis: ``hint`` (e.g. :func:`camera_up`) refined by horizontal planes.

    Every segment that is a plane (its points' smallest covariance eigenvalue is under 1 % of the
    trace) with a normal within 20 degrees of ``hint`` votes with its normal, weighted by its size.
    """
    hint = np.asarray(hint, np.float64) / np.linalg.norm(hint)
    keep = segment >= 0
    ids, inverse, counts = np.unique(segment[keep], return_inverse=True, return_counts=True)
    if len(ids) == 0:
        return UpAxis(_tuple(hint), "poses")
    pts = points[keep].astype(np.float64)
    n = len(ids)
    sums = np.zeros((n, 3))
    np.add.at(sums, inverse, pts)
    means = sums / counts[:, None]
    centred = pts - means[inverse]
    cov = np.zeros((n, 3, 3))
    np.add.at(cov, inverse, centred[:, :, None] * centred[:, None, :])
    eigval, eigvec = np.linalg.eigh(cov / counts[:, None, None])
    normals = eigvec[:, :, 0]
    planar = eigval[:, 0] < _PLANARITY * eigval.sum(axis=1)
    cosine = normals @ hint
    votes = planar & (counts >= _MIN_PLANE_POINTS) & (np.abs(cosine) >= np.cos(np.radians(_PLANE_CONE_DEG)))
    if not votes.any():
        return UpAxis(_tuple(hint), "poses")
    aligned = normals[votes] * np.sign(cosine[votes])[:, None]
    up = (aligned * counts[votes, None]).sum(axis=0)
    return UpAxis(_tuple(up / np.linalg.norm(up)), "planes")


def _tuple(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _rotation_to_z(up: np.ndarray) -> np.ndarray:
    """A rotation R with R @ up = +z."""
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    helper = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(helper, up)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    return np.stack([e1, e2, up])


@dataclass
class _Body:
    """One object in the up-aligned frame, voxelised."""

    id: int
    points: np.ndarray  # (M, 3) voxel centroids; z is height
    cells: dict[tuple[int, int], tuple[float, float]]  # footprint cell -> (lowest, highest) z
    bottom: float
    top: float
    lo: np.ndarray  # box corners
    hi: np.ndarray
    tree: cKDTree


def _bodies(points: np.ndarray, segment: np.ndarray, up: np.ndarray, p: RelationParams) -> list[_Body]:
    keep = segment >= 0
    if not keep.any():
        return []
    q = points[keep].astype(np.float64) @ _rotation_to_z(up).T
    seg = segment[keep].astype(np.int64)
    # One sort over all objects at once: (segment, voxel) keys, then centroids per key.
    voxel = np.floor(q / p.voxel_m).astype(np.int64)
    keys = np.column_stack([seg, voxel])
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    counts = np.bincount(inverse)
    centroids = np.zeros((len(uniq), 3))
    np.add.at(centroids, inverse, q)
    centroids /= counts[:, None]
    starts = np.flatnonzero(np.r_[True, uniq[1:, 0] != uniq[:-1, 0]])
    bounds = np.r_[starts, len(uniq)]
    bodies = []
    for s, e in zip(bounds[:-1], bounds[1:], strict=True):
        pts = centroids[s:e]
        bodies.append(_body(int(uniq[s, 0]), pts, p))
    return bodies


def _body(object_id: int, pts: np.ndarray, p: RelationParams) -> _Body:
    cell = np.floor(pts[:, :2] / p.cell_m).astype(np.int64)
    cells: dict[tuple[int, int], tuple[float, float]] = {}
    for (i, j), z in zip(map(tuple, cell), pts[:, 2], strict=True):
        lo_hi = cells.get((i, j))
        cells[(i, j)] = (z, z) if lo_hi is None else (min(lo_hi[0], z), max(lo_hi[1], z))
    # 2nd/98th percentiles: a few stray voxels (depth noise at edges) do not move bottom and top.
    bottom, top = np.percentile(pts[:, 2], [2, 98])
    return _Body(
        object_id, pts, cells, float(bottom), float(top), pts.min(axis=0), pts.max(axis=0), cKDTree(pts)
    )


_NEIGHBOURS = [(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1)]


def _inside(a: _Body, b: _Body, p: RelationParams) -> bool:
    margin = 2 * p.cell_m
    if len(b.cells) <= len(a.cells) or a.top - a.bottom > b.top - b.bottom:
        return False
    if np.any(a.lo[:2] < b.lo[:2] - margin) or np.any(a.hi[:2] > b.hi[:2] + margin):
        return False
    cell = np.floor(a.points[:, :2] / p.cell_m).astype(np.int64)
    within = np.zeros(len(a.points), bool)
    floor_under = 0
    for k, ((i, j), z) in enumerate(zip(map(tuple, cell), a.points[:, 2], strict=True)):
        spans = [b.cells[(i + di, j + dj)] for di, dj in _NEIGHBOURS if (i + di, j + dj) in b.cells]
        if spans:
            within[k] = b.bottom - p.contact_m <= z <= b.top + p.contact_m
            floor_under += min(lo for lo, _ in spans) <= a.bottom + p.contact_m
    return within.mean() >= p.inside_share and floor_under >= p.min_support * len(a.points)


def _on(a: _Body, b: _Body, p: RelationParams) -> bool:
    """A's lowest cells rest on B's top surface (B's highest point in or next to the cell)."""
    if np.median(a.points[:, 2]) <= np.median(b.points[:, 2]):
        return False
    lowest = [c for c, (lo, _) in a.cells.items() if lo <= a.bottom + p.contact_m]
    supported = 0
    for i, j in lowest:
        tops = [b.cells[(i + di, j + dj)][1] for di, dj in _NEIGHBOURS if (i + di, j + dj) in b.cells]
        supported += any(abs(t - a.bottom) <= p.contact_m for t in tops)
    return supported >= p.min_support * len(lowest)


def _beneath(a: _Body, b: _Body, p: RelationParams) -> bool:
    """A below B's footprint with B above it there, within near_m, and without touching."""
    over = [(a.cells[c], b.cells[c]) for c in a.cells.keys() & b.cells.keys()]
    if len(over) < p.min_support * len(a.cells):
        return False
    gaps = [b_lo - a_hi for (_, a_hi), (b_lo, _) in over]
    return min(gaps) >= -p.contact_m and float(np.median(gaps)) <= p.near_m


def _gap(a: _Body, b: _Body, limit: float) -> float:
    small, big = (a, b) if len(a.points) <= len(b.points) else (b, a)
    d, _ = big.tree.query(small.points, k=1, distance_upper_bound=limit)
    return float(d.min())


def scene_relations(
    points: np.ndarray, segment: np.ndarray, up: np.ndarray, params: RelationParams | None = None
) -> list[Edge]:
    """Edges between the objects (segments >= 0) of a cloud; see the module docstring.

    Cost: one sort of the points, then per pair of objects whose boxes are within ``near_m``, a
    k-d tree query of the smaller object's voxels (0.5 s for 1 M points and 300 objects).
    """
    p = params or RelationParams()
    bodies = _bodies(np.asarray(points), np.asarray(segment), np.asarray(up, np.float64), p)
    if len(bodies) < 2:
        return []
    lo = np.stack([b.lo for b in bodies])
    hi = np.stack([b.hi for b in bodies])
    box_gap = np.maximum(0.0, np.maximum(lo[:, None] - hi[None], lo[None] - hi[:, None]))
    close = np.linalg.norm(box_gap, axis=2) <= p.near_m
    edges: list[Edge] = []
    for ia, ib in zip(*np.nonzero(np.triu(close, k=1)), strict=True):
        a, b = bodies[ia], bodies[ib]
        d = _gap(a, b, p.near_m + 1e-6)
        if not np.isfinite(d):
            continue
        edges.extend(_pair_edges(a, b, round(d, 3), p))
    return _drop_indirect_beneath(edges)


def _drop_indirect_beneath(edges: list[Edge]) -> list[Edge]:
    """A crate under a table is not also "under" the ball on that table: drop under(A, B) when B
    rests on some C that A is under already."""
    rests_on: dict[int, set[int]] = {}
    for e in edges:
        if e.relation == "on":
            rests_on.setdefault(e.source, set()).add(e.target)
    beneath = {
        (e.source, e.target)
        for e in edges
        if e.relation == "under" and e.source not in rests_on.get(e.target, ())
    }
    return [
        e
        for e in edges
        if not (
            (e.source, e.target) in beneath
            and any((e.source, c) in beneath for c in rests_on.get(e.target, ()))
        )
    ]


def _pair_edges(a: _Body, b: _Body, d: float, p: RelationParams) -> list[Edge]:
    for x, y in ((a, b), (b, a)):
        if _inside(x, y, p):
            return [Edge(x.id, y.id, "inside", d)]
    if d <= 2 * p.contact_m:
        for x, y in ((a, b), (b, a)):
            if _on(x, y, p):
                return [Edge(x.id, y.id, "on", d), Edge(y.id, x.id, "under", d)]
    for x, y in ((a, b), (b, a)):
        if _beneath(x, y, p):
            return [Edge(x.id, y.id, "under", d)]
    relation = "next_to" if d <= p.next_to_m else "near"
    source, target = sorted((a.id, b.id))
    return [Edge(source, target, relation, d)]


def params_dict(params: RelationParams) -> dict[str, float]:
    return asdict(params)
