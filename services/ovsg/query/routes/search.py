"""Text search and labelling over a ready scene's objects."""

from __future__ import annotations

from fastapi import APIRouter

from ..deps import Context
from ..metrics import SEARCH_SECONDS
from ..models import LabelAssignment, LabelRequest, QueryRequest, QueryResponse, ScoredObject

router = APIRouter(prefix="/v1/scenes", tags=["search"])


@router.post("/{scene_id}/query", response_model=QueryResponse)
def query_scene(scene_id: str, body: QueryRequest, ctx: Context) -> QueryResponse:
    """The top_k objects by cosine of their feature and the text's embedding, best first."""
    with SEARCH_SECONDS.labels("rest").time():
        hits = ctx.searcher.search(scene_id, body.text, body.top_k)
    return QueryResponse(results=[ScoredObject(**hit.object.model_dump(), score=hit.score) for hit in hits])


@router.post("/{scene_id}/label", response_model=dict[str, LabelAssignment])
def label_scene(scene_id: str, body: LabelRequest, ctx: Context) -> dict[str, LabelAssignment]:
    """Each object's best label among ``labels`` (argmax cosine), keyed by object id."""
    assignments = ctx.searcher.label(scene_id, body.labels)
    return {
        str(oid): LabelAssignment(label=label, score=score) for oid, (label, score) in assignments.items()
    }
