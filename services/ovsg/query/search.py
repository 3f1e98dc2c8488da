"""Text search and labelling over object features, in one scene or across scenes: the one ranking
REST and gRPC share."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Sequence, Set
from dataclasses import dataclass

import numpy as np

from ..common import keys
from ..common.errors import Conflict, NotFound, Unavailable
from ..common.interfaces import EncoderAPI
from ..common.limits import DEFAULT_TOP_K, check_labels
from ..common.prompts import prompt_text, resolve_prompts
from ..common.schemas import ObjectNode
from ..common.store import Store
from .scene_cache import LoadedScene, SceneCache, require_ready
from .scene_index import SceneIndex
from .scope import Caller, caller_scenes
from .vector_index import IndexHit


def rank(features: np.ndarray, query: np.ndarray, top_k: int) -> list[tuple[int, float]]:
    """(row, cosine) of the ``top_k`` best rows, best first; ties keep row order.

    Rows and query are L2-normalised (a zero row or query scores 0 everywhere), so the dot
    product is the cosine.
    """
    scores = features @ query
    order = np.argsort(-scores, kind="stable")[:top_k]
    return list(zip(order.tolist(), scores[order].tolist(), strict=True))


def best_labels(features: np.ndarray, label_embeddings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row: the index of the label with the highest cosine, and that cosine."""
    cosines = features @ label_embeddings.T
    best = np.argmax(cosines, axis=1)
    return best, cosines[np.arange(len(best)), best]


@dataclass(frozen=True)
class Hit:
    object: ObjectNode
    score: float
    scene: LoadedScene  # the scene the object belongs to
    row: int  # its row in scene.features / scene.objects

    @property
    def scene_id(self) -> str:
        return self.scene.record.id


# A cross-scene hit whose scene changed between the index's sync and reading its objects makes
# the query sync and run again; this many times in a row means the scenes change faster than
# they can be read.
_CROSS_SCENE_ATTEMPTS = 3


class _TextEmbeddings:
    """An LRU of query texts' embeddings (a text always embeds the same for one model)."""

    def __init__(self, encoder: EncoderAPI, max_entries: int):
        self._encoder = encoder
        self._max_entries = max_entries
        self._entries: OrderedDict[str, np.ndarray] = OrderedDict()
        self._lock = threading.Lock()

    def peek(self, text: str) -> np.ndarray | None:
        with self._lock:
            embedding = self._entries.get(text)
            if embedding is not None:
                self._entries.move_to_end(text)
            return embedding

    def embed(self, text: str) -> np.ndarray:
        embedding = self.peek(text)
        if embedding is None:
            embedding = np.asarray(self._encoder.encode_texts([text]), dtype=np.float32)[0]
            embedding.flags.writeable = False  # shared by every query for this text
            with self._lock:
                self._entries[text] = embedding
                while len(self._entries) > self._max_entries:
                    self._entries.popitem(last=False)
        return embedding


class Searcher:
    """Scene features from the cache (one scene) or the cross-scene index, text embeddings from
    the encoder through an in-process LRU (a text always embeds the same for one model, and a
    query process otherwise pays an encoder round trip per query)."""

    def __init__(
        self, cache: SceneCache, encoder: EncoderAPI, index: SceneIndex, text_cache_size: int = 4096
    ):
        self.cache = cache
        self.encoder = encoder
        self.index = index
        self._texts = _TextEmbeddings(encoder, text_cache_size)

    def forget(self, scene_id: str) -> None:
        """The scene was deleted by this process."""
        self.cache.invalidate(scene_id)
        self.index.mark_stale()

    def search(self, scene_id: str, text: str, top_k: int, *, caller: Caller) -> list[Hit]:
        """``text`` and ``top_k`` were checked at the edge (common.limits)."""
        return self._rank(self.cache.get(scene_id, caller.tenant), self._texts.embed(text), top_k)

    def search_in_memory(self, scene_id: str, text: str, top_k: int, *, caller: Caller) -> list[Hit] | None:
        """:meth:`search` if the scene and the text's embedding are in memory (no I/O, so an event
        loop may call it), else None."""
        scene, embedding = self.cache.peek(scene_id, caller.tenant), self._texts.peek(text)
        if scene is None or embedding is None:
            return None
        return self._rank(scene, embedding, top_k)

    def _rank(self, scene: LoadedScene, embedding: np.ndarray, top_k: int) -> list[Hit]:
        if not scene.objects:
            return []
        query = self._check_dim(embedding, scene.features.shape[1], f"scene {scene.record.id!r} has")
        return [
            Hit(scene.objects[row], score, scene, row) for row, score in rank(scene.features, query, top_k)
        ]

    def search_scenes(
        self,
        text: str,
        top_k: int = DEFAULT_TOP_K,
        *,
        caller: Caller,
        scenes: Sequence[str] | None = None,
        min_score: float | None = None,
    ) -> list[Hit]:
        """The ``top_k`` best objects across the caller's ready scenes (only ``scenes`` when
        given: each must exist and be ready), best first; ``min_score`` drops weaker hits."""
        for _ in range(_CROSS_SCENE_ATTEMPTS):
            index = self.index.current()
            chosen = self._choose_scenes(caller, scenes, index.versions() if index else {})
            if index is None or (chosen is not None and not chosen):
                return []
            query = self._check_dim(self._texts.embed(text), index.dim, "the indexed scenes have")
            found = [
                f
                for f in index.search(query, top_k, scenes=chosen)
                if min_score is None or f.score >= min_score
            ]
            hits = self._read_hits(found)
            if hits is not None:
                return hits
            self.index.mark_stale()
        raise Unavailable("scenes changed while they were searched; try again")

    def _read_hits(self, found: list[IndexHit]) -> list[Hit] | None:
        """The hits with their objects; None when a hit's scene changed since the index read it."""
        hits = []
        for f in found:
            try:
                scene = self.cache.get(f.scene_id, None)  # the index filtered by tenant
            except (NotFound, Conflict):  # deleted or re-ingesting since
                return None
            if scene.record.updated_at != f.version:
                return None
            hits.append(Hit(scene.objects[f.row], f.score, scene, f.row))
        return hits

    def _choose_scenes(
        self, caller: Caller, requested: Sequence[str] | None, indexed: dict[str, float]
    ) -> Set[str] | None:
        """The scene filter of a cross-scene query (None: no filter, every indexed scene)."""
        allowed = caller_scenes(caller, self.index)
        if requested is None:
            return allowed
        chosen = frozenset(keys.check_scene_id(s) for s in requested)
        for scene_id in sorted(chosen):
            if allowed is not None and scene_id not in allowed:
                raise NotFound(f"scene {scene_id!r} does not exist")
            if scene_id not in indexed:
                require_ready(self.cache.store, scene_id, caller.tenant)  # NotFound / Conflict
                raise Conflict(f"scene {scene_id!r} has features of another dimension; re-ingest it")
        return chosen

    def label(self, scene_id: str, labels: Sequence[str], *, caller: Caller) -> dict[int, tuple[str, float]]:
        """object id -> (label, cosine) of the best of ``labels`` ('@name' lists are expanded,
        built-in or the caller's tenant's registered ones)."""
        # '@name' entries expand only here, so the expanded list is checked here.
        lookup = self.cache.store.prompt_lookup(caller.tenant)
        candidates = check_labels(resolve_prompts(labels, lookup))
        scene = self.cache.get(scene_id, caller.tenant)
        if not scene.objects:
            return {}
        embeddings = np.asarray(
            self.encoder.encode_texts([prompt_text(label) for label in candidates]), dtype=np.float32
        )
        self._check_dim(embeddings[0], scene.features.shape[1], f"scene {scene_id!r} has")
        best, scores = best_labels(scene.features, embeddings)
        # An object that got no view has a zero feature row: it has no label, not the first one.
        has_feature = np.any(scene.features != 0, axis=1)
        return {
            obj.id: (candidates[int(b)] if ok else "", float(s))
            for obj, b, s, ok in zip(scene.objects, best, scores, has_feature, strict=True)
        }

    @staticmethod
    def _check_dim(embedding: np.ndarray, dim: int, whose: str) -> np.ndarray:
        if embedding.shape[0] != dim:
            raise Conflict(
                f"{whose} {dim}-d features but the encoder gives {embedding.shape[0]}-d embeddings; "
                "re-ingest with the current model"
            )
        return embedding


def build_searcher(
    store: Store, encoder: EncoderAPI, *, scene_cache_size: int = 16, text_cache_size: int = 4096
) -> Searcher:
    """A searcher with its own scene cache and cross-scene index over ``store``."""
    # First: it hears of a change before the cache counts it (metrics).
    index = SceneIndex(store, dim=lambda: encoder.info().dim)
    return Searcher(SceneCache(store, max_scenes=scene_cache_size), encoder, index, text_cache_size)
