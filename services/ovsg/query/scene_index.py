"""The cross-scene index of a query process: every ready scene's features in one
:class:`~ovsg.query.vector_index.VectorIndex`, rebuilt from the store and kept in step with it.

The index is derived state, like the scene cache: the store (the ``features.npy`` artifact each
scene's finalize writes) stays the one truth. It is built on the first cross-scene query and then
brought up to date before every query after the store's change feed announced a change: scenes
no longer ready (deleted, failed, being re-ingested) are removed, new or re-written ones (their
record's ``updated_at`` moved) are read and indexed. While the feed is not live every query
re-checks the scene list. Each scene is indexed at its record's ``updated_at``; a hit whose scene
has moved on since is caught when its objects are read (``Searcher.search_scenes``).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from ..common import artifacts
from ..common.schemas import SceneStatus
from ..common.store import Store
from .vector_index import VectorIndex

log = logging.getLogger(__name__)


class SceneIndex:
    """``dim``: the dimension of the encoder's embeddings. Only scenes built with a model of that
    dimension are indexed; others (a store that outlived a model change) are skipped with a warning
    and stay searchable one at a time once re-ingested."""

    def __init__(self, store: Store, dim: Callable[[], int]):
        self.store = store
        self._dim = dim
        self._index: VectorIndex | None = None
        # tenant -> its ready scenes (a scene's tenant never changes), rebuilt at every sync
        self._by_tenant: dict[str, frozenset[str]] = {}
        self._lock = threading.Lock()  # one sync at a time
        self._stale = True
        self._feed = store.changes()
        self._feed.add_listener(self._on_change)

    def _on_change(self, scene_id: str | None) -> None:
        self._stale = True

    def mark_stale(self) -> None:
        self._stale = True

    def warm_in_background(self) -> None:
        """Build the index now, off the request path (at 1 M objects a build takes minutes)."""

        def build() -> None:
            try:
                self.current()
            except Exception:  # the first query will try again and answer the error
                log.warning("building the cross-scene index failed", exc_info=True)

        threading.Thread(target=build, name="ovsg-scene-index", daemon=True).start()

    def scenes_of(self, tenant: str) -> frozenset[str] | None:
        """The ready scenes of ``tenant`` as of the last sync; None when they are all the ready
        scenes (one tenant: no filter to apply)."""
        by_tenant = self._by_tenant
        if set(by_tenant) <= {tenant}:
            return None
        return by_tenant.get(tenant, frozenset())

    def current(self) -> VectorIndex | None:
        """The index with every ready scene of the store in it (None while no scene has features)."""
        if self._stale or not self._feed.live:
            with self._lock:
                if self._stale or not self._feed.live:
                    self._stale = False  # a change from here on marks it again
                    self._sync()
        return self._index

    def _sync(self) -> None:
        records = [r for r in self.store.list_scenes() if r.status is SceneStatus.ready]
        ready = {r.id: r.updated_at for r in records}
        by_tenant: dict[str, set[str]] = {}
        for r in records:
            by_tenant.setdefault(r.tenant, set()).add(r.id)
        self._by_tenant = {tenant: frozenset(ids) for tenant, ids in by_tenant.items()}
        indexed = self._index.versions() if self._index is not None else {}
        for scene_id, version in indexed.items():
            if ready.get(scene_id) != version:
                self._index.remove_scene(scene_id)  # type: ignore[union-attr]
        batch = []
        for scene_id, version in ready.items():
            if indexed.get(scene_id) == version:
                continue
            data = self.store.get_artifact(scene_id, artifacts.FEATURES)
            if data is None:  # deleted (or re-ingesting) since the listing: the feed says so too
                continue
            features = artifacts.decode_matrix(data)
            if self._index is None:
                self._index = VectorIndex(self._dim())
            if features.ndim != 2 or features.shape[1] != self._index.dim:
                log.warning(
                    "scene %s: %s features, the index holds %d-d ones; not searchable across scenes",
                    scene_id,
                    features.shape,
                    self._index.dim,
                )
                continue
            batch.append((scene_id, features, version))
        if batch:  # one call: a rebuild from the store trains once, not at every doubling
            self._index.put_scenes(batch)  # type: ignore[union-attr]
