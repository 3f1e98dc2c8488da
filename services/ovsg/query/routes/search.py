"""Text search and labelling: over one ready scene, and across the caller's scenes.

The search routes answer JSON they assemble from each object's pre-serialised fields (LoadedScene.
object_json): building and validating a pydantic model per hit cost more than the search itself.
The response models stay declared for the OpenAPI schema.
"""

from __future__ import annotations

from collections.abc import Sequence

from fastapi import APIRouter, Request, Response
from starlette.concurrency import run_in_threadpool

from ..deps import CallerDep, Context, context_of
from ..metrics import SEARCH_SECONDS
from ..models import (
    LabelAssignment,
    LabelRequest,
    QueryAllRequest,
    QueryAllResponse,
    QueryRequest,
    QueryResponse,
)
from ..search import Hit

router = APIRouter(prefix="/v1", tags=["search"])
_REST_SEARCH = SEARCH_SECONDS.labels("rest")


def results_response(hits: Sequence[Hit], with_scene: bool) -> Response:
    parts = []
    for hit in hits:
        # scene ids are [a-z0-9_-] (keys.check_scene_id): nothing to escape.
        scene = f',"scene_id":"{hit.scene_id}"' if with_scene else ""
        parts.append(f'{hit.scene.object_json[hit.row]}{scene},"score":{hit.score!r}}}')
    return Response('{"results":[' + ",".join(parts) + "]}", media_type="application/json")


@router.post("/scenes/{scene_id}/query", response_model=QueryResponse)
async def query_scene(scene_id: str, body: QueryRequest, request: Request) -> Response:
    """The top_k objects by cosine of their feature and the text's embedding, best first."""
    ctx = context_of(request)  # not a dependency: solving one cost ~15 % of a query
    # On the event loop when memory answers (~0.1 ms of numpy); in the threadpool only when the
    # store or the encoder must be asked. Measured with bench/query_load.py in one run each (2
    # busy cores): a plain `def` handler (a threadpool hop per query) gave 0.33x the minimal app's
    # req/s for `ovsg query` and 0.39x for `ovsg serve`, this one 1.04x and 0.64x.
    with _REST_SEARCH.time():
        hits = ctx.searcher.search_in_memory(scene_id, body.text, body.top_k)
        if hits is None:
            hits = await run_in_threadpool(ctx.searcher.search, scene_id, body.text, body.top_k)
    return results_response(hits, with_scene=False)


@router.post("/query", response_model=QueryAllResponse)
def query_scenes(body: QueryAllRequest, ctx: Context, caller: CallerDep) -> Response:
    """The top_k objects across the caller's ready scenes (or the listed ``scenes``), best first,
    each with its ``scene_id``."""
    with _REST_SEARCH.time():
        hits = ctx.searcher.search_scenes(
            body.text,
            body.top_k,
            caller=caller,
            scenes=body.scenes,
            min_score=body.filters.min_score if body.filters else None,
        )
    return results_response(hits, with_scene=True)


@router.post("/scenes/{scene_id}/label", response_model=dict[str, LabelAssignment])
def label_scene(scene_id: str, body: LabelRequest, ctx: Context) -> dict[str, LabelAssignment]:
    """Each object's best label among ``labels`` (argmax cosine), keyed by object id."""
    assignments = ctx.searcher.label(scene_id, body.labels)
    return {
        str(oid): LabelAssignment(label=label, score=score) for oid, (label, score) in assignments.items()
    }
