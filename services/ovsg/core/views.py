"""Per-segment view association: reproject each segment into its candidate frames, keep the
points that pass a depth test against the frame's own depth, and turn the visible projections
into a crop box (bbox x crop_scale, clipped to the image)."""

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

    def __len__(self) -> int:
        return len(self.segment)

    def take(self, idx: np.ndarray) -> ViewTable:
        return ViewTable(self.segment[idx], self.frame_pos[idx], self.bbox[idx], self.visible[idx])


@dataclass(frozen=True)
class ViewParams:
    crop_scale: float = 1.5
    min_visible_pixels: int = 20
    max_views: int | None = None
    depth_tolerance: float = 0.03  # metres, plus depth_tolerance_rel x depth
    depth_tolerance_rel: float = 0.02
    # Paper's suggested adaptive crop scale: off by default. When on, small or distant objects get
    # more context: scale = crop_scale * clip(reference_size / apparent size, 1, max_adaptive_scale).
    adaptive_crop: bool = False
    adaptive_reference_px: float = 96.0
    max_adaptive_scale: float = 2.5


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
    """All views of all segments over ``frames`` ((position, frame) pairs), then ``max_views``
    per segment chosen by visible pixel count (ties: earlier frame first)."""
    index = SegmentIndex(cloud, labels)
    tables = []
    n = len(cloud.frame_ids)
    for i, (position, frame) in enumerate(frames):
        tables.append(_frame_views(index, frame, position, params))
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
    if params.max_views is not None and len(table):
        order = np.lexsort((table.frame_pos, -table.visible, table.segment))
        seg_sorted = table.segment[order]
        first = np.searchsorted(seg_sorted, seg_sorted)
        rank = np.arange(len(order)) - first
        table = table.take(np.sort(order[rank < params.max_views]))
    return table
