"""Request and response bodies of the REST API that are not shared schemas."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, field_validator

from ..common.limits import DEFAULT_TOP_K, MAX_LABELS, MAX_SCENES_PER_QUERY, MAX_TEXT_CHARS, MAX_TOP_K
from ..common.schemas import CaptureCamera, GraphEdge, ObjectNode, Relation, SceneStatus


def _non_blank(text: str) -> str:
    if not text.strip():
        raise ValueError("must not be empty")
    return text


class RelationFilter(BaseModel):
    type: Relation = Field(description="on, under, inside, next_to or near.")
    text: str = Field(max_length=MAX_TEXT_CHARS, description="What the anchor object is, e.g. 'table'.")

    _text_not_blank = field_validator("text")(_non_blank)


class QueryRequest(BaseModel):
    text: str = Field(max_length=MAX_TEXT_CHARS, description="What to look for, e.g. 'a place to sit'.")
    top_k: int = Field(DEFAULT_TOP_K, ge=1, le=MAX_TOP_K, description="How many objects to return.")

    _text_not_blank = field_validator("text")(_non_blank)


class SceneQueryRequest(QueryRequest):
    """POST /v1/scenes/{id}/query: relations need one scene's graph, so only this query has them."""

    relation: RelationFilter | None = Field(
        None, description="Only objects in this relation to one of the best matches of relation.text."
    )


class ScoredObject(ObjectNode):
    score: float = Field(description="Cosine similarity of the object's feature and the text embedding.")


class RelatedObject(ScoredObject):
    relation: Relation
    anchor: ScoredObject = Field(description="The object this one stands in the relation to, with its score.")


class QueryResponse(BaseModel):
    results: list[RelatedObject | ScoredObject]


class QueryFilters(BaseModel):
    model_config = ConfigDict(extra="forbid")

    min_score: float | None = Field(None, ge=-1.0, le=1.0, description="Drop objects scoring below this.")


class QueryAllRequest(QueryRequest):
    model_config = ConfigDict(extra="forbid")

    scenes: list[str] | None = Field(
        None,
        min_length=1,
        max_length=MAX_SCENES_PER_QUERY,
        description="Scene ids to rank across (each must exist and be ready); absent: every ready scene.",
    )
    filters: QueryFilters | None = None


class SceneScoredObject(ScoredObject):
    scene_id: str = Field(description="The scene the object belongs to.")


class QueryAllResponse(BaseModel):
    results: list[SceneScoredObject]


class LabelRequest(BaseModel):
    labels: list[str] = Field(
        min_length=1,
        max_length=MAX_LABELS,
        description="Candidate labels; an entry '@name' expands to a named prompt list (e.g. '@paper-eval').",
    )


class LabelAssignment(BaseModel):
    label: str
    score: float


class UploadAccepted(BaseModel):
    id: str
    status: SceneStatus


class PromptListIn(BaseModel):
    name: str = Field(description="Referred to as '@name'; lower-case letters, digits, '_', '-', '.'.")
    labels: list[str] = Field(
        min_length=1,
        max_length=MAX_LABELS,
        description="The labels; an entry '@other' is expanded (once, now) to that list's labels.",
    )


class PromptList(BaseModel):
    name: str
    builtin: bool
    labels: list[str]


class PromptListNames(BaseModel):
    builtin: list[str]
    registered: list[str]


class GraphResponse(BaseModel):
    nodes: list[ObjectNode]
    edges: list[GraphEdge]
    up: list[float] = Field(description="The world's up axis the relations were computed in.")
    up_source: str = Field(description="'planes' (cameras' up refined by horizontal planes) or 'poses'.")
    camera: CaptureCamera | None = Field(None, description="Where the capture looked from.")
