"""Typed interfaces services use to call each other.

In deployments these are implemented by the gRPC clients ``ovsg.common.encoder_client`` and
``ovsg.common.selection_client``; in
``ovsg serve`` the service objects themselves are passed in (in-process calls, same types).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class ModelInfo:
    name: str
    dim: int
    input_size: int
    logit_scale: float
    device: str = "cpu"
    dtype: str = "float32"


class EncoderAPI(Protocol):
    def info(self) -> ModelInfo: ...

    def encode_images(self, crops: np.ndarray) -> np.ndarray:
        """(N, S, S, 3) uint8 RGB at the model's input size -> (N, D) float32, L2-normalised."""
        ...

    def encode_texts(self, texts: Sequence[str]) -> np.ndarray:
        """N prompts -> (N, D) float32, L2-normalised (a zero row stays zero)."""
        ...


@dataclass(frozen=True)
class ViewRef:
    object_id: int
    frame: int
    bbox: tuple[float, float, float, float]  # x0, y0, x1, y1 in frame pixels
    visible_pixels: int = 0


@dataclass(frozen=True)
class ObjectGeometry:
    object_id: int
    n_points: int
    centroid: tuple[float, float, float]
    aabb_min: tuple[float, float, float]
    aabb_max: tuple[float, float, float]


@dataclass
class SelectedView:
    object_id: int
    view: ViewRef | None
    entropy: float | None
    label: str
    label_score: float
    n_views: int = 0
    extra: dict[str, float] = field(default_factory=dict)


class SelectionAPI(Protocol):
    def begin_scene(
        self,
        scene_id: str,
        entropy_prompts: Sequence[str],
        label_prompts: Sequence[str],
        strategy: str = "min_entropy",
        resume: bool = False,
    ) -> int:
        """Start a scene and return 0; with ``resume``, keep the state of a scene begun earlier
        and still open (a worker took over a handed-back scene) and return how many views it holds
        (0 when there was none: it was begun anew)."""
        ...

    def add_views(self, scene_id: str, views: Sequence[ViewRef], features: np.ndarray) -> int: ...

    def finalize_scene(self, scene_id: str, objects: Sequence[ObjectGeometry]) -> list[SelectedView]: ...

    def drop_scene(self, scene_id: str) -> bool:
        """Forget a scene's state (its job failed); False when it was not active."""
        ...
