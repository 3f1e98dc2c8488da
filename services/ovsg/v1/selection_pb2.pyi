from ovsg.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class BeginSceneRequest(_message.Message):
    __slots__ = ("scene_id", "entropy_prompts", "label_prompts", "strategy", "resume")
    SCENE_ID_FIELD_NUMBER: _ClassVar[int]
    ENTROPY_PROMPTS_FIELD_NUMBER: _ClassVar[int]
    LABEL_PROMPTS_FIELD_NUMBER: _ClassVar[int]
    STRATEGY_FIELD_NUMBER: _ClassVar[int]
    RESUME_FIELD_NUMBER: _ClassVar[int]
    scene_id: str
    entropy_prompts: _containers.RepeatedScalarFieldContainer[str]
    label_prompts: _containers.RepeatedScalarFieldContainer[str]
    strategy: str
    resume: bool
    def __init__(self, scene_id: _Optional[str] = ..., entropy_prompts: _Optional[_Iterable[str]] = ..., label_prompts: _Optional[_Iterable[str]] = ..., strategy: _Optional[str] = ..., resume: _Optional[bool] = ...) -> None: ...

class BeginSceneReply(_message.Message):
    __slots__ = ("views",)
    VIEWS_FIELD_NUMBER: _ClassVar[int]
    views: int
    def __init__(self, views: _Optional[int] = ...) -> None: ...

class ViewRef(_message.Message):
    __slots__ = ("object_id", "frame", "bbox", "visible_pixels")
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    BBOX_FIELD_NUMBER: _ClassVar[int]
    VISIBLE_PIXELS_FIELD_NUMBER: _ClassVar[int]
    object_id: int
    frame: int
    bbox: _containers.RepeatedScalarFieldContainer[float]
    visible_pixels: int
    def __init__(self, object_id: _Optional[int] = ..., frame: _Optional[int] = ..., bbox: _Optional[_Iterable[float]] = ..., visible_pixels: _Optional[int] = ...) -> None: ...

class AddViewsRequest(_message.Message):
    __slots__ = ("scene_id", "views", "features")
    SCENE_ID_FIELD_NUMBER: _ClassVar[int]
    VIEWS_FIELD_NUMBER: _ClassVar[int]
    FEATURES_FIELD_NUMBER: _ClassVar[int]
    scene_id: str
    views: _containers.RepeatedCompositeFieldContainer[ViewRef]
    features: _common_pb2.Matrix
    def __init__(self, scene_id: _Optional[str] = ..., views: _Optional[_Iterable[_Union[ViewRef, _Mapping]]] = ..., features: _Optional[_Union[_common_pb2.Matrix, _Mapping]] = ...) -> None: ...

class AddViewsReply(_message.Message):
    __slots__ = ("accepted",)
    ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    accepted: int
    def __init__(self, accepted: _Optional[int] = ...) -> None: ...

class ObjectGeometry(_message.Message):
    __slots__ = ("object_id", "n_points", "centroid", "aabb_min", "aabb_max")
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    N_POINTS_FIELD_NUMBER: _ClassVar[int]
    CENTROID_FIELD_NUMBER: _ClassVar[int]
    AABB_MIN_FIELD_NUMBER: _ClassVar[int]
    AABB_MAX_FIELD_NUMBER: _ClassVar[int]
    object_id: int
    n_points: int
    centroid: _containers.RepeatedScalarFieldContainer[float]
    aabb_min: _containers.RepeatedScalarFieldContainer[float]
    aabb_max: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, object_id: _Optional[int] = ..., n_points: _Optional[int] = ..., centroid: _Optional[_Iterable[float]] = ..., aabb_min: _Optional[_Iterable[float]] = ..., aabb_max: _Optional[_Iterable[float]] = ...) -> None: ...

class FinalizeSceneRequest(_message.Message):
    __slots__ = ("scene_id", "objects")
    SCENE_ID_FIELD_NUMBER: _ClassVar[int]
    OBJECTS_FIELD_NUMBER: _ClassVar[int]
    scene_id: str
    objects: _containers.RepeatedCompositeFieldContainer[ObjectGeometry]
    def __init__(self, scene_id: _Optional[str] = ..., objects: _Optional[_Iterable[_Union[ObjectGeometry, _Mapping]]] = ...) -> None: ...

class SelectedView(_message.Message):
    __slots__ = ("object_id", "view", "entropy", "label", "label_score", "n_views", "extra")
    class ExtraEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    VIEW_FIELD_NUMBER: _ClassVar[int]
    ENTROPY_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    LABEL_SCORE_FIELD_NUMBER: _ClassVar[int]
    N_VIEWS_FIELD_NUMBER: _ClassVar[int]
    EXTRA_FIELD_NUMBER: _ClassVar[int]
    object_id: int
    view: ViewRef
    entropy: float
    label: str
    label_score: float
    n_views: int
    extra: _containers.ScalarMap[str, float]
    def __init__(self, object_id: _Optional[int] = ..., view: _Optional[_Union[ViewRef, _Mapping]] = ..., entropy: _Optional[float] = ..., label: _Optional[str] = ..., label_score: _Optional[float] = ..., n_views: _Optional[int] = ..., extra: _Optional[_Mapping[str, float]] = ...) -> None: ...

class FinalizeSceneReply(_message.Message):
    __slots__ = ("selected",)
    SELECTED_FIELD_NUMBER: _ClassVar[int]
    selected: _containers.RepeatedCompositeFieldContainer[SelectedView]
    def __init__(self, selected: _Optional[_Iterable[_Union[SelectedView, _Mapping]]] = ...) -> None: ...

class DropSceneRequest(_message.Message):
    __slots__ = ("scene_id",)
    SCENE_ID_FIELD_NUMBER: _ClassVar[int]
    scene_id: str
    def __init__(self, scene_id: _Optional[str] = ...) -> None: ...

class DropSceneReply(_message.Message):
    __slots__ = ("existed",)
    EXISTED_FIELD_NUMBER: _ClassVar[int]
    existed: bool
    def __init__(self, existed: _Optional[bool] = ...) -> None: ...
