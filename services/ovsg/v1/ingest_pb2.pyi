from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable
from typing import ClassVar as _ClassVar, Optional as _Optional

DESCRIPTOR: _descriptor.FileDescriptor

class LiveFrame(_message.Message):
    __slots__ = ("scene_id", "color", "depth", "world_T_camera", "timestamp", "index", "finish")
    SCENE_ID_FIELD_NUMBER: _ClassVar[int]
    COLOR_FIELD_NUMBER: _ClassVar[int]
    DEPTH_FIELD_NUMBER: _ClassVar[int]
    WORLD_T_CAMERA_FIELD_NUMBER: _ClassVar[int]
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    INDEX_FIELD_NUMBER: _ClassVar[int]
    FINISH_FIELD_NUMBER: _ClassVar[int]
    scene_id: str
    color: bytes
    depth: bytes
    world_T_camera: _containers.RepeatedScalarFieldContainer[float]
    timestamp: float
    index: int
    finish: bool
    def __init__(self, scene_id: _Optional[str] = ..., color: _Optional[bytes] = ..., depth: _Optional[bytes] = ..., world_T_camera: _Optional[_Iterable[float]] = ..., timestamp: _Optional[float] = ..., index: _Optional[int] = ..., finish: _Optional[bool] = ...) -> None: ...

class StreamSummary(_message.Message):
    __slots__ = ("scene_id", "accepted", "frames_received", "finished")
    SCENE_ID_FIELD_NUMBER: _ClassVar[int]
    ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    FRAMES_RECEIVED_FIELD_NUMBER: _ClassVar[int]
    FINISHED_FIELD_NUMBER: _ClassVar[int]
    scene_id: str
    accepted: int
    frames_received: int
    finished: bool
    def __init__(self, scene_id: _Optional[str] = ..., accepted: _Optional[int] = ..., frames_received: _Optional[int] = ..., finished: _Optional[bool] = ...) -> None: ...
