"""/v1/scenes/{id}/export: the scene graph as graph.json, .npz or a rerun recording (.rrd)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Response

from ...common import artifacts
from ...common.errors import NotFound
from ..deps import CallerDep, Context
from ..exports import MEDIA_TYPES, SUFFIXES, ExportFormat, export_json, export_npz, export_rrd
from ..graph import load_graph

router = APIRouter(prefix="/v1/scenes", tags=["exports"])


@router.get(
    "/{scene_id}/export",
    response_class=Response,
    responses={200: {"content": {"application/json": {}, "application/octet-stream": {}}}},
)
def export_scene(
    scene_id: str,
    ctx: Context,
    caller: CallerDep,
    format: Annotated[ExportFormat, Query(description="json (graph.json), npz or rrd (rerun)")] = "json",
    features: Annotated[bool, Query(description="json only: add the features as base64 float16")] = False,
) -> Response:
    """Nodes, edges, parameters and model of a ready scene in one file (docs/exports.md)."""
    graph = load_graph(ctx.searcher.cache, scene_id, caller.tenant)
    if format == "json":
        data = export_json(graph, with_features=features)
    elif format == "npz":
        data = export_npz(graph)
    else:
        ply = ctx.store.get_artifact(scene_id, artifacts.POINTCLOUD)
        if ply is None:
            raise NotFound(f"scene {scene_id!r} has no point cloud")
        data = export_rrd(graph, ply)
    headers = {"Content-Disposition": f'attachment; filename="{scene_id}.{SUFFIXES[format]}"'}
    return Response(data, media_type=MEDIA_TYPES[format], headers=headers)
