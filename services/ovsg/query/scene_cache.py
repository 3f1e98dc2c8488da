"""Decoded objects and feature matrices of ready scenes, kept in memory between queries."""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ..common import artifacts
from ..common.errors import Conflict, NotFound, OvsgError
from ..common.schemas import ObjectNode, SceneRecord, SceneStatus
from ..common.store import Store


@dataclass(frozen=True)
class LoadedScene:
    record: SceneRecord
    objects: list[ObjectNode]
    features: np.ndarray  # float32 (len(objects), dim); row i belongs to objects[i]


def require_ready(store: Store, scene_id: str) -> SceneRecord:
    """The scene's record; NotFound if unknown, Conflict naming the status unless it is ready."""
    record = store.require_scene(scene_id)
    if record.status is not SceneStatus.ready:
        raise Conflict(f"scene {scene_id!r} is {record.status.value}, not ready")
    return record


class SceneCache:
    """An LRU of :class:`LoadedScene` keyed by ``(scene_id, record.updated_at)``.

    Every lookup reads the (small) status record, so a deleted or re-written scene is never
    answered from memory; only the objects and the feature matrix are kept. Hand-written over an
    OrderedDict because functools.lru_cache cannot drop one scene's entry on delete.
    """

    def __init__(self, store: Store, max_scenes: int = 16):
        self.store = store
        self.max_scenes = max_scenes
        self._entries: OrderedDict[tuple[str, float], LoadedScene] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, scene_id: str) -> LoadedScene:
        record = require_ready(self.store, scene_id)
        key = (scene_id, record.updated_at)
        with self._lock:
            if key in self._entries:
                self._entries.move_to_end(key)
                return self._entries[key]
        loaded = self._load(record)
        with self._lock:
            self._drop_locked(scene_id)  # an older version of the same scene
            self._entries[key] = loaded
            while len(self._entries) > self.max_scenes:
                self._entries.popitem(last=False)
        return loaded

    def invalidate(self, scene_id: str) -> None:
        with self._lock:
            self._drop_locked(scene_id)

    def __len__(self) -> int:
        return len(self._entries)

    def _drop_locked(self, scene_id: str) -> None:
        for key in [k for k in self._entries if k[0] == scene_id]:
            del self._entries[key]

    def _load(self, record: SceneRecord) -> LoadedScene:
        objects_raw = self._artifact(record.id, artifacts.OBJECTS)
        features_raw = self._artifact(record.id, artifacts.FEATURES)
        objects = artifacts.decode_objects(objects_raw)
        features = artifacts.decode_matrix(features_raw).astype(np.float32, copy=False)
        if features.ndim != 2 or features.shape[0] != len(objects):
            raise OvsgError(
                f"scene {record.id!r}: feature matrix {features.shape} does not match {len(objects)} objects"
            )
        return LoadedScene(record, objects, features)

    def _artifact(self, scene_id: str, name: str) -> bytes:
        data = self.store.get_artifact(scene_id, name)
        if data is not None:
            return data
        if self.store.get_scene(scene_id) is None:  # deleted while we were reading it
            raise NotFound(f"scene {scene_id!r} does not exist")
        raise OvsgError(f"scene {scene_id!r} is ready but its artifact {name} is missing")
