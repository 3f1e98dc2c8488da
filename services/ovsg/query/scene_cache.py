"""Decoded objects and feature matrices of ready scenes, kept in memory between queries."""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from ..common import artifacts
from ..common.errors import Conflict, NotFound, OvsgError
from ..common.schemas import ObjectNode, SceneRecord, SceneStatus
from ..common.store import Store
from .metrics import SCENE_CACHE, SCENE_CHANGES
from .scope import check_visible

_HITS, _CHECKED, _LOADED = (SCENE_CACHE.labels(result) for result in ("hit", "checked", "loaded"))


@dataclass(frozen=True)
class LoadedScene:
    record: SceneRecord
    objects: list[ObjectNode]
    features: np.ndarray  # float32 (len(objects), dim); row i belongs to objects[i]
    # objects[i] as a JSON object without its closing brace, so a response can append fields
    # ("score") without validating and serialising the model again per query.
    object_json: list[str] = field(repr=False, default_factory=list)


# A live scene answers over the map built so far (docs/live.md).
ANSWERING = (SceneStatus.ready, SceneStatus.live)


def require_ready(store: Store, scene_id: str, tenant: str | None) -> SceneRecord:
    """The scene's record; NotFound if unknown or not ``tenant``'s (None: any tenant's), Conflict
    naming the status unless it is ready (or live)."""
    record = check_visible(store.get_scene(scene_id), scene_id, tenant)
    if record.status not in ANSWERING:
        raise Conflict(f"scene {scene_id!r} is {record.status.value}, not ready")
    return record


class SceneCache:
    """An LRU of :class:`LoadedScene` per scene id, kept true by the store's change feed.

    While the feed is live a cached scene is answered from memory with no store round trip (the
    issue 14 measurement: reading the status record per query cost ~10 % of a query's time); any
    write or delete of the scene, by any process, drops its entry. While the feed is not live
    (starting, or Redis reconnecting) every lookup reads the status record and compares its
    ``updated_at``, as before. Scenes that are not ready are never cached. Hand-written over an
    OrderedDict because functools.lru_cache cannot drop one scene's entry.
    """

    def __init__(self, store: Store, max_scenes: int = 16):
        self.store = store
        self.max_scenes = max_scenes
        self._entries: OrderedDict[str, LoadedScene] = OrderedDict()
        self._lock = threading.Lock()
        self._generation = 0  # bumped by every change: a load that raced one is not kept
        self._feed = store.changes()
        self._feed.add_listener(self._on_change)

    def peek(self, scene_id: str, tenant: str | None) -> LoadedScene | None:
        """The scene if memory answers for it (the feed is live and it is cached) and it is
        ``tenant``'s (None: any tenant's), else None."""
        if not self._feed.live:
            return None
        with self._lock:
            entry = self._entries.get(scene_id)
            if entry is None or (tenant is not None and entry.record.tenant != tenant):
                return None
            self._entries.move_to_end(scene_id)
            _HITS.inc()
            return entry

    def get(self, scene_id: str, tenant: str | None) -> LoadedScene:
        """The ready scene; NotFound if unknown or not ``tenant``'s (None: any tenant's)."""
        entry = self.peek(scene_id, tenant)
        if entry is not None:
            return entry
        record = require_ready(self.store, scene_id, tenant)
        with self._lock:
            entry = self._entries.get(scene_id)
            if entry is not None and entry.record.updated_at == record.updated_at:
                self._entries.move_to_end(scene_id)
                _CHECKED.inc()
                return entry
            generation = self._generation
        loaded = self._load(record)
        _LOADED.inc()
        with self._lock:
            if generation == self._generation:
                self._entries[scene_id] = loaded
                self._entries.move_to_end(scene_id)
                while len(self._entries) > self.max_scenes:
                    self._entries.popitem(last=False)
        return loaded

    def invalidate(self, scene_id: str | None) -> None:
        """Forget ``scene_id`` (None: every scene)."""
        with self._lock:
            self._generation += 1
            if scene_id is None:
                self._entries.clear()
            else:
                self._entries.pop(scene_id, None)

    def __len__(self) -> int:
        return len(self._entries)

    def _on_change(self, scene_id: str | None) -> None:
        self.invalidate(scene_id)
        SCENE_CHANGES.inc()  # after: a caller that saw the count go up sees the entry gone

    def _load(self, record: SceneRecord) -> LoadedScene:
        objects_raw = self._artifact(record.id, artifacts.OBJECTS)
        features_raw = self._artifact(record.id, artifacts.FEATURES)
        objects = artifacts.decode_objects(objects_raw)
        features = artifacts.decode_matrix(features_raw).astype(np.float32, copy=False)
        if features.ndim != 2 or features.shape[0] != len(objects):
            raise OvsgError(
                f"scene {record.id!r}: feature matrix {features.shape} does not match {len(objects)} objects"
            )
        object_json = [json.dumps(obj.model_dump())[:-1] for obj in objects]
        return LoadedScene(record, objects, features, object_json)

    def _artifact(self, scene_id: str, name: str) -> bytes:
        data = self.store.get_artifact(scene_id, name)
        if data is not None:
            return data
        record = self.store.get_scene(scene_id)
        if record is None:  # deleted while we were reading it
            raise NotFound(f"scene {scene_id!r} does not exist")
        if record.status is not SceneStatus.ready:  # live before its first map, or it just ended
            raise Conflict(f"scene {scene_id!r} is {record.status.value} and has no map yet")
        raise OvsgError(f"scene {scene_id!r} is ready but its artifact {name} is missing")
