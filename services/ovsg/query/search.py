"""Text search and labelling over a scene's object features: the one ranking REST and gRPC share."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..common.errors import Conflict
from ..common.interfaces import EncoderAPI
from ..common.limits import DEFAULT_TOP_K, check_labels
from ..common.prompts import prompt_text, resolve_prompts
from ..common.schemas import ObjectNode
from .scene_cache import LoadedScene, SceneCache


def rank(features: np.ndarray, query: np.ndarray, top_k: int) -> list[tuple[int, float]]:
    """(row, cosine) of the ``top_k`` best rows, best first; ties keep row order.

    Rows and query are L2-normalised (a zero row or query scores 0 everywhere), so the dot
    product is the cosine.
    """
    scores = features @ query
    order = np.argsort(-scores, kind="stable")[:top_k]
    return [(int(i), float(scores[i])) for i in order]


def best_labels(features: np.ndarray, label_embeddings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row: the index of the label with the highest cosine, and that cosine."""
    cosines = features @ label_embeddings.T
    best = np.argmax(cosines, axis=1)
    return best, cosines[np.arange(len(best)), best]


@dataclass(frozen=True)
class Hit:
    object: ObjectNode
    score: float


class Searcher:
    """Scene features from the cache, text embeddings from the encoder."""

    def __init__(self, cache: SceneCache, encoder: EncoderAPI):
        self.cache = cache
        self.encoder = encoder

    def search(self, scene_id: str, text: str, top_k: int = DEFAULT_TOP_K) -> list[Hit]:
        """``text`` and ``top_k`` were checked at the edge (common.limits)."""
        scene = self.cache.get(scene_id)
        if not scene.objects:
            return []
        query = self._embed(scene, [text])[0]
        return [Hit(scene.objects[row], score) for row, score in rank(scene.features, query, top_k)]

    def label(self, scene_id: str, labels: Sequence[str]) -> dict[int, tuple[str, float]]:
        """object id -> (label, cosine) of the best of ``labels`` ('@name' lists are expanded,
        built-in or registered in the store)."""
        # '@name' entries expand only here, so the expanded list is checked here.
        candidates = check_labels(resolve_prompts(labels, self.cache.store.get_prompt_list))
        scene = self.cache.get(scene_id)
        if not scene.objects:
            return {}
        embeddings = self._embed(scene, [prompt_text(label) for label in candidates])
        best, scores = best_labels(scene.features, embeddings)
        # An object that got no view has a zero feature row: it has no label, not the first one.
        has_feature = np.any(scene.features != 0, axis=1)
        return {
            obj.id: (candidates[int(b)] if ok else "", float(s))
            for obj, b, s, ok in zip(scene.objects, best, scores, has_feature, strict=True)
        }

    def _embed(self, scene: LoadedScene, texts: list[str]) -> np.ndarray:
        embeddings = np.asarray(self.encoder.encode_texts(texts), dtype=np.float32)
        dim = scene.features.shape[1]
        if embeddings.shape[1] != dim:
            raise Conflict(
                f"scene {scene.record.id!r} has {dim}-d features but the encoder gives "
                f"{embeddings.shape[1]}-d embeddings; re-ingest it with the current model"
            )
        return embeddings
