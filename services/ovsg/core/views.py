"""Per-segment view association: reproject each segment into its candidate frames, keep the
points that pass a depth test against the frame's own depth, and turn the visible projections
into a crop box (bbox x crop_scale, clipped to the image). Then the view budget: of each
segment's views, near-duplicates are dropped and at most ``max_views`` are kept, chosen by
visibility and viewpoint diversity (``budget_views``)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from .datasets.base import Frame
from .fusion import FusedCloud


@dataclass
class ViewTable:
    """One row per (segment, frame) view that passed the visibility test."""

    segment: np.ndarray  # (V,) int32
    frame_pos: np.ndarray  # (V,) int32 position in FusedCloud.frame_ids
    bbox: np.ndarray  # (V, 4) float32 x0 y0 x1 y1 crop box in colour pixels (scaled, clipped)
    visible: np.ndarray  # (V,) int32 distinct visible pixels
    n_considered: int = -1  # views that passed the visibility test, before the budget (-1: len)

    def __post_init__(self) -> None:
        if self.n_considered < 0:
            self.n_considered = len(self.segment)

    def __len__(self) -> int:
        return len(self.segment)

    def take(self, idx: np.ndarray) -> ViewTable:
        return ViewTable(
            self.segment[idx], self.frame_pos[idx], self.bbox[idx], self.visible[idx], self.n_considered
        )


@dataclass(frozen=True)
class ViewParams:
    crop_scale: float = 1.5
    min_visible_pixels: int = 20
    max_views: int | None = None  # the view budget per segment; None keeps every view
    depth_tolerance: float = 0.03  # metres, plus depth_tolerance_rel x depth
    depth_tolerance_rel: float = 0.02
    # Paper's suggested adaptive crop scale: off by default. When on, small or distant objects get
    # more context: scale = crop_scale * clip(reference_size / apparent size, 1, max_adaptive_scale).
    adaptive_crop: bool = False
    adaptive_reference_px: float = 96.0
    max_adaptive_scale: float = 2.5
    # Near-duplicates (only with a budget): a view whose camera is within duplicate_translation m
    # and duplicate_rotation degrees of an already chosen view of the segment, and whose crop box
    # overlaps that view's by IoU >= duplicate_iou, shows the same pixels again.
    duplicate_translation: float = 0.15
    duplicate_rotation: float = 15.0
    duplicate_iou: float = 0.7
    # Weight of viewpoint diversity against visibility when the budget picks views.
    diversity_weight: float = 0.5


def scale_box(
    x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray, scale: np.ndarray | float, w: int, h: int
) -> np.ndarray:
    """Scale boxes about their centres and clip them to a w x h image."""
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    half_w, half_h = (x1 - x0) / 2 * scale, (y1 - y0) / 2 * scale
    box = np.stack([cx - half_w, cy - half_h, cx + half_w, cy + half_h], axis=1)
    box[:, [0, 2]] = np.clip(box[:, [0, 2]], 0, w)
    box[:, [1, 3]] = np.clip(box[:, [1, 3]], 0, h)
    return box.astype(np.float32)


class SegmentIndex:
    """Points grouped by segment once, so per-frame reductions are contiguous slices."""

    def __init__(self, cloud: FusedCloud, labels: np.ndarray):
        assigned = np.flatnonzero(labels >= 0)
        order = assigned[np.argsort(labels[assigned], kind="stable")]
        self.order = order
        self.points = cloud.points[order].astype(np.float64)
        self.segment = labels[order].astype(np.int32)
        self.n_segments = int(labels.max()) + 1 if len(assigned) else 0
        # Candidate frames per segment, from provenance.
        self.candidates = np.zeros((self.n_segments, len(cloud.frame_ids)), dtype=bool)
        starts = np.searchsorted(self.segment, np.arange(self.n_segments))
        ends = np.searchsorted(self.segment, np.arange(self.n_segments), side="right")
        for s in range(self.n_segments):
            self.candidates[s, cloud.frames_seeing(order[starts[s] : ends[s]])] = True
        self.starts, self.ends = starts, ends


def _frame_views(index: SegmentIndex, frame: Frame, position: int, p: ViewParams) -> ViewTable:
    segs = np.flatnonzero(index.candidates[:, position])
    empty = ViewTable(*(np.zeros(0, np.int32),) * 2, np.zeros((0, 4), np.float32), np.zeros(0, np.int32))
    if len(segs) == 0:
        return empty
    sel = np.concatenate([np.arange(index.starts[s], index.ends[s]) for s in segs])
    pts, seg = index.points[sel], index.segment[sel]

    camera_T_world = np.linalg.inv(frame.world_T_camera)
    cam = pts @ camera_T_world[:3, :3].T + camera_T_world[:3, 3]
    z = cam[:, 2]
    front = z > 1e-3
    cam, z, seg = cam[front], z[front], seg[front]

    Kd = frame.K_depth
    hd, wd = frame.depth.shape
    ud = np.floor(cam[:, 0] / z * Kd[0, 0] + Kd[0, 2]).astype(np.int64)
    vd = np.floor(cam[:, 1] / z * Kd[1, 1] + Kd[1, 2]).astype(np.int64)
    inside = (ud >= 0) & (ud < wd) & (vd >= 0) & (vd < hd)
    cam, z, seg, ud, vd = cam[inside], z[inside], seg[inside], ud[inside], vd[inside]
    d = frame.depth[vd, ud]
    # Visible: the frame measured a surface at (about) the point's depth; a point behind the
    # measured surface is occluded, a pixel without depth says nothing and does not count.
    tol = p.depth_tolerance + p.depth_tolerance_rel * z
    vis = (d > 0) & (np.abs(z - d) <= tol)
    if not vis.any():
        return empty
    cam, z, seg = cam[vis], z[vis], seg[vis]
    pix = vd[vis] * wd + ud[vis]

    # Distinct visible pixels per segment (several points can land in one pixel).
    uniq = np.unique(seg.astype(np.int64) * (hd * wd) + pix)
    counts = np.bincount((uniq // (hd * wd)).astype(np.int64), minlength=index.n_segments)

    Kc = frame.K_color
    hc, wc = frame.color.shape[:2]
    uc = cam[:, 0] / z * Kc[0, 0] + Kc[0, 2]
    vc = cam[:, 1] / z * Kc[1, 1] + Kc[1, 2]
    # seg is sorted (points were grouped by segment), so reduceat gives per-segment extrema.
    bounds = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]])
    present = seg[bounds]
    x0, x1 = np.minimum.reduceat(uc, bounds), np.maximum.reduceat(uc, bounds) + 1
    y0, y1 = np.minimum.reduceat(vc, bounds), np.maximum.reduceat(vc, bounds) + 1
    keep = counts[present] >= p.min_visible_pixels
    if not keep.any():
        return empty
    present, x0, x1, y0, y1 = present[keep], x0[keep], x1[keep], y0[keep], y1[keep]
    scale: np.ndarray | float = p.crop_scale
    if p.adaptive_crop:
        apparent = np.maximum(x1 - x0, y1 - y0)
        scale = p.crop_scale * np.clip(
            p.adaptive_reference_px / np.maximum(apparent, 1.0), 1.0, p.max_adaptive_scale
        )
    box = scale_box(x0, y0, x1, y1, scale, wc, hc)
    ok = (box[:, 2] - box[:, 0] >= 2) & (box[:, 3] - box[:, 1] >= 2)
    return ViewTable(
        present[ok].astype(np.int32),
        np.full(int(ok.sum()), position, dtype=np.int32),
        box[ok],
        counts[present[ok]].astype(np.int32),
    )


def associate_views(
    cloud: FusedCloud,
    labels: np.ndarray,
    frames: Iterable[tuple[int, Frame]],
    params: ViewParams,
    progress: Callable[[float], None] | None = None,
) -> ViewTable:
    """All views of all segments over ``frames`` ((position, frame) pairs), then the view budget
    (``budget_views``) when ``params.max_views`` is set."""
    index = SegmentIndex(cloud, labels)
    tables = []
    camera_T: dict[int, np.ndarray] = {}  # world_T_camera per frame position
    n = len(cloud.frame_ids)
    for i, (position, frame) in enumerate(frames):
        tables.append(_frame_views(index, frame, position, params))
        camera_T[position] = frame.world_T_camera
        if progress and n:
            progress((i + 1) / n)
    if not tables:
        return ViewTable(*(np.zeros(0, np.int32),) * 2, np.zeros((0, 4), np.float32), np.zeros(0, np.int32))
    table = ViewTable(
        np.concatenate([t.segment for t in tables]),
        np.concatenate([t.frame_pos for t in tables]),
        np.concatenate([t.bbox for t in tables]),
        np.concatenate([t.visible for t in tables]),
    )
    if params.max_views is None or not len(table):
        return table
    centroids = np.zeros((index.n_segments, 3))
    for s in np.unique(table.segment):
        centroids[s] = index.points[index.starts[s] : index.ends[s]].mean(axis=0)
    return budget_views(table, camera_T, centroids, params)


def budget_views(
    table: ViewTable, camera_T: dict[int, np.ndarray], centroids: np.ndarray, params: ViewParams
) -> ViewTable:
    """At most ``params.max_views`` views per segment, none a near-duplicate of another.

    Greedy, per segment: the most visible view first (ties: the earlier frame), then each time the
    view with the best mix of visibility (relative to the segment's most visible view) and
    viewpoint diversity (the angle, seen from the segment's centroid, to the nearest chosen
    camera, over pi); after each pick its near-duplicates (``ViewParams``) are dropped. The
    chosen rows keep the table's order."""
    assert params.max_views is not None
    positions = np.array(sorted(camera_T))
    poses = np.stack([camera_T[int(p)] for p in positions])
    row_pose = np.searchsorted(positions, table.frame_pos)
    centre = poses[row_pose, :3, 3]
    rotation = poses[row_pose, :3, :3]
    order = np.lexsort((table.frame_pos, -table.visible, table.segment))
    bounds = np.flatnonzero(np.r_[True, table.segment[order][1:] != table.segment[order][:-1], True])
    chosen: list[np.ndarray] = []
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        rows = order[lo:hi]  # one segment's views, most visible first
        if len(rows) <= 1:
            chosen.append(rows)
            continue
        chosen.append(rows[_greedy(table, rows, centre, rotation, centroids, params)])
    return table.take(np.sort(np.concatenate(chosen)))


def _greedy(
    table: ViewTable,
    rows: np.ndarray,
    centre: np.ndarray,
    rotation: np.ndarray,
    centroids: np.ndarray,
    p: ViewParams,
) -> np.ndarray:
    """Indices into ``rows`` (one segment's views, most visible first) that the budget keeps."""
    assert p.max_views is not None
    visibility = table.visible[rows] / table.visible[rows].max()
    direction = centre[rows] - centroids[table.segment[rows[0]]]
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-9)
    nearest_angle = np.full(len(rows), np.pi)  # to the closest chosen viewpoint
    alive = np.ones(len(rows), bool)
    min_trace = 1.0 + 2.0 * np.cos(np.radians(p.duplicate_rotation))
    boxes = table.bbox[rows]
    picked: list[int] = []
    while alive.any() and len(picked) < p.max_views:
        score = (1 - p.diversity_weight) * visibility + p.diversity_weight * nearest_angle / np.pi
        j = int(np.argmax(np.where(alive, score, -np.inf)))  # ties: the earlier, more visible row
        picked.append(j)
        alive[j] = False
        cos = np.clip(direction @ direction[j], -1.0, 1.0)
        nearest_angle = np.minimum(nearest_angle, np.arccos(cos))
        near = np.linalg.norm(centre[rows] - centre[rows[j]], axis=1) < p.duplicate_translation
        # trace(Rj^T R) = 1 + 2 cos(angle between the two cameras' orientations)
        turned = np.einsum("ij,nij->n", rotation[rows[j]], rotation[rows]) <= min_trace
        alive &= ~(near & ~turned & (_iou(boxes, boxes[j]) >= p.duplicate_iou))
    return np.array(sorted(picked), dtype=np.int64)


def _iou(boxes: np.ndarray, box: np.ndarray) -> np.ndarray:
    """IoU of every row of ``boxes`` (x0 y0 x1 y1) with ``box``."""
    w = np.clip(np.minimum(boxes[:, 2], box[2]) - np.maximum(boxes[:, 0], box[0]), 0, None)
    h = np.clip(np.minimum(boxes[:, 3], box[3]) - np.maximum(boxes[:, 1], box[1]), 0, None)
    inter = w * h
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    return inter / np.maximum(area + (box[2] - box[0]) * (box[3] - box[1]) - inter, 1e-9)
