"""The selection service: per-view entropy, per-object feature selection, labelling, and writing the
object nodes and the feature matrix of a scene to the store (implements ``SelectionAPI``)."""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..common import artifacts, keys
from ..common.errors import Conflict, InvalidInput, SceneNotBegun
from ..common.interfaces import EncoderAPI, ObjectGeometry, SelectedView, ViewRef
from ..common.keys import DEFAULT_TENANT
from ..common.prompts import (
    DEFAULT_TEMPLATE,
    PromptListLookup,
    default_entropy_prompts,
    default_label_prompts,
    prompt_text,
    resolve_prompts,
)
from ..common.schemas import BestView, ObjectNode, SceneStatus
from ..common.store import Store
from ..core.entropy import cosine, l2_normalise, view_stats
from ..core.strategies import DEFAULT_STRATEGY, ObjectSelection, SceneAccumulator, ViewBatch

TEXT_CACHE_LISTS = 64  # prompt lists whose embeddings are kept (lists can come from users)
# A scene that gets no call for this long was abandoned (its ingestion worker died): its state is
# dropped when the next scene begins.
IDLE_SCENE_TTL_S = 3600.0

log = logging.getLogger(__name__)


@dataclass
class _Scene:
    accumulator: SceneAccumulator
    entropy_embeddings: np.ndarray  # (P, D) float64, unit rows or zero rows
    labels: list[str]
    label_embeddings: np.ndarray  # (L, D)
    logit_scale: float
    lock: threading.Lock = field(default_factory=threading.Lock)
    closed: bool = False  # finalized, dropped or restarted: later calls are refused
    last_call: float = field(default_factory=time.monotonic)
    views: int = 0  # views accepted so far


class SelectionService:
    def __init__(
        self,
        store: Store,
        encoder: EncoderAPI,
        model_name: str | None = None,
        prompt_template: str = DEFAULT_TEMPLATE,
        idle_scene_ttl_s: float = IDLE_SCENE_TTL_S,
    ) -> None:
        """``prompt_template`` turns a label into the text sent to the encoder, e.g.
        ``"a photo of a {}"``; labels always have '-' replaced by ' ' first."""
        if prompt_template.count("{}") != 1:
            raise ValueError(f"prompt template needs exactly one '{{}}': {prompt_template!r}")
        self.store = store
        self.encoder = encoder
        self.model_name = model_name
        self.prompt_template = prompt_template
        self.idle_scene_ttl_s = idle_scene_ttl_s
        self._scenes: dict[str, _Scene] = {}
        self._lock = threading.Lock()
        self._text_cache: OrderedDict[tuple[str, tuple[str, ...]], np.ndarray] = OrderedDict()
        self._text_lock = threading.Lock()

    # --- SelectionAPI ----------------------------------------------------------------------------
    def begin_scene(
        self,
        scene_id: str,
        entropy_prompts: Sequence[str],
        label_prompts: Sequence[str],
        strategy: str = DEFAULT_STRATEGY,
        resume: bool = False,
    ) -> int:
        """Start or restart a scene (empty prompt lists mean the model's defaults) and return 0.
        With ``resume``, a scene already begun and still open keeps its state: returns its views."""
        keys.check_scene_id(scene_id)
        if resume:
            with self._lock:
                current = self._scenes.get(scene_id)
            if current is not None:
                with current.lock:
                    if not current.closed:
                        current.last_call = time.monotonic()
                        return current.views
        accumulator = SceneAccumulator(strategy)
        info = self.encoder.info()
        model = self.model_name or info.name
        # '@name' entries may name lists the scene's tenant registered (POST /v1/prompt-lists).
        record = self.store.get_scene(scene_id)
        lookup = self.store.prompt_lookup(record.tenant if record is not None else DEFAULT_TENANT)
        entropy_list = _prompt_list(entropy_prompts, default_entropy_prompts(model), "entropy", lookup)
        label_list = _prompt_list(label_prompts, default_label_prompts(model), "label", lookup)
        scene = _Scene(
            accumulator=accumulator,
            entropy_embeddings=self._embed(model, entropy_list),
            labels=label_list,
            label_embeddings=self._embed(model, label_list),
            logit_scale=float(info.logit_scale),
        )
        now = time.monotonic()
        with self._lock:
            old = self._scenes.get(scene_id)
            self._scenes[scene_id] = scene
            idle = [(i, s) for i, s in self._scenes.items() if now - s.last_call > self.idle_scene_ttl_s]
        for idle_id, idle_scene in idle:
            log.warning("dropping scene %s: no call for %.0f s", idle_id, self.idle_scene_ttl_s)
            self._forget(idle_id, idle_scene)
            with idle_scene.lock:
                idle_scene.closed = True
        if old is not None:
            with old.lock:
                old.closed = True
        log.info("scene %s begun (%s, %d entropy and %d label prompts)", scene_id, accumulator.strategy,
                 len(entropy_list), len(label_list))  # fmt: skip
        return 0

    def add_views(self, scene_id: str, views: Sequence[ViewRef], features: np.ndarray) -> int:
        scene = self._scene(scene_id)
        features = _check_features(features, len(views), scene.entropy_embeddings.shape[1])
        if not views:
            return 0
        # Unit rows, so that means are means of directions whatever a caller sent.
        features = l2_normalise(features).astype(np.float32)
        # The heavy part runs outside the scene lock so that concurrent callers overlap.
        stats = view_stats(features, scene.entropy_embeddings, scene.logit_scale)
        label_index = None
        if scene.accumulator.needs_labels:
            label_index = cosine(features, scene.label_embeddings).argmax(axis=1)
        batch = ViewBatch(views, features, stats.entropy, stats.max_score, label_index)
        with scene.lock:
            _check_open(scene, scene_id)
            scene.accumulator.add(batch)
            scene.views += len(views)
            scene.last_call = time.monotonic()
        return len(views)

    def finalize_scene(self, scene_id: str, objects: Sequence[ObjectGeometry]) -> list[SelectedView]:
        """Label every object, write OBJECTS and FEATURES in one store call, forget the scene.

        Objects without any view are written too (label "", score 0, no view, zero feature row) so
        that feature rows stay aligned with objects; views of objects not listed are ignored.
        """
        scene = self._scene(scene_id)
        ids = [o.object_id for o in objects]
        if len(set(ids)) != len(ids):
            raise InvalidInput("finalize_scene: duplicate object ids")
        with scene.lock:
            _check_open(scene, scene_id)
            selections = [scene.accumulator.result(object_id) for object_id in ids]
            dim = scene.entropy_embeddings.shape[1]
            features = np.zeros((len(ids), dim))
            for row, sel in enumerate(selections):
                if sel is not None:
                    features[row] = sel.feature
            features = l2_normalise(features)
            scores = cosine(features, scene.label_embeddings)
            selected = [
                _label(obj.object_id, sel, scene.labels, row)
                for obj, sel, row in zip(objects, selections, scores, strict=True)
            ]
            nodes = [_node(obj, sel) for obj, sel in zip(objects, selected, strict=True)]
            self.store.put_artifacts(
                scene_id,
                {
                    artifacts.OBJECTS: artifacts.encode_objects(nodes),
                    artifacts.FEATURES: artifacts.encode_matrix(features.astype(np.float32)),
                },
                # Only the scene's ingestion job writes its objects: never a ready, failed or
                # unknown scene (a stray or forged FinalizeScene would replace a scene's objects).
                expect=SceneStatus.running,
            )
            scene.closed = True
        self._forget(scene_id, scene)
        return selected

    # --- housekeeping ----------------------------------------------------------------------------
    def drop_scene(self, scene_id: str) -> bool:
        """Forget a scene's in-memory state; False when it was not begun."""
        with self._lock:
            scene = self._scenes.pop(scene_id, None)
        if scene is None:
            return False
        with scene.lock:
            scene.closed = True
        return True

    def active_scenes(self) -> list[str]:
        with self._lock:
            return sorted(self._scenes)

    # --- internals -------------------------------------------------------------------------------
    def _scene(self, scene_id: str) -> _Scene:
        with self._lock:
            scene = self._scenes.get(scene_id)
        if scene is None:  # never begun here, or this process restarted since
            raise SceneNotBegun(f"scene {scene_id} was not begun")
        return scene

    def _forget(self, scene_id: str, scene: _Scene) -> None:
        with self._lock:
            if self._scenes.get(scene_id) is scene:
                del self._scenes[scene_id]

    def _embed(self, model: str, labels: list[str]) -> np.ndarray:
        texts = tuple(prompt_text(label, self.prompt_template) for label in labels)
        key = (model, texts)
        with self._text_lock:
            cached = self._text_cache.get(key)
            if cached is not None:
                self._text_cache.move_to_end(key)
                return cached
        embeddings = l2_normalise(self.encoder.encode_texts(list(texts)))
        if embeddings.shape[0] != len(texts):
            raise ValueError(f"encoder returned {embeddings.shape[0]} text embeddings for {len(texts)} texts")
        with self._text_lock:
            self._text_cache[key] = embeddings
            while len(self._text_cache) > TEXT_CACHE_LISTS:
                self._text_cache.popitem(last=False)
        return embeddings


def _prompt_list(given: Sequence[str], default: list[str], what: str, lookup: PromptListLookup) -> list[str]:
    if not given:
        return default
    resolved = resolve_prompts(given, lookup)
    if not resolved:
        raise InvalidInput(f"the {what} prompt list has no non-empty prompt")
    return resolved


def _check_features(features: np.ndarray, n_views: int, dim: int) -> np.ndarray:
    features = np.asarray(features)
    if features.ndim != 2 or features.shape[0] != n_views:
        raise InvalidInput(f"features must be ({n_views}, {dim}) for {n_views} views, got {features.shape}")
    if features.shape[1] != dim:
        raise InvalidInput(f"features have dimension {features.shape[1]}, the scene's model has {dim}")
    if not np.isfinite(features).all():
        raise InvalidInput("features contain NaN or infinite values")
    return features


def _check_open(scene: _Scene, scene_id: str) -> None:
    if scene.closed:
        raise Conflict(f"scene {scene_id} was not begun (it was finalized, dropped or restarted)")


def _label(
    object_id: int, sel: ObjectSelection | None, labels: list[str], scores: np.ndarray
) -> SelectedView:
    """Argmax cosine over the label prompts, unless the strategy chose the label ("mode")."""
    if sel is None:
        return SelectedView(object_id, None, None, "", 0.0)
    index = int(scores.argmax()) if sel.label_index is None else sel.label_index
    return SelectedView(
        object_id, sel.view, sel.entropy, labels[index], float(scores[index]), sel.n_views, dict(sel.extra)
    )


def _node(geometry: ObjectGeometry, sel: SelectedView) -> ObjectNode:
    view = sel.view
    return ObjectNode(
        id=geometry.object_id,
        label=sel.label,
        label_score=sel.label_score,
        n_points=geometry.n_points,
        centroid=list(geometry.centroid),
        aabb_min=list(geometry.aabb_min),
        aabb_max=list(geometry.aabb_max),
        best_view=None if view is None else BestView(frame=view.frame, bbox=list(view.bbox)),
        entropy=sel.entropy,
        n_views=sel.n_views,
    )
