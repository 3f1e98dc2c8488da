"""Segmentation of the fused cloud: "paper" (segment_points, PCL's region growing exactly) and
"convex" (segment_convex, the default: whole objects on noisy real scans; docs/segmentation.md).

segment_points: normals, curvature and region growing with the semantics of PCL's RegionGrowing
(smooth mode).

Normals and curvature come from the covariance of each point's k nearest neighbours (the point
included), curvature = l0 / (l0 + l1 + l2) as in PCL's NormalEstimation. Region growing visits
seeds by increasing curvature (ties: lower input index first); an unlabelled neighbour of the
current point joins its region when |n_current . n_neighbour| >= cos(smoothness), and is expanded in
turn when its curvature is <= the curvature threshold. Segments outside [min_size, max_size] are
dropped as in PCL; their points keep label -1. The k-NN is computed once (exact, see _seg_knn)
and shared by both stages.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass

import numba
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..common.errors import InvalidInput
from . import _seg_convex, _seg_growing, _seg_knn

# Mean points per occupied grid cell that the cell size is tuned to (search speed only; the k-NN is
# exact for any cell size). Measured on the 1 cm redkitchen cloud, see docs/segmentation.md.
TARGET_POINTS_PER_CELL = 20.0
_MAX_CELLS = 1 << 25  # dense cell index: 128 MB of int32 at most (see _grid for clouds that need more)


@dataclass
class Segmentation:
    labels: np.ndarray  # (N,) int32, 0..n_segments-1 by decreasing size, -1 = dropped by min/max size
    normals: np.ndarray  # (N, 3) float32, unit, oriented towards the origin (PCL's default viewpoint)
    curvature: np.ndarray  # (N,) float32
    n_segments: int
    n_unassigned: int
    seconds_normals: float  # kNN + covariance + eigen
    seconds_growing: float


@contextmanager
def _numba_threads(threads: int | None):
    previous = numba.get_num_threads()
    numba.set_num_threads(min(threads or numba.config.NUMBA_NUM_THREADS, numba.config.NUMBA_NUM_THREADS))
    try:
        yield
    finally:
        numba.set_num_threads(previous)


def _grid_dims(extent: np.ndarray, h: float) -> np.ndarray:
    return (np.floor(extent / h).astype(np.int64) + 1).clip(min=1)


def _choose_cell_size(
    points: np.ndarray, origin: np.ndarray, extent: np.ndarray, coarsen: bool
) -> float | None:
    """Cell size giving about TARGET_POINTS_PER_CELL points per occupied cell.

    Occupancy grows like h^e with e = 2 on surfaces, 3 in volumes; e is re-estimated from each
    measurement, so two or three cheap occupancy counts suffice. When the grid would exceed
    _MAX_CELLS: None, or (coarsen) the finest cell size that fits.
    """
    n = len(points)
    span = float(extent.max()) or 1.0
    h = max(span / 1024.0, (float(np.prod(np.maximum(extent, span / 1024.0))) / n) ** (1 / 3))
    exponent, last = 2.0, None
    for _ in range(4):
        dims = _grid_dims(extent, h)
        if int(np.prod(dims)) > _MAX_CELLS:
            if not coarsen:
                return None
            while int(np.prod(dims)) > _MAX_CELLS:
                h *= 1.25
                dims = _grid_dims(extent, h)
        occupancy = n / _seg_knn.occupied_cells(points, origin, h, dims)
        if last is not None and occupancy != last[1] and h != last[0]:
            exponent = float(np.clip(math.log(occupancy / last[1]) / math.log(h / last[0]), 1.0, 3.0))
        if 0.75 * TARGET_POINTS_PER_CELL <= occupancy <= 1.33 * TARGET_POINTS_PER_CELL:
            break
        last = (h, occupancy)
        h *= (TARGET_POINTS_PER_CELL / occupancy) ** (1.0 / exponent)
    return h


def _grid(points: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """(origin, cell size, cells per axis) of the search grid.

    The grid spans the bounding box unless a few far outliers make it too sparse; then it spans
    the 0.1-99.9% quantiles and the kernels clamp the outliers into its border cells.
    """
    origin = points.min(axis=0).astype(np.float64)
    extent = points.max(axis=0).astype(np.float64) - origin
    h = _choose_cell_size(points, origin, extent, coarsen=False)
    if h is None:
        low, high = np.quantile(points, [0.001, 0.999], axis=0).astype(np.float64)
        origin, extent = low, high - low
        h = _choose_cell_size(points, origin, extent, coarsen=True)
        assert h is not None  # coarsening always finds a grid that fits
    return origin, h, _grid_dims(extent, h)


def _knn_normals(points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact k-NN, normals and curvature, all in grid order. Returns (order, nbr, normals, curvature)."""
    origin, h, dims = _grid(points)
    order, cell_start, xs, ys, zs = _seg_knn.sort_by_cell(points, origin, h, dims)
    occupied = np.flatnonzero(np.diff(cell_start))
    block_start = np.append(cell_start[occupied], len(points)).astype(np.int64)  # a block per occupied cell
    n = len(points)
    nbr = np.empty((n, k), dtype=np.int32)
    normals = np.empty((n, 3), dtype=np.float32)
    curvature = np.empty(n, dtype=np.float32)
    grid = (cell_start, dims, origin, h)
    _seg_knn.knn_normals(xs, ys, zs, grid, k, block_start, np.zeros(3), nbr, normals, curvature)
    return order, nbr, normals, curvature


def _seed_order(curvature: np.ndarray, order: np.ndarray) -> np.ndarray:
    """Grid positions by increasing curvature, ties by input index: one sort of packed uint64 keys."""
    # Non-negative float32 bit patterns order like the floats themselves.
    keys = (curvature.view(np.uint32).astype(np.uint64) << np.uint64(32)) | order.astype(np.uint64)
    keys.sort()
    position_of_input = np.empty_like(order)
    position_of_input[order] = np.arange(len(order), dtype=order.dtype)
    return position_of_input[(keys & np.uint64(0xFFFFFFFF)).astype(np.int64)]


def _relabel(
    raw: np.ndarray, sizes: np.ndarray, min_size: int, max_size: int | None
) -> tuple[np.ndarray, int]:
    """Drop segments outside [min_size, max_size]; number the rest by decreasing size (ties: creation)."""
    keep = sizes >= min_size
    if max_size is not None:
        keep &= sizes <= max_size
    kept = np.flatnonzero(keep)
    ranked = kept[np.argsort(-sizes[kept], kind="stable")]
    new_id = np.full(len(sizes), -1, dtype=np.int32)
    new_id[ranked] = np.arange(len(ranked), dtype=np.int32)
    return new_id[raw], len(ranked)


def warm_up() -> None:
    """Load (or, the first time on a machine, compile) the kernels, so that later calls time only work.

    numba caches the machine code next to the modules (or in NUMBA_CACHE_DIR): loading it takes
    about 1 s, compiling it anew about 14 s (measured on the 2-core development machine).
    """
    grid = np.stack(np.meshgrid(np.arange(8), np.arange(8), np.arange(2)), -1).reshape(-1, 3)
    segment_points(grid.astype(np.float32), knn=10, min_size=1)
    segment_convex(grid.astype(np.float32), knn=10, min_size=1)
    from .fusion import VoxelAccumulator  # fusion's kernels too (images warm up here)

    VoxelAccumulator(0.5, 1.0).add(
        0, grid.astype(np.float64), np.zeros((len(grid), 3), np.uint8), np.zeros(3)
    )


def _checked(points: np.ndarray, knn: int) -> np.ndarray:
    """The cloud as contiguous float32, or InvalidInput saying what is wrong with it."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise InvalidInput(f"points must have shape (N, 3) with N > 0, got {points.shape}")
    if not np.isfinite(points).all():
        raise InvalidInput("points contain NaN or infinite coordinates")
    if knn < 3:
        raise InvalidInput(f"knn must be at least 3 (a plane needs 3 points), got {knn}")
    if len(points) >= 2**31:
        raise InvalidInput("at most 2^31 - 1 points are supported (int32 indices)")
    return np.ascontiguousarray(points, dtype=np.float32)


def segment_points(
    points: np.ndarray,
    knn: int = 100,
    smoothness_rad: float = 0.05,
    curvature_threshold: float = 1.0,
    min_size: int = 50,
    max_size: int | None = None,
    threads: int | None = None,
) -> Segmentation:
    """Segment an (N, 3) cloud by region growing over its k nearest neighbours (see module doc)."""
    points = _checked(points, knn)
    k = min(knn, len(points))
    with _numba_threads(threads):
        start = time.perf_counter()
        order, nbr, normals, curvature = _knn_normals(points, k)
        mid = time.perf_counter()
        # PCL compares float32 normals with a float32 cosine.
        cos_threshold = np.cos(np.float32(smoothness_rad))
        n_smooth = _seg_growing.keep_smooth_neighbours(nbr, normals, cos_threshold)
        raw, sizes = _seg_growing.grow_regions(
            nbr, n_smooth, curvature, _seed_order(curvature, order), np.float32(curvature_threshold)
        )
        labels_grid, n_segments = _relabel(raw, sizes, min_size, max_size)
    return _in_input_order(order, labels_grid, normals, curvature, n_segments, mid - start, start)


def _structure_planes(xyz: np.ndarray, labels: np.ndarray, extent: float, thickness: float) -> np.ndarray:
    """(S, 4) plane (unit normal, offset) of each large planar segment (floor, walls); NaN elsewhere."""
    keep = labels >= 0
    n_segments = int(labels.max()) + 1 if keep.any() else 0
    planes = np.full((max(n_segments, 1), 4), np.nan, dtype=np.float64)
    if n_segments == 0:
        return planes
    lab, pts = labels[keep], xyz[keep].astype(np.float64)
    count = np.bincount(lab, minlength=n_segments).clip(min=1).astype(np.float64)  # ids may be unused
    mean = np.stack([np.bincount(lab, pts[:, a], n_segments) for a in range(3)], 1) / count[:, None]
    centred = pts - mean[lab]
    cov = np.empty((n_segments, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            cov[:, a, b] = cov[:, b, a] = np.bincount(lab, centred[:, a] * centred[:, b], n_segments) / count
    values, vectors = np.linalg.eigh(cov)  # ascending
    flat = (np.sqrt(values[:, 1].clip(min=0)) >= extent) & (np.sqrt(values[:, 0].clip(min=0)) < thickness)
    normal = vectors[:, :, 0]
    planes[flat, :3] = normal[flat]
    planes[flat, 3] = -np.einsum("ij,ij->i", normal[flat], mean[flat])
    return planes


def _merge_convex(
    nbr: np.ndarray,
    m: int,
    labels: np.ndarray,
    mergeable: np.ndarray,
    xyz: np.ndarray,
    normals: np.ndarray,
    concave_tolerance: float,
    concave_share: float,
    min_edges: int,
    smaller_at_most: int | None = None,
    chroma: np.ndarray | None = None,
    colour_tolerance: float = np.inf,
    brightness: np.ndarray | None = None,
    brightness_ratio: float = np.inf,
    support: float | None = None,
) -> np.ndarray:
    """labels (>= 0, or -1: none) with adjacent mergeable regions joined where at most concave_share
    of the >= min_edges kNN edges between them are concave (connected components); with
    smaller_at_most, only regions of at most that many points join, each its best neighbour; with
    chroma, only regions whose mean chromaticity is within colour_tolerance (L1), and with
    brightness (r + g + b per point), whose mean brightness is within brightness_ratio; with
    support (a standoff), not where the smaller stands on the larger (_stands_on)."""
    n_labels = int(labels.max()) + 2  # the last stands for -1
    labels = np.where(labels < 0, n_labels - 1, labels).astype(np.int32)
    mergeable = np.append(mergeable, False)
    keys, convexity, tails, heads = _seg_convex.boundary_edges(
        nbr, m, labels, n_labels, mergeable, xyz, normals
    )
    pairs, inverse, n_edges = np.unique(keys, return_inverse=True, return_counts=True)
    n_concave = np.bincount(inverse, weights=convexity < -concave_tolerance, minlength=len(pairs))
    merge = (n_edges >= min_edges) & (n_concave <= concave_share * n_edges)
    if chroma is not None:
        count = np.bincount(labels, minlength=n_labels).clip(min=1).astype(np.float64)
        mean = np.stack([np.bincount(labels, chroma[:, c], n_labels) for c in range(3)], 1) / count[:, None]
        a, b = pairs // n_labels, pairs % n_labels
        merge &= np.abs(mean[a] - mean[b]).sum(axis=1) <= colour_tolerance
        if brightness is not None:
            light = np.bincount(labels, brightness, n_labels) / count
            ratio = np.maximum(light[a], light[b]) / np.maximum(np.minimum(light[a], light[b]), 1.0)
            merge &= ratio <= brightness_ratio
    if support is not None:
        # Only the pairs still asked about, and their edges: the medians sort every edge.
        asked = merge.copy()
        if smaller_at_most is not None:
            sizes = np.bincount(labels, minlength=n_labels)
            asked &= np.minimum(sizes[pairs // n_labels], sizes[pairs % n_labels]) <= smaller_at_most
        chosen = np.flatnonzero(asked)
        renumbered = np.full(len(pairs), -1, dtype=np.int64)
        renumbered[chosen] = np.arange(len(chosen))
        on = asked[inverse]
        edges = (renumbered[inverse[on]], tails[on], heads[on], n_edges[chosen])
        merge[chosen] &= ~_stands_on(pairs[chosen], n_labels, labels, edges, xyz, normals, support)
    first, second = pairs[merge] // n_labels, pairs[merge] % n_labels
    if smaller_at_most is not None:
        # Each fragment joins its one best neighbour (most shared edges), so that a chain of
        # fragments cannot join two large segments: every component keeps at most one.
        sizes = np.bincount(labels, minlength=n_labels)
        source = np.concatenate([first, second])
        target = np.concatenate([second, first])
        weight = np.tile(n_edges[merge], 2)
        small = sizes[source] <= smaller_at_most
        source, target, weight = source[small], target[small], weight[small]
        best = np.lexsort((-weight, source))  # per source, the heaviest first
        source, target = source[best], target[best]
        head = np.ones(len(source), dtype=bool)
        head[1:] = source[1:] != source[:-1]
        first, second = source[head], target[head]
    graph = coo_matrix((np.ones(len(first)), (first, second)), shape=(n_labels, n_labels))
    _, component = connected_components(graph, directed=False)
    out = component[labels].astype(np.int32)
    out[labels == n_labels - 1] = -1
    return out


def _group_median(group: np.ndarray, values: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Per group 0..len(counts)-1 (each with counts[g] >= 1 members), the median of its values
    (the upper one of an even count)."""
    order = np.lexsort((values, group))
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    return values[order[start + counts // 2]]


def _stands_on(
    pairs: np.ndarray,
    n_labels: int,
    labels: np.ndarray,
    edges: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    xyz: np.ndarray,
    normals: np.ndarray,
    standoff: float,
) -> np.ndarray:
    """Per pair of adjacent regions, whether the smaller stands on the larger: the smaller's
    centroid lies more than standoff in front of the larger's contact (its points on the edges
    between them), along the contact's median oriented normal (the seen side: a bowl on a table
    top, not a leg under it), and no farther from the contact's centre sideways than in front
    (it sits over its contact; a leg running down past a top's side face, whose fillet tilts
    the contact's normal, does not). Medians, not means: where the support's segment ran a little
    way up the object, those contact points are curved and raised."""
    inverse, tails, heads, n_edges = edges
    a, b = pairs // n_labels, pairs % n_labels
    count = np.bincount(labels, minlength=n_labels)
    larger = np.where(count[a] >= count[b], a, b)
    smaller = a + b - larger
    contact = np.where(labels[tails] == larger[inverse], tails, heads)  # each edge's point on the larger
    normal = np.stack([_group_median(inverse, normals[contact, c], n_edges) for c in range(3)], 1)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    centre = np.stack([_group_median(inverse, xyz[contact, c], n_edges) for c in range(3)], 1)
    weight = count.clip(min=1).astype(np.float64)
    centroid = np.stack([np.bincount(labels, xyz[:, c], n_labels) for c in range(3)], 1) / weight[:, None]
    offset = centroid[smaller] - centre
    height = np.einsum("ij,ij->i", offset, normal)
    sideways = np.linalg.norm(offset - height[:, None] * normal, axis=1)
    return (height > standoff) & (height >= sideways)


def _leftover_segments(
    nbr: np.ndarray,
    m: int,
    labels: np.ndarray,
    xyz: np.ndarray,
    normals: np.ndarray,
    chroma: np.ndarray,
    gap: float,
    concave_tolerance: float,
    colour_tolerance: float,
    min_size: int,
    max_size: float = np.inf,
) -> np.ndarray:
    """labels with each connected part of min_size to max_size unlabelled points (kNN edges within
    gap that are not concave beyond concave_tolerance, between colours within colour_tolerance) as
    a new segment."""
    part = _seg_convex.unlabelled_parts(
        nbr, m, labels, xyz, normals, chroma, gap, concave_tolerance, colour_tolerance
    )
    left = part >= 0
    sizes = np.bincount(part[left], minlength=len(labels))[part.clip(min=0)]
    grown = left & (sizes >= min_size) & (sizes <= max_size)
    out = labels.copy()
    # New ids numbered densely (a part's root is a point index: ids up to N would size every
    # per-segment array after this by the cloud).
    _, dense = np.unique(part[grown], return_inverse=True)
    out[grown] = labels.max() + 1 + dense.astype(np.int32)
    return out


def _on_structure(
    xyz: np.ndarray, normals: np.ndarray, labels: np.ndarray, planes: np.ndarray, thickness: float
) -> np.ndarray:
    """Points of other segments within thickness of a floor/wall plane, their normal within 45
    degrees of its."""
    out = np.zeros(len(labels), dtype=bool)
    structure = np.flatnonzero(~np.isnan(planes[:, 0]))
    for s in structure:
        normal, offset = planes[s, :3], planes[s, 3]
        out |= (np.abs(xyz @ normal + offset) <= thickness) & (np.abs(normals @ normal) >= np.cos(np.pi / 4))
    return out & (labels >= 0) & ~np.isin(labels, structure)


def _chromaticity(colors: np.ndarray | None, n: int) -> np.ndarray:
    """(N, 3) float32 chromaticity rgb / (r + g + b + 30): brightness (shading) divides out, the 30
    keeps dark, noisy colours close together; zeros (all alike) without colours."""
    if colors is None:
        return np.zeros((n, 3), dtype=np.float32)
    rgb = np.asarray(colors, dtype=np.float32)
    return np.ascontiguousarray(rgb / (rgb.sum(axis=1, keepdims=True) + 30.0))


def segment_convex(
    points: np.ndarray,
    view_dirs: np.ndarray | None = None,
    colors: np.ndarray | None = None,
    knn: int = 60,
    patch_angle_rad: float = 0.2,
    seed_angle_rad: float = 0.6,
    patch_curvature: float = 0.1,
    patch_points: int = 20,
    concave_tolerance: float = 0.15,
    concave_share: float = 0.3,
    min_edges: int = 3,
    structure_extent: float = 0.25,
    structure_thickness: float = 0.05,
    absorb_rounds: int = 2,
    fragment_points: int = 100,
    object_extent: float = 1.0,
    colour_tolerance: float = 0.1,
    patch_colour_tolerance: float = 0.3,
    part_points: int = 4000,
    part_colour_tolerance: float = 0.05,
    part_brightness_ratio: float = 1.4,
    part_concave_share: float = 0.6,
    part_standoff: float | None = 0.02,
    min_size: int = 50,
    threads: int | None = None,
) -> Segmentation:
    """Segment an (N, 3) cloud into whole objects: noise-tolerant patches merged across convex edges,
    then the parts of an object (legs, a chair's back, the halves of a ball) joined by colour.

    Colour (``colors``, (N, 3) uint8; None: all alike) is compared as chromaticity, rgb / (r + g +
    b + 30), L1 distance: shading divides out. Two points are "of like colour" within
    colour_tolerance.
    1. k-NN normals and curvature (as segment_points), oriented towards ``view_dirs`` (per point, the
       direction it was seen from; None: towards the cloud's centroid).
    2. Patches: region growing over edges whose oriented normals differ by <= patch_angle_rad and
       whose points are of like colour, a point staying within seed_angle_rad of its patch's seed;
       points above patch_curvature join but do not expand (so patches stop at creases).
    3. Adjacent patches of >= patch_points each, sharing >= min_edges kNN edges of which at most
       concave_share are concave (LCCP's test on the edge's two points, concave below
       -concave_tolerance), are merged (connected components), unless their mean chromaticities
       differ by more than patch_colour_tolerance (a blue cushion and the grey floor round its soft
       edge). Concave creases (an object standing on the floor or a table, a wall's corner)
       separate; convex ones (a box's edges) do not.
    4. Floor and walls (merged segments that are planar: standard deviation < structure_thickness
       across, >= structure_extent metres along both in-plane axes) take the unassigned points
       within structure_thickness of their plane, and those of other segments there that face like
       them (floor a patch ran onto round a soft edge), in 4 x absorb_rounds rounds.
    5. What is left (curved objects too small for a patch: a ball, a bowl) is split into parts
       connected by edges that are not concave, between points of like colour; parts of min_size up
       to object_extent^2 / spacing^2 points become segments. Then all segments grow by
       absorb_rounds rounds into the unassigned points next to them (a point takes the most common
       label among its 12 nearest neighbours within 3x the median spacing, over edges that are not
       concave, from points of like colour; floor and walls only on their plane), the parts are
       formed again, and the rest is absorbed the same way but over any edge; what is still left
       forms parts of its own or joins any neighbour.
    6. Segments of <= fragment_points join their one best neighbour where the vote of 3 allows
       (not floor or walls).
    7. The parts of an object (with colours only): segments of <= part_points join their one best
       neighbour (not floor or walls) whose mean chromaticity is within part_colour_tolerance and
       mean brightness within part_brightness_ratio of theirs, where at most part_concave_share of
       the edges between them are concave (a leg meets the underside of its table top in a concave
       crease, a box stands on a table of another shade). One best neighbour each, so no chain
       joins two large segments. Never where the smaller stands on the larger (_stands_on): its
       centroid more than part_standoff in front of the larger's contact along the contact's
       median oriented normal, and no farther sideways than in front. Objects stand on the seen
       side of their support (a white mug on a white counter), parts hang from the hidden side
       (legs under a top); a chair's back above its seat stands too, and stays a piece of its
       own where steps 3 and 6 did not join it. None: no such test.
    Adjacency is always the 12 nearest neighbours. Labels: 0 = largest segment; -1 only for points
    with no segment within reach.
    """
    points = _checked(points, knn)
    k = min(knn, len(points))
    with _numba_threads(threads):
        start = time.perf_counter()
        order, nbr, normals, curvature = _knn_normals(points, k)
        mid = time.perf_counter()
        xyz = points[order]
        if view_dirs is None:
            dirs = (points.mean(axis=0) - xyz).astype(np.float32)
        else:
            dirs = np.ascontiguousarray(np.asarray(view_dirs, dtype=np.float32)[order])
        _seg_convex.orient(normals, dirs)
        rgb = None if colors is None else _checked_colors(colors, len(points))[order]
        chroma = _chromaticity(rgb, len(points))
        ct = float(colour_tolerance)  # float64 in every call: one compiled signature per kernel
        patches, patch_sizes = _seg_convex.grow_patches(
            nbr,
            normals,
            curvature,
            _seed_order(curvature, order),
            np.float32(np.cos(patch_angle_rad)),
            np.float32(patch_curvature),
            np.float32(np.cos(seed_angle_rad)),
            chroma,
            ct,
        )
        m = min(k, 12)  # the nearest neighbours that count as adjacent
        big = patch_sizes >= patch_points
        vote = (concave_tolerance, concave_share, min_edges)
        raw = _merge_convex(nbr, m, patches, big, xyz, normals, *vote, None, chroma, patch_colour_tolerance)
        raw[~big[patches] | (np.bincount(raw)[raw] < min_size)] = -1
        spacing = float(np.median(np.linalg.norm(xyz - xyz[nbr[:, 1]], axis=1)))
        planes = _structure_planes(xyz, raw, structure_extent, structure_thickness)
        gap = 3.0 * spacing
        tol, thick = concave_tolerance, structure_thickness
        # Floor a patch ran onto round a soft edge (a cushion's) goes back to the floor: points on a
        # floor/wall plane, facing like it, are offered to it; those it does not reach stay.
        offered = _on_structure(xyz, normals, raw, planes, thick)
        kept = raw[offered]
        raw[offered] = -1
        _seg_convex.absorb(
            nbr, m, raw, xyz, normals, chroma, gap, tol, ct, planes, thick, True, absorb_rounds * 4
        )
        unreached = offered & (raw < 0)
        raw[unreached] = kept[raw[offered] < 0]
        # Small curved objects (a ball, a bowl at 2 cm voxels), which have no large patch, keep
        # their points as segments of their own before the segments round them grow. An
        # object-sized part only: noisy stretches of real scans connect into parts of rooms.
        object_points = (object_extent / spacing) ** 2
        parts = (xyz, normals, chroma, gap, tol, colour_tolerance, min_size, object_points)
        raw = _leftover_segments(nbr, m, raw, *parts)
        planes = _planes_for(planes, raw)
        _seg_convex.absorb(
            nbr, m, raw, xyz, normals, chroma, gap, tol, ct, planes, thick, False, absorb_rounds
        )
        raw = _leftover_segments(nbr, m, raw, *parts)
        planes = _planes_for(planes, raw)
        if _seg_convex.absorb(nbr, m, raw, xyz, normals, chroma, gap, np.inf, ct, planes, thick, False, 50):
            # What no segment could take (legs seen only against the floor): its connected parts of
            # >= min_size are segments of their own, the crumbs go to any neighbour.
            raw = _leftover_segments(
                nbr, m, raw, xyz, normals, chroma, gap, np.inf, colour_tolerance, min_size
            )
            free = np.full((int(raw.max()) + 1, 4), np.nan)
            _seg_convex.absorb(nbr, m, raw, xyz, normals, chroma, gap, np.inf, np.inf, free, 0.0, False, 50)
        # Segments now cover what small patches could not vote for: merge across convex edges again.
        structure = np.zeros(int(raw.max()) + 1, dtype=bool)
        structure[: len(planes)] = ~np.isnan(planes[: len(structure), 0])
        merged = _merge_convex(nbr, m, raw, ~structure, xyz, normals, *vote, fragment_points)
        if rgb is not None:
            structure = _still_structure(structure, raw, merged)
            brightness = rgb.astype(np.float64).sum(axis=1)
            like = (part_colour_tolerance, brightness, part_brightness_ratio)
            part_vote = (concave_tolerance, part_concave_share, min_edges, part_points)
            merged = _merge_convex(
                nbr, m, merged, ~structure, xyz, normals, *part_vote, chroma, *like, part_standoff
            )
        raw = merged
        # Number the segments by decreasing size (each holds >= min_size: absorbing only adds).
        assigned = raw >= 0
        _, dense = np.unique(raw[assigned], return_inverse=True)
        sizes = np.bincount(dense)
        rank = np.empty(len(sizes), dtype=np.int32)
        rank[np.argsort(-sizes, kind="stable")] = np.arange(len(sizes), dtype=np.int32)
        labels_grid = np.full(len(points), -1, dtype=np.int32)
        labels_grid[assigned] = rank[dense]
        n_segments = len(sizes)
    return _in_input_order(order, labels_grid, normals, curvature, n_segments, mid - start, start)


def _planes_for(planes: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """planes extended with NaN rows (no plane) for the segments added since."""
    return np.concatenate([planes, np.full((max(int(labels.max()) + 1 - len(planes), 0), 4), np.nan)])


def _still_structure(structure: np.ndarray, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """The floor/wall flags of the labels before a merge, carried to the labels after it."""
    out = np.zeros(int(after.max()) + 1, dtype=bool)
    was = (before >= 0) & structure[before.clip(min=0)]
    out[after[was]] = True
    return out


def _checked_colors(colors: np.ndarray, n: int) -> np.ndarray:
    colors = np.asarray(colors)
    if colors.shape != (n, 3):
        raise InvalidInput(f"colors must have shape ({n}, 3) like the points, got {colors.shape}")
    return colors


def _in_input_order(
    order: np.ndarray,
    labels_grid: np.ndarray,
    normals: np.ndarray,
    curvature: np.ndarray,
    n_segments: int,
    seconds_normals: float,
    start: float,
) -> Segmentation:
    """The result of a segmenter that worked in grid order (``points[order]``), back in the
    caller's point order."""
    labels = np.empty(len(order), dtype=np.int32)
    labels[order] = labels_grid
    normals_out = np.empty_like(normals)
    normals_out[order] = normals
    curvature_out = np.empty_like(curvature)
    curvature_out[order] = curvature
    return Segmentation(
        labels=labels,
        normals=normals_out,
        curvature=curvature_out,
        n_segments=n_segments,
        n_unassigned=int(np.count_nonzero(labels < 0)),
        seconds_normals=seconds_normals,
        seconds_growing=time.perf_counter() - start - seconds_normals,
    )
