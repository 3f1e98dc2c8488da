"""Pydantic models shared by the services: per-scene parameters, scene records, object nodes."""

from __future__ import annotations

import enum
import time
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from .keys import DEFAULT_TENANT
from .limits import MAX_LABELS, MAX_TEXT_CHARS


class SceneStatus(str, enum.Enum):
    queued = "queued"
    running = "running"
    ready = "ready"
    failed = "failed"
    live = "live"  # frames are streaming in; queries answer over the map built so far


class Stage(str, enum.Enum):
    loading = "loading"
    mapping = "mapping"
    segmenting = "segmenting"
    encoding = "encoding"
    finalizing = "finalizing"


# The paper's per-object feature strategies (implemented in ovsg.core.strategies).
SelectionStrategy = Literal[
    "min_entropy", "max_score", "mean", "entropy_weighted_mean", "score_weighted_mean", "mode"
]

# How the fused cloud becomes objects (ovsg.core.segmentation): "paper" is PCL's region growing as
# the paper runs it (knn, smoothness_rad, curvature); "convex" merges noise-tolerant patches across
# convex edges, which keeps curved and composite objects whole on real sensors.
Segmenter = Literal["paper", "convex"]


class SceneParams(BaseModel):
    """Per-scene parameters, sent as the ``params`` JSON form field of an upload."""

    model_config = ConfigDict(extra="forbid")

    stride: int = Field(1, ge=1, le=1000, description="Consider every stride-th frame.")
    # Keyframes (ovsg.core.stages.select_frames): of the strided frames, one is kept when the camera
    # moved keyframe_translation or turned keyframe_rotation since the last kept one. The defaults
    # keep 68 of redkitchen's 500 frames (docs/architecture.md, "Keyframes"); either at 0 keeps
    # every strided frame.
    keyframe_translation: float = Field(
        0.05, ge=0.0, le=10.0, description="Keep a frame once the camera moved this far (m) since the last."
    )
    keyframe_rotation: float = Field(
        10.0,
        ge=0.0,
        le=180.0,
        description="Keep a frame once the camera turned this much (deg) since the last.",
    )
    voxel_size: float = Field(0.02, gt=0.001, le=0.5, description="Fusion voxel size in metres.")
    depth_trunc: float = Field(4.0, gt=0.1, le=50.0, description="Depth beyond this (m) is ignored.")
    segmenter: Segmenter = Field(
        "convex", description='"convex" (whole objects, the default) or "paper" (PCL region growing).'
    )
    knn: int = Field(100, ge=3, le=500, description='"paper": neighbours for normals and region growing.')
    smoothness_rad: float = Field(0.05, gt=0.0, le=3.15, description='"paper": region growing normal angle.')
    curvature: float = Field(1.0, gt=0.0, description='"paper": region growing curvature threshold.')
    min_segment_points: int = Field(
        50, ge=1, description='Smaller segments: unassigned ("paper") or absorbed by a neighbour ("convex").'
    )
    crop_scale: float = Field(1.5, gt=0.1, le=10.0, description="2D bbox scale around a segment.")
    adaptive_crop: bool = Field(
        False, description="Scale crops up for small or distant objects (the paper's suggestion)."
    )
    # The view budget (ovsg.core.views.budget_views): near-duplicate views are dropped and at most
    # max_views per object are encoded, by visibility and viewpoint diversity. The default leaves
    # the min-entropy view of >= 98% of objects as with every view (docs/architecture.md, "View budget").
    max_views: int | None = Field(
        20, ge=1, description="View budget per object (near-duplicates dropped); None keeps every view."
    )
    min_visible_pixels: int = Field(20, ge=1, description="A view needs this many visible points.")
    entropy_prompts: list[str] | None = Field(None, description="Entropy prompt list; None: default.")
    label_prompts: list[str] | None = Field(None, description="Label prompt list; None: default.")
    selection: SelectionStrategy = Field("min_entropy", description="Per-object feature selection strategy.")

    @field_validator("entropy_prompts", "label_prompts")
    @classmethod
    def _non_empty_prompts(cls, v: list[str] | None) -> list[str] | None:
        if v is not None:
            v = [p.strip() for p in v if p and p.strip()]
            if not v:
                raise ValueError("prompt list must contain at least one non-empty prompt")
            if len(v) > MAX_LABELS or any(len(p) > MAX_TEXT_CHARS for p in v):
                raise ValueError(f"at most {MAX_LABELS} prompts of at most {MAX_TEXT_CHARS} characters")
        return v


class LiveCamera(BaseModel):
    """The camera of a live scene: one pinhole for colour and depth (registered, same size)."""

    model_config = ConfigDict(extra="forbid")

    w: int = Field(ge=8, le=8192, description="Image width in pixels (colour and depth).")
    h: int = Field(ge=8, le=8192, description="Image height in pixels.")
    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float


class SceneRecord(BaseModel):
    """The status record of a scene; the one thing kept for a failed scene."""

    id: str
    name: str = ""
    tenant: str = Field(DEFAULT_TENANT, description="The tenant whose API key uploaded the scene.")
    status: SceneStatus = SceneStatus.queued
    stage: Stage | None = None
    progress: float = 0.0
    error: str | None = None
    format: str | None = None
    params: SceneParams = Field(default_factory=SceneParams)
    stats: dict[str, float | int | str] = Field(default_factory=dict)
    created_at: float = Field(default_factory=time.time)
    updated_at: float = Field(default_factory=time.time)


class BestView(BaseModel):
    frame: int
    bbox: list[float]  # x0, y0, x1, y1 in the frame's pixels


class ObjectNode(BaseModel):
    id: int
    label: str
    label_score: float
    n_points: int
    centroid: list[float]
    aabb_min: list[float]
    aabb_max: list[float]
    best_view: BestView | None
    entropy: float | None
    n_views: int = 0


Relation = Literal["on", "under", "inside", "next_to", "near"]


class GraphEdge(BaseModel):
    source: int = Field(description="Object id.")
    target: int = Field(description="Object id.")
    relation: Relation = Field(description="source <relation> target; next_to and near are symmetric.")
    distance: float = Field(description="Smallest gap between the two objects' points, metres.")


class CaptureCamera(BaseModel):
    eye: list[float] = Field(description="Mean position of the capture's cameras.")
    forward: list[float] = Field(description="Their mean viewing direction (unit).")


class SceneGraphEdges(BaseModel):
    """The edges of a scene (artifact ``graph.json``), computed at finalize from the objects' points."""

    up: list[float] = Field(description="The world's up axis the relations were computed in.")
    up_source: Literal["planes", "poses"] = Field(
        description="'planes': the cameras' up refined by horizontal planes; 'poses': the cameras' up only."
    )
    params: dict[str, float] = Field(description="Thresholds of ovsg.core.relations.RelationParams.")
    edges: list[GraphEdge]
    camera: CaptureCamera | None = Field(
        None, description="Where the capture looked from (a viewer's start)."
    )


class ResumePoint(BaseModel):
    """Where a handed-back scene stopped encoding: its views came in ``n_batches`` crop batches
    (fixed by the scene's data and params) and selection holds those of ``batches_done``."""

    n_views: int
    n_batches: int
    batches_done: list[int]
    views_done: int


class IngestJob(BaseModel):
    """What the query API puts on the job bus for one upload."""

    scene_id: str
    upload_path: str
    attempt: int = 0
    resume: ResumePoint | None = None  # set when a stopping worker handed the scene back
