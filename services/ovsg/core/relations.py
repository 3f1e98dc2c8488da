"""Spatial relations between objects, from their points alone: on, under, inside, next_to, near.

Points with a segment id per point go in, edges come out; nothing else of the pipeline is needed,
so a live map can call this again whenever its segments change. No language model: every relation
is a test on heights and footprints in a frame whose z axis is the world's up.

The up axis comes from the data (:func:`estimate_up`): the cameras' mean "down" axis (people and
robots hold RGB-D cameras upright, so the OpenCV y axis points roughly along gravity; on 7-Scenes
redkitchen its frames scatter 13 degrees around the mean), refined to the mean normal of the large
horizontal planes (floor, table tops, counters) within 40 degrees of it (then 10 degrees of their
mean). On redkitchen the cameras' up is 25 degrees off the floor's normal; the planes fix that.

Relations of an ordered pair (A, B), at most one per pair, first match wins:

- ``inside``: at least ``inside_share`` of A lies over B's footprint and within B's height range,
  B has material under A (a container's floor or a shelf board) and rises beside A on at least
  three of its four sides.
- ``on``: A rests on B: over at least ``min_support`` of A's lowest cells, B's top surface is right
  below A's bottom (within ``contact_m`` plus ``hidden_bottom_share`` of A's height: the underside
  of a ball is never seen); ``under`` is its inverse (B under A).
- ``under``: also A beneath B without contact (a bin under a desk): over ``min_support`` of A's
  footprint B lies above A, at most ``near_m`` higher.
- ``next_to`` (gap <= ``next_to_m``) and ``near`` (gap <= ``near_m``): symmetric, one edge per
  pair with source < target, for pairs with none of the above.

``distance`` is the gap between the two objects' points (metres, after voxelising; the 3rd smallest
point distance, so that a couple of stray voxels do not decide it).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import cKDTree

RELATIONS = ("on", "under", "inside", "next_to", "near")
SYMMETRIC = frozenset({"next_to", "near"})

# Horizontal planes are looked for within this angle of the cameras' up axis, then within the
# narrower one of their own mean. Handheld cameras look down at tables: on 7-Scenes redkitchen the
# cameras' up is 25 degrees off the floor and counter-top normals, while the walls are 66+ off.
_PLANE_CONE_DEG = 40.0
_PLANE_REFINE_DEG = 10.0
_PLANARITY = 0.01  # smallest covariance eigenvalue / trace below which a segment is a plane
_MIN_PLANE_POINTS = 200


@dataclass(frozen=True)
class RelationParams:
    voxel_m: float = 0.03  # points are voxelised per object first: bounded cost, even density
    cell_m: float = 0.04  # footprint grid in the horizontal plane
    contact_m: float = 0.05  # vertical gap that still counts as touching (sensor noise, voxels)
    min_support: float = 0.3  # share of A's lowest cells resting on B for "on"
    hidden_bottom_share: float = 0.3  # of an object's height, unseen below it (see _on)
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
    trace) with a normal within 40 degrees of ``hint`` votes with its normal, weighted by its size;
    then again those within 10 degrees of that mean.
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
    planes = (eigval[:, 0] < _PLANARITY * eigval.sum(axis=1)) & (counts >= _MIN_PLANE_POINTS)
    up = hint
    for cone in (_PLANE_CONE_DEG, _PLANE_REFINE_DEG):
        cosine = normals @ up
        votes = planes & (np.abs(cosine) >= np.cos(np.radians(cone)))
        if not votes.any():
            return UpAxis(_tuple(hint), "poses")
        aligned = normals[votes] * np.sign(cosine[votes])[:, None]
        up = (aligned * counts[votes, None]).sum(axis=0)
        up /= np.linalg.norm(up)
    return UpAxis(_tuple(up), "planes")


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


# Footprint cells are packed into one int64, i * _ROW + j, with i, j shifted to be positive.
_ROW = 1 << 24
_NEIGHBOURS = np.array([di * _ROW + dj for di in (-1, 0, 1) for dj in (-1, 0, 1)], np.int64)


@dataclass
class _Body:
    """One object in the up-aligned frame, voxelised, with its footprint as sorted cell keys."""

    id: int
    points: np.ndarray  # (M, 3) voxel centroids; z is height
    point_cell: np.ndarray  # (M,) cell key of each point
    cells: np.ndarray  # (C,) sorted unique cell keys
    cell_lo: np.ndarray  # (C,) lowest z in the cell
    cell_hi: np.ndarray  # (C,) highest z in the cell
    bottom: float
    top: float
    median: float
    lo: np.ndarray  # box corners
    hi: np.ndarray
    tree: cKDTree

    def neighbour_spans(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(len(keys), 9) lowest and highest z of this body in the 3 x 3 cells around each key;
        +inf / -inf where it has no points."""
        probe = keys[:, None] + _NEIGHBOURS[None, :]
        index = np.clip(np.searchsorted(self.cells, probe), 0, len(self.cells) - 1)
        found = self.cells[index] == probe
        return np.where(found, self.cell_lo[index], np.inf), np.where(found, self.cell_hi[index], -np.inf)


def _bodies(points: np.ndarray, segment: np.ndarray, up: np.ndarray, p: RelationParams) -> list[_Body]:
    keep = segment >= 0
    if not keep.any():
        return []
    q = points[keep].astype(np.float64) @ _rotation_to_z(up).T
    seg = segment[keep].astype(np.int64)
    # One sort over all objects at once by (segment, voxel) packed in an int64: 16 bits per voxel
    # axis (2 km at 3 cm), 15 for the segment.
    voxel = np.floor((q - q.min(axis=0)) / p.voxel_m).astype(np.int64)
    if voxel.max() >= 1 << 16 or seg.max() >= 1 << 15:
        raise ValueError("scene too large for relations: over 65536 voxels along an axis or 32768 segments")
    key = (seg << 48) | (voxel[:, 0] << 32) | (voxel[:, 1] << 16) | voxel[:, 2]
    order = np.argsort(key, kind="stable")
    key = key[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    counts = np.diff(np.r_[starts, len(key)])
    centroids = np.add.reduceat(q[order], starts, axis=0) / counts[:, None]
    voxel_seg = key[starts] >> 48
    origin = np.floor(centroids[:, :2].min(axis=0) / p.cell_m) - 1  # keeps i, j - 1 >= 0
    ij = (np.floor(centroids[:, :2] / p.cell_m) - origin).astype(np.int64)
    cell = ij[:, 0] * _ROW + ij[:, 1]
    bounds = np.r_[np.flatnonzero(np.r_[True, voxel_seg[1:] != voxel_seg[:-1]]), len(voxel_seg)]
    return [
        _body(int(voxel_seg[s]), centroids[s:e], cell[s:e])
        for s, e in zip(bounds[:-1], bounds[1:], strict=True)
    ]


def _body(object_id: int, pts: np.ndarray, cell: np.ndarray) -> _Body:
    order = np.argsort(cell, kind="stable")
    sorted_cells = cell[order]
    starts = np.flatnonzero(np.r_[True, sorted_cells[1:] != sorted_cells[:-1]])
    z = pts[order, 2]
    # 2nd/98th percentiles: a few stray voxels (depth noise at edges) do not move bottom and top.
    bottom, median, top = np.percentile(pts[:, 2], [2, 50, 98])
    return _Body(
        id=object_id,
        points=pts,
        point_cell=cell,
        cells=sorted_cells[starts],
        cell_lo=np.minimum.reduceat(z, starts),
        cell_hi=np.maximum.reduceat(z, starts),
        bottom=float(bottom),
        top=float(top),
        median=float(median),
        lo=pts.min(axis=0),
        hi=pts.max(axis=0),
        tree=cKDTree(pts),
    )


def _inside(a: _Body, b: _Body, p: RelationParams) -> bool:
    """A lies within B's footprint and height range, B has material under A (a container's floor,
    a shelf board) and rises beside A on at least three sides (a bin's walls, a cabinet's back and
    sides: not a floor segment that bends up into a wall)."""
    margin = 2 * p.cell_m
    if len(b.cells) <= len(a.cells) or a.top - a.bottom > b.top - b.bottom:
        return False
    if np.any(a.lo[:2] < b.lo[:2] - margin) or np.any(a.hi[:2] > b.hi[:2] + margin):
        return False
    lows, _ = b.neighbour_spans(a.point_cell)
    over_b = np.isfinite(lows).any(axis=1)
    z = a.points[:, 2]
    within = over_b & (z >= b.bottom - p.contact_m) & (z <= b.top + p.contact_m)
    floor_under = lows.min(axis=1) <= a.bottom + p.contact_m
    if within.mean() < p.inside_share or floor_under.sum() < p.min_support * len(a.points):
        return False
    return _sides_walled(a, b, p) >= 3


def _sides_walled(a: _Body, b: _Body, p: RelationParams) -> int:
    """On how many of A's four sides (+x, -x, +y, -y, within near_m) B has points beside A's
    lower half, in the band of A's own extent along the other axis."""
    mid = (a.bottom + a.top) / 2
    level = b.points[(b.points[:, 2] >= a.bottom + p.contact_m) & (b.points[:, 2] <= mid + p.contact_m)]
    sides = 0
    for axis in (0, 1):
        other = 1 - axis
        band = level[(level[:, other] >= a.lo[other]) & (level[:, other] <= a.hi[other])]
        beyond_hi = (band[:, axis] > a.hi[axis]) & (band[:, axis] <= a.hi[axis] + p.near_m)
        beyond_lo = (band[:, axis] < a.lo[axis]) & (band[:, axis] >= a.lo[axis] - p.near_m)
        sides += int(beyond_hi.sum() >= 3) + int(beyond_lo.sum() >= 3)
    return sides


def _on(a: _Body, b: _Body, p: RelationParams) -> bool:
    """A rests on B: over most of A's lowest cells, B's top surface is right below A.

    "Right below" allows contact_m plus 30 % of A's height: cameras above a ball or a mug never see
    its underside, so its lowest seen points float above the table by up to about half its height.
    """
    if a.median <= b.median:
        return False
    allow = p.contact_m + p.hidden_bottom_share * (a.top - a.bottom)
    lowest = a.cell_lo <= a.bottom + allow
    if not lowest.any():
        return False
    _, highs = b.neighbour_spans(a.cells[lowest])
    # B's highest point in or next to the cell that is still below A there
    below = np.where(highs <= a.cell_lo[lowest, None] + p.contact_m, highs, -np.inf).max(axis=1)
    gap = a.bottom - below
    supported = (gap >= -p.contact_m) & (gap <= allow)
    return supported.sum() >= p.min_support * lowest.sum()


def _beneath(a: _Body, b: _Body, p: RelationParams) -> bool:
    """A below B's footprint with B above it there, within near_m, and without touching."""
    _, ia, ib = np.intersect1d(a.cells, b.cells, assume_unique=True, return_indices=True)
    if len(ia) == 0 or len(ia) < p.min_support * len(a.cells):
        return False
    gaps = b.cell_lo[ib] - a.cell_hi[ia]
    return gaps.min() >= -p.contact_m and float(np.median(gaps)) <= p.near_m


_GAP_RANK = 3  # the gap is the 3rd smallest point distance: two stray voxels do not make it


def _gap(a: _Body, b: _Body, limit: float) -> float:
    """Smallest distance between the two bodies' points (robust to a couple of stray voxels), inf
    beyond ``limit``."""
    # Only points within `limit` of the other body's box can be that close; query the fewer.
    a_near = a.points[np.all((a.points >= b.lo - limit) & (a.points <= b.hi + limit), axis=1)]
    b_near = b.points[np.all((b.points >= a.lo - limit) & (b.points <= a.hi + limit), axis=1)]
    if len(a_near) == 0 or len(b_near) == 0:
        return float("inf")
    query, tree = (a_near, b.tree) if len(a_near) <= len(b_near) else (b_near, a.tree)
    d, _ = tree.query(query, k=1, distance_upper_bound=limit)
    rank = min(_GAP_RANK, len(d)) - 1
    return float(np.partition(d, rank)[rank])


def scene_relations(
    points: np.ndarray, segment: np.ndarray, up: np.ndarray, params: RelationParams | None = None
) -> list[Edge]:
    """Edges between the objects (segments >= 0) of a cloud; see the module docstring.

    Cost: one sort of the points, then per pair of objects whose boxes are within ``near_m``, a
    k-d tree query of the nearer voxels: 1.4 s for 7-Scenes redkitchen (0.36 M points, 224
    segments, 2,761 edges) on 2 cores shared with other jobs (docs/graph.md).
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
    for x, y in ((a, b), (b, a)):
        # the same allowance as in _on: the lowest seen points may float above the support
        if d <= 2 * p.contact_m + p.hidden_bottom_share * (x.top - x.bottom) and _on(x, y, p):
            return [Edge(x.id, y.id, "on", d), Edge(y.id, x.id, "under", d)]
    for x, y in ((a, b), (b, a)):
        if _beneath(x, y, p):
            return [Edge(x.id, y.id, "under", d)]
    relation = "next_to" if d <= p.next_to_m else "near"
    source, target = sorted((a.id, b.id))
    return [Edge(source, target, relation, d)]


def params_dict(params: RelationParams) -> dict[str, float]:
    return asdict(params)
