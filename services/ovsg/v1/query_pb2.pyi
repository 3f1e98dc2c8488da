from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class SearchRequest(_message.Message):
    __slots__ = ("scene_id", "text", "top_k")
    SCENE_ID_FIELD_NUMBER: _ClassVar[int]
    TEXT_FIELD_NUMBER: _ClassVar[int]
    TOP_K_FIELD_NUMBER: _ClassVar[int]
    scene_id: str
    text: str
    top_k: int
    def __init__(self, scene_id: _Optional[str] = ..., text: _Optional[str] = ..., top_k: _Optional[int] = ...) -> None: ...

class SearchAllRequest(_message.Message):
    __slots__ = ("text", "top_k", "scene_ids", "min_score")
    TEXT_FIELD_NUMBER: _ClassVar[int]
    TOP_K_FIELD_NUMBER: _ClassVar[int]
    SCENE_IDS_FIELD_NUMBER: _ClassVar[int]
    MIN_SCORE_FIELD_NUMBER: _ClassVar[int]
    text: str
    top_k: int
    scene_ids: _containers.RepeatedScalarFieldContainer[str]
    min_score: float
    def __init__(self, text: _Optional[str] = ..., top_k: _Optional[int] = ..., scene_ids: _Optional[_Iterable[str]] = ..., min_score: _Optional[float] = ...) -> None: ...

class SearchHit(_message.Message):
    __slots__ = ("object_id", "score", "label", "n_points", "centroid", "aabb_min", "aabb_max", "scene_id")
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    N_POINTS_FIELD_NUMBER: _ClassVar[int]
    CENTROID_FIELD_NUMBER: _ClassVar[int]
    AABB_MIN_FIELD_NUMBER: _ClassVar[int]
    AABB_MAX_FIELD_NUMBER: _ClassVar[int]
    SCENE_ID_FIELD_NUMBER: _ClassVar[int]
    object_id: int
    score: float
    label: str
    n_points: int
    centroid: _containers.RepeatedScalarFieldContainer[float]
    aabb_min: _containers.RepeatedScalarFieldContainer[float]
    aabb_max: _containers.RepeatedScalarFieldContainer[float]
    scene_id: str
    def __init__(self, object_id: _Optional[int] = ..., score: _Optional[float] = ..., label: _Optional[str] = ..., n_points: _Optional[int] = ..., centroid: _Optional[_Iterable[float]] = ..., aabb_min: _Optional[_Iterable[float]] = ..., aabb_max: _Optional[_Iterable[float]] = ..., scene_id: _Optional[str] = ...) -> None: ...

class SearchReply(_message.Message):
    __slots__ = ("results",)
    RESULTS_FIELD_NUMBER: _ClassVar[int]
    results: _containers.RepeatedCompositeFieldContainer[SearchHit]
    def __init__(self, results: _Optional[_Iterable[_Union[SearchHit, _Mapping]]] = ...) -> None: ...

class GraphRequest(_message.Message):
    __slots__ = ("scene_id",)
    SCENE_ID_FIELD_NUMBER: _ClassVar[int]
    scene_id: str
    def __init__(self, scene_id: _Optional[str] = ...) -> None: ...

class GraphNode(_message.Message):
    __slots__ = ("object_id", "label", "label_score", "n_points", "centroid", "aabb_min", "aabb_max")
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    LABEL_SCORE_FIELD_NUMBER: _ClassVar[int]
    N_POINTS_FIELD_NUMBER: _ClassVar[int]
    CENTROID_FIELD_NUMBER: _ClassVar[int]
    AABB_MIN_FIELD_NUMBER: _ClassVar[int]
    AABB_MAX_FIELD_NUMBER: _ClassVar[int]
    object_id: int
    label: str
    label_score: float
    n_points: int
    centroid: _containers.RepeatedScalarFieldContainer[float]
    aabb_min: _containers.RepeatedScalarFieldContainer[float]
    aabb_max: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, object_id: _Optional[int] = ..., label: _Optional[str] = ..., label_score: _Optional[float] = ..., n_points: _Optional[int] = ..., centroid: _Optional[_Iterable[float]] = ..., aabb_min: _Optional[_Iterable[float]] = ..., aabb_max: _Optional[_Iterable[float]] = ...) -> None: ...

class GraphEdge(_message.Message):
    __slots__ = ("source", "target", "relation", "distance")
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    RELATION_FIELD_NUMBER: _ClassVar[int]
    DISTANCE_FIELD_NUMBER: _ClassVar[int]
    source: int
    target: int
    relation: str
    distance: float
    def __init__(self, source: _Optional[int] = ..., target: _Optional[int] = ..., relation: _Optional[str] = ..., distance: _Optional[float] = ...) -> None: ...

class GraphReply(_message.Message):
    __slots__ = ("nodes", "edges", "up", "up_source")
    NODES_FIELD_NUMBER: _ClassVar[int]
    EDGES_FIELD_NUMBER: _ClassVar[int]
    UP_FIELD_NUMBER: _ClassVar[int]
    UP_SOURCE_FIELD_NUMBER: _ClassVar[int]
    nodes: _containers.RepeatedCompositeFieldContainer[GraphNode]
    edges: _containers.RepeatedCompositeFieldContainer[GraphEdge]
    up: _containers.RepeatedScalarFieldContainer[float]
    up_source: str
    def __init__(self, nodes: _Optional[_Iterable[_Union[GraphNode, _Mapping]]] = ..., edges: _Optional[_Iterable[_Union[GraphEdge, _Mapping]]] = ..., up: _Optional[_Iterable[float]] = ..., up_source: _Optional[str] = ...) -> None: ...
