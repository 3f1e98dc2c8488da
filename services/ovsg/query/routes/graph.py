"""/v1/scenes/{id}/graph: object nodes and the relations between them."""

from __future__ import annotations

from fastapi import APIRouter

from ..deps import CallerDep, Context
from ..graph import load_graph
from ..models import GraphResponse

router = APIRouter(prefix="/v1/scenes", tags=["graph"])


@router.get("/{scene_id}/graph", response_model=GraphResponse)
def get_graph(scene_id: str, ctx: Context, caller: CallerDep) -> GraphResponse:
    """Nodes (the object rows) and edges ``{source, target, relation, distance}`` of a ready scene."""
    graph = load_graph(ctx.searcher.cache, scene_id, caller.tenant)
    return GraphResponse(
        nodes=graph.nodes,
        edges=graph.edges.edges,
        up=graph.edges.up,
        up_source=graph.edges.up_source,
        camera=graph.edges.camera,
    )
