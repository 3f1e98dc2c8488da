"""Text, relational and image search, and labelling: over one ready scene, and text search across
the caller's scenes.

The search routes answer JSON they assemble from each object's pre-serialised fields (LoadedScene.
object_json): building and validating a pydantic model per hit cost more than the search itself.
The response models stay declared for the OpenAPI schema.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

from fastapi import APIRouter, Request, Response
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from ...common.errors import InvalidInput
from ...common.limits import check_top_k
from ..deps import CallerDep, Context, caller_of, context_of
from ..http_errors import describe_validation_errors
from ..metrics import SEARCH_SECONDS
from ..models import (
    DEFAULT_TOP_K,
    LabelAssignment,
    LabelRequest,
    QueryAllRequest,
    QueryAllResponse,
    QueryResponse,
    RelatedObject,
    SceneQueryRequest,
    ScoredObject,
)
from ..queries import RelatedHit, image_search, related_search
from ..search import Hit

router = APIRouter(prefix="/v1", tags=["search"])
_REST_SEARCH = SEARCH_SECONDS.labels("rest")

IMAGE_FIELD = "image"
MAX_IMAGE_BYTES = 16 * 2**20


def _inline_refs(schema: dict[str, Any]) -> dict[str, Any]:
    """A model's JSON schema with its $defs inlined, to embed in the OpenAPI request body."""
    defs = schema.pop("$defs", {})

    def resolve(node: Any) -> Any:
        if isinstance(node, dict):
            if "$ref" in node:
                return resolve(defs[node["$ref"].rsplit("/", 1)[-1]])
            return {k: resolve(v) for k, v in node.items()}
        if isinstance(node, list):
            return [resolve(v) for v in node]
        return node

    return resolve(schema)


# The body is JSON or multipart (an image), so it is parsed here and declared for OpenAPI by hand.
_QUERY_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": _inline_refs(SceneQueryRequest.model_json_schema())},
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": [IMAGE_FIELD],
                    "properties": {
                        IMAGE_FIELD: {"type": "string", "format": "binary", "description": "JPEG, PNG, ..."},
                        "top_k": {"type": "integer", "default": DEFAULT_TOP_K},
                    },
                }
            },
        },
    }
}


def results_response(hits: Sequence[Hit], with_scene: bool) -> Response:
    parts = []
    for hit in hits:
        # scene ids are [a-z0-9_-] (keys.check_scene_id): nothing to escape.
        scene = f',"scene_id":"{hit.scene_id}"' if with_scene else ""
        parts.append(f'{hit.scene.object_json[hit.row]}{scene},"score":{hit.score!r}}}')
    return Response('{"results":[' + ",".join(parts) + "]}", media_type="application/json")


# The key is read by caller_of, not a dependency: declared here so the scheme shows on this path too.
_QUERY_OPENAPI = {**_QUERY_BODY, "security": [{"APIKeyHeader": []}]}


@router.post("/scenes/{scene_id}/query", response_model=QueryResponse, openapi_extra=_QUERY_OPENAPI)
async def query_scene(scene_id: str, request: Request) -> Response:
    """The top_k objects by cosine of their feature and the query's embedding, best first.

    JSON ``{text, top_k, relation?}``: a text query; with ``relation: {type, text}`` only objects in
    that relation to a good match of ``relation.text`` (each result names its ``anchor``).
    Multipart with an ``image`` file (and ``top_k``): an image query.
    """
    ctx = context_of(request)  # not a dependency: solving one cost ~15 % of a query
    caller = caller_of(request)
    if request.headers.get("content-type", "").startswith("multipart/form-data"):
        image, top_k = await _image_form(request)
        with _REST_SEARCH.time():
            image_hits = await run_in_threadpool(image_search, ctx.searcher, scene_id, image, top_k, caller)
        return results_response(image_hits, with_scene=False)
    # Parsed here, not by FastAPI, because the same path takes multipart; pydantic's JSON
    # validation is what FastAPI would run.
    body = _query_body(await request.body())
    if body.relation is not None:
        relation = body.relation
        with _REST_SEARCH.time():
            related = await run_in_threadpool(
                related_search,
                ctx.searcher,
                scene_id,
                body.text,
                relation.type,
                relation.text,
                body.top_k,
                caller,
            )
        answer = QueryResponse(results=[_related(hit, relation.type) for hit in related])
        return Response(answer.model_dump_json(), media_type="application/json")
    # On the event loop when memory answers (~0.1 ms of numpy); in the threadpool only when the
    # store or the encoder must be asked. Measured with bench/query_load.py in one run each (2
    # busy cores): a plain `def` handler (a threadpool hop per query) gave 0.33x the minimal app's
    # req/s for `ovsg query` and 0.39x for `ovsg serve`, this one 1.04x and 0.64x.
    with _REST_SEARCH.time():
        hits = ctx.searcher.search_in_memory(scene_id, body.text, body.top_k, caller=caller)
        if hits is None:
            hits = await run_in_threadpool(
                functools.partial(ctx.searcher.search, caller=caller), scene_id, body.text, body.top_k
            )
    return results_response(hits, with_scene=False)


def _query_body(raw: bytes) -> SceneQueryRequest:
    try:
        return SceneQueryRequest.model_validate_json(raw or b"null")
    except ValidationError as e:
        raise InvalidInput(describe_validation_errors(e.errors(), prefix="body")) from e


async def _image_form(request: Request) -> tuple[bytes, int]:
    form = await request.form(max_files=1, max_fields=2, max_part_size=MAX_IMAGE_BYTES)
    try:
        upload = form.get(IMAGE_FIELD)
        if upload is None or isinstance(upload, str):
            raise InvalidInput(f"multipart query needs a file field {IMAGE_FIELD!r}")
        unknown = set(form.keys()) - {IMAGE_FIELD, "top_k"}
        if unknown:
            raise InvalidInput(f"unknown form fields: {', '.join(sorted(unknown))}")
        top_k_field = form.get("top_k")
        try:
            top_k = int(top_k_field) if isinstance(top_k_field, str) else DEFAULT_TOP_K
        except ValueError as e:
            raise InvalidInput(f"top_k must be an integer, got {top_k_field!r}") from e
        check_top_k(top_k)
        image = await upload.read(MAX_IMAGE_BYTES + 1)
        if len(image) > MAX_IMAGE_BYTES:
            raise InvalidInput(f"image is larger than {MAX_IMAGE_BYTES >> 20} MiB")
        return image, top_k
    finally:
        await form.close()


def _related(hit: RelatedHit, relation: str) -> RelatedObject:
    anchor = ScoredObject(**hit.anchor.model_dump(), score=hit.anchor_score)
    return RelatedObject(**hit.object.model_dump(), score=hit.score, relation=relation, anchor=anchor)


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
def label_scene(
    scene_id: str, body: LabelRequest, ctx: Context, caller: CallerDep
) -> dict[str, LabelAssignment]:
    """Each object's best label among ``labels`` (argmax cosine), keyed by object id."""
    assignments = ctx.searcher.label(scene_id, body.labels, caller=caller)
    return {
        str(oid): LabelAssignment(label=label, score=score) for oid, (label, score) in assignments.items()
    }
