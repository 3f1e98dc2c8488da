"""Every view of every object of a dataset, encoded, for the studies (``study.py``).

The stages are the pipeline's own (``ovsg.core.stages``: frames, fusion, segmentation, view
association, crops, all from the same ``SceneParams``); the difference from ``ScenePipeline`` is that every
per-view feature is kept instead of being reduced by selection. That is O(views x dim) memory: for
evaluation only. Objects are either the region-growing segments (what the service builds) or the
ground-truth objects (the paper's studies: each fused point takes the object of its nearest
ground-truth vertex).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..common.interfaces import EncoderAPI, ViewRef
from ..common.schemas import SceneParams
from ..core import stages
from ..core.datasets import RGBDDataset
from ..core.fusion import FusedCloud
from .replica_gt import GroundTruth

ENCODE_BATCH = 64  # crops per encoder call


@dataclass
class SceneObjects:
    """The fused cloud of a dataset and its objects (segment id per point, -1 = none)."""

    dataset: RGBDDataset
    plan: stages.FramePlan  # the fused frames
    cloud: FusedCloud
    segment: np.ndarray  # (N,) int32
    stats: dict[str, float | int]  # counts and seconds per stage


@dataclass(frozen=True)
class EncodedViews:
    views: list[ViewRef]
    features: np.ndarray  # (V, D) float32, row i belongs to views[i]


def gt_segments(points: np.ndarray, gt: GroundTruth) -> np.ndarray:
    """Each point's ground-truth object (nearest mesh vertex), numbered 0..n-1 in object-id order;
    -1 where that vertex belongs to no object."""
    _, nearest = cKDTree(gt.xyz).query(np.asarray(points, np.float64))
    object_id = gt.object_id[nearest]
    known = object_id >= 0
    segment = np.full(len(points), -1, np.int32)
    segment[known] = np.unique(object_id[known], return_inverse=True)[1].reshape(-1)
    return segment


def build_objects(
    dataset: RGBDDataset, params: SceneParams, segmentation: str, gt: GroundTruth | None = None
) -> SceneObjects:
    """Fuse the frames ``params`` select and split the cloud into objects: ``segmentation`` is
    "region-growing" (the service's segments) or "gt" (the objects of ``gt``)."""
    if segmentation not in ("region-growing", "gt"):
        raise ValueError(f"unknown segmentation {segmentation!r}")
    plan = stages.select_frames(dataset, params)
    t = time.perf_counter()
    cloud = stages.fuse(dataset, plan, params)
    stats: dict[str, float | int] = {"n_frames": len(plan.positions), "n_points": len(cloud.points)}
    stats["seconds_mapping"] = round(time.perf_counter() - t, 3)
    t = time.perf_counter()
    if segmentation == "gt":
        if gt is None:
            raise ValueError("ground-truth segmentation needs the ground truth")
        segment = gt_segments(cloud.points, gt)
    else:
        segment = stages.segment(cloud, params).labels
    stats["n_segments"] = int(segment.max()) + 1 if (segment >= 0).any() else 0
    stats["seconds_segmenting"] = round(time.perf_counter() - t, 3)
    return SceneObjects(dataset, plan, cloud, segment, stats)


def encode_views(
    objects: SceneObjects,
    params: SceneParams,
    encoder: EncoderAPI,
    crop_scale: float | None = None,
) -> EncodedViews:
    """Every view that passes the pipeline's visibility test (``params``, ``crop_scale`` overriding
    ``params.crop_scale``), cropped, resized to the model input and encoded."""
    if crop_scale is not None:
        params = params.model_copy(update={"crop_scale": crop_scale})
    table = stages.find_views(objects.dataset, objects.plan, objects.cloud, objects.segment, params)
    size = encoder.info().input_size
    views: list[ViewRef] = []
    chunks: list[np.ndarray] = []
    for crops, batch_views in stages.crop_batches(objects.dataset, objects.plan, table, size, ENCODE_BATCH):
        views.extend(batch_views)
        chunks.append(encoder.encode_images(crops))
    dim = encoder.info().dim
    features = np.concatenate(chunks) if chunks else np.zeros((0, dim), np.float32)
    return EncodedViews(views, features)
