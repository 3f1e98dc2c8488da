"""A ready scene's graph: its object nodes (from the scene cache) and the edges ingestion computed."""

from __future__ import annotations

from dataclasses import dataclass

from ..common import artifacts
from ..common.errors import Conflict
from ..common.schemas import ObjectNode, SceneGraphEdges, SceneStatus
from .scene_cache import LoadedScene, SceneCache


@dataclass(frozen=True)
class SceneGraph:
    scene: LoadedScene
    edges: SceneGraphEdges

    @property
    def nodes(self) -> list[ObjectNode]:
        return self.scene.objects


def load_graph(cache: SceneCache, scene_id: str, tenant: str) -> SceneGraph:
    """The graph of ``tenant``'s ready scene; Conflict for a scene ingested before graphs existed."""
    scene = cache.get(scene_id, tenant)
    data = cache.store.get_artifact(scene_id, artifacts.GRAPH)
    if data is None and scene.record.status is SceneStatus.live:
        raise Conflict(f"scene {scene_id!r} is live: its graph is built when it is finished")
    if data is None:
        raise Conflict(f"scene {scene_id!r} was built without a graph; upload it again to get one")
    return SceneGraph(scene, artifacts.decode_graph(data))
