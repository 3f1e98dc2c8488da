"""Text, relational and image search, and labelling, over a ready scene's objects."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from ...common.errors import InvalidInput
from ...common.limits import check_top_k
from ..deps import Context
from ..http_errors import describe_validation_errors
from ..metrics import SEARCH_SECONDS
from ..models import (
    DEFAULT_TOP_K,
    LabelAssignment,
    LabelRequest,
    QueryRequest,
    QueryResponse,
    RelatedObject,
    ScoredObject,
)
from ..queries import RelatedHit, image_search, related_search

router = APIRouter(prefix="/v1/scenes", tags=["search"])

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
            "application/json": {"schema": _inline_refs(QueryRequest.model_json_schema())},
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


@router.post("/{scene_id}/query", response_model=QueryResponse, openapi_extra=_QUERY_BODY)
async def query_scene(scene_id: str, request: Request, ctx: Context) -> QueryResponse:
    """The top_k objects by cosine of their feature and the query's embedding, best first.

    JSON ``{text, top_k, relation?}``: a text query; with ``relation: {type, text}`` only objects in
    that relation to a good match of ``relation.text`` (each result names its ``anchor``).
    Multipart with an ``image`` file (and ``top_k``): an image query.
    """
    if request.headers.get("content-type", "").startswith("multipart/form-data"):
        image, top_k = await _image_form(request)
        with SEARCH_SECONDS.labels("rest").time():
            hits = await run_in_threadpool(image_search, ctx.searcher, scene_id, image, top_k)
        return QueryResponse(results=[_scored(hit) for hit in hits])
    body = _query_body(await request.body())
    with SEARCH_SECONDS.labels("rest").time():
        if body.relation is None:
            plain = await run_in_threadpool(ctx.searcher.search, scene_id, body.text, body.top_k)
            return QueryResponse(
                results=[ScoredObject(**hit.object.model_dump(), score=hit.score) for hit in plain]
            )
        related = await run_in_threadpool(
            related_search,
            ctx.searcher,
            scene_id,
            body.text,
            body.relation.type,
            body.relation.text,
            body.top_k,
        )
    return QueryResponse(results=[_related(hit, body.relation.type) for hit in related])


def _query_body(raw: bytes) -> QueryRequest:
    try:
        return QueryRequest.model_validate_json(raw or b"null")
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


def _scored(hit: RelatedHit) -> ScoredObject:
    return ScoredObject(**hit.object.model_dump(), score=hit.score)


def _related(hit: RelatedHit, relation: str) -> RelatedObject:
    assert hit.anchor is not None and hit.anchor_score is not None
    anchor = ScoredObject(**hit.anchor.model_dump(), score=hit.anchor_score)
    return RelatedObject(**hit.object.model_dump(), score=hit.score, relation=relation, anchor=anchor)


@router.post("/{scene_id}/label", response_model=dict[str, LabelAssignment])
def label_scene(scene_id: str, body: LabelRequest, ctx: Context) -> dict[str, LabelAssignment]:
    """Each object's best label among ``labels`` (argmax cosine), keyed by object id."""
    assignments = ctx.searcher.label(scene_id, body.labels)
    return {
        str(oid): LabelAssignment(label=label, score=score) for oid, (label, score) in assignments.items()
    }
