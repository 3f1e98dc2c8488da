"""The scene's stages, from ``SceneParams`` to the fuse / segment / view calls.

Written once and called by both the ingestion pipeline and ``ovsg study`` so that the two cannot
drift: every per-scene parameter is read here, nowhere else.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from ..common.errors import InvalidInput
from ..common.interfaces import ObjectGeometry, ViewRef
from ..common.schemas import CaptureCamera, GraphEdge, SceneGraphEdges, SceneParams
from .crops import crop_and_resize
from .datasets.base import RGBDDataset
from .fusion import FusedCloud, fuse_frames
from .relations import RelationParams, camera_up, estimate_up, params_dict, scene_relations
from .segmentation import Segmentation, segment_convex, segment_points
from .views import ViewParams, ViewTable, associate_views

ProgressFn = Callable[[float], None]

# Provenance is kept per block of this many metres (docs/architecture.md, "Provenance").
PROVENANCE_BLOCK_M = 0.1


@dataclass
class FramePlan:
    """Which frames of a dataset the scene uses."""

    positions: list[int]  # dataset indices, in order; "frame position" p refers to positions[p]
    n_frames_total: int


def select_frames(dataset: RGBDDataset, params: SceneParams) -> FramePlan:
    """Keyframes of every ``params.stride``-th frame: the first, then each one whose camera moved
    ``keyframe_translation`` metres or turned ``keyframe_rotation`` degrees since the last kept one.
    Poses only: no image is decoded."""
    strided = range(0, len(dataset), params.stride)
    poses = [dataset.pose(i) for i in strided]
    kept = keyframes(poses, params.keyframe_translation, params.keyframe_rotation)
    return FramePlan([strided[k] for k in kept], len(dataset))


def keyframes(world_T_cameras: list[np.ndarray], translation_m: float, rotation_deg: float) -> list[int]:
    """Indices of the poses kept: the first, then each that moved ``translation_m`` or turned
    ``rotation_deg`` from the last kept one (either at 0 keeps every pose)."""
    gate = KeyframeGate(translation_m, rotation_deg)
    return [i for i, pose in enumerate(world_T_cameras) if gate.keep(pose)]


class KeyframeGate:
    """The keyframe test one pose at a time, in order: uploads (``keyframes``) and live scenes,
    which see their poses one by one, keep the same frames."""

    def __init__(self, translation_m: float, rotation_deg: float):
        self.every = translation_m <= 0 or rotation_deg <= 0
        self.translation_m = translation_m
        # cos of the turn from the trace of the relative rotation: trace(Ra^T Rb) = 1 + 2 cos(angle).
        self.min_trace = 1.0 + 2.0 * np.cos(np.radians(rotation_deg))
        self.last: np.ndarray | None = None

    def keep(self, world_T_camera: np.ndarray) -> bool:
        last = self.last
        if not self.every and last is not None:
            moved = np.linalg.norm(world_T_camera[:3, 3] - last[:3, 3]) >= self.translation_m
            turned = np.trace(last[:3, :3].T @ world_T_camera[:3, :3]) <= self.min_trace
            if not (moved or turned):
                return False
        self.last = world_T_camera
        return True


def fuse(
    dataset: RGBDDataset, plan: FramePlan, params: SceneParams, progress: ProgressFn | None = None
) -> FusedCloud:
    """The selected frames fused into one voxel cloud with provenance."""
    cloud = fuse_frames(
        (dataset.load(i) for i in plan.positions),
        voxel_size=params.voxel_size,
        depth_trunc=params.depth_trunc,
        n_frames=len(plan.positions),
        provenance_block=PROVENANCE_BLOCK_M,
        progress=progress,
    )
    return check_fused(cloud, params)


def check_fused(cloud: FusedCloud, params: SceneParams) -> FusedCloud:
    """``cloud`` if it has enough points to segment, else InvalidInput."""
    if len(cloud.points) < params.knn + 1:
        raise InvalidInput(
            f"the frames fuse to only {len(cloud.points)} points; check the depth scale and poses"
        )
    return cloud


def segment(cloud: FusedCloud, params: SceneParams) -> Segmentation:
    """The cloud split into segments (object nodes) by ``params.segmenter``."""
    if params.segmenter == "convex":
        return segment_convex(cloud.points, cloud.view_dirs, cloud.colors, min_size=params.min_segment_points)
    return segment_points(
        cloud.points,
        knn=params.knn,
        smoothness_rad=params.smoothness_rad,
        curvature_threshold=params.curvature,
        min_size=params.min_segment_points,
    )


def view_params(params: SceneParams) -> ViewParams:
    return ViewParams(
        crop_scale=params.crop_scale,
        adaptive_crop=params.adaptive_crop,
        min_visible_pixels=params.min_visible_pixels,
        max_views=params.max_views,
    )


def find_views(
    dataset: RGBDDataset,
    plan: FramePlan,
    cloud: FusedCloud,
    labels: np.ndarray,
    params: SceneParams,
    progress: ProgressFn | None = None,
) -> ViewTable:
    """Every view of every segment that passes the visibility test, with its crop box."""
    frames = ((p, dataset.load(i)) for p, i in enumerate(plan.positions))
    return associate_views(cloud, labels, frames, view_params(params), progress=progress)


def crop_batches(
    dataset: RGBDDataset, plan: FramePlan, table: ViewTable, size: int, batch: int
) -> Iterator[tuple[np.ndarray, list[ViewRef]]]:
    """Crops of every view in ``table``, resized to ``size``, in batches of ``batch`` with their
    ViewRefs. Views are grouped by frame so that each frame is decoded once."""
    buf_crops: list[np.ndarray] = []
    buf_views: list[ViewRef] = []
    order = np.argsort(table.frame_pos, kind="stable")
    frame_pos = table.frame_pos[order]
    for p in np.unique(frame_pos):
        rows = order[frame_pos == p]
        frame = dataset.load(plan.positions[p])
        crops = crop_and_resize(frame.color, table.bbox[rows], size)
        for k, r in enumerate(rows):
            buf_crops.append(crops[k])
            x0, y0, x1, y1 = (float(v) for v in table.bbox[r])
            buf_views.append(
                ViewRef(
                    object_id=int(table.segment[r]),
                    frame=int(frame.index),  # == cloud.frame_ids[p]
                    bbox=(x0, y0, x1, y1),
                    visible_pixels=int(table.visible[r]),
                )
            )
            if len(buf_views) == batch:
                yield np.stack(buf_crops), buf_views
                buf_crops, buf_views = [], []
    if buf_views:
        yield np.stack(buf_crops), buf_views


def batch_sizes(n_views: int, batch: int) -> list[int]:
    """Views in each batch ``crop_batches`` yields for a table of ``n_views`` (its k-th batch is the
    same every time: the order is fixed by the table)."""
    full, rest = divmod(n_views, batch)
    return [batch] * full + ([rest] if rest else [])


def object_geometry(points: np.ndarray, labels: np.ndarray, n_segments: int) -> list[ObjectGeometry]:
    """Size, centroid and axis-aligned box of every segment 0..n_segments-1."""
    order = np.argsort(labels, kind="stable")
    sorted_labels = labels[order]
    starts = np.searchsorted(sorted_labels, np.arange(n_segments))
    ends = np.searchsorted(sorted_labels, np.arange(n_segments), side="right")
    out = []
    for s in range(n_segments):
        pts = points[order[starts[s] : ends[s]]].astype(np.float64)
        out.append(
            ObjectGeometry(
                object_id=s,
                n_points=len(pts),
                centroid=_xyz(pts.mean(axis=0)),
                aabb_min=_xyz(pts.min(axis=0)),
                aabb_max=_xyz(pts.max(axis=0)),
            )
        )
    return out


def scene_graph(
    dataset: RGBDDataset, plan: FramePlan, points: np.ndarray, labels: np.ndarray
) -> SceneGraphEdges:
    """Relations between the segments, in the up frame of the cameras refined by horizontal planes."""
    poses = np.stack([dataset.pose(i) for i in plan.positions])
    axis = estimate_up(points, labels, camera_up(poses))
    relation_params = RelationParams()
    edges = scene_relations(points, labels, np.array(axis.up), relation_params)
    forward = poses[:, :3, 2].mean(axis=0)
    camera = CaptureCamera(
        eye=list(_xyz(poses[:, :3, 3].mean(axis=0))),
        forward=list(_xyz(forward / max(np.linalg.norm(forward), 1e-9))),
    )
    return SceneGraphEdges(
        up=list(axis.up),
        up_source=axis.source,
        params=params_dict(relation_params),
        edges=[
            GraphEdge(source=e.source, target=e.target, relation=e.relation, distance=e.distance)
            for e in edges
        ],
        camera=camera,
    )


def _xyz(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))
