"""Live scenes on the query side: creating one, checking frames, appending them to the scene's
frame log. Shared by REST (routes/live.py) and gRPC ``Ingest.StreamFrames`` (grpc_server.py), so
both refuse the same frames with the same messages.

A frame is checked from its headers only (PIL reads size and mode without decoding): the format
(JPEG or PNG colour, 16-bit PNG depth), the camera's size, a rigid 4x4 pose. The worker decodes it.
"""

from __future__ import annotations

import io
import json
import math
import time
import uuid

import numpy as np
from PIL import Image, UnidentifiedImageError
from pydantic import BaseModel, ConfigDict, Field

from ..common.errors import Conflict, InvalidInput
from ..common.frames import FrameLog, FrameMeta, LiveFrame, LiveSetup
from ..common.jobs import JobQueue
from ..common.limits import check_image_size
from ..common.schemas import IngestJob, LiveCamera, SceneParams, SceneRecord, SceneStatus
from ..common.store import Store
from ..core.datasets.base import check_pose
from .scope import Caller, require_scene
from .uploads import check_prompt_lists_exist

_DEPTH_MODES = ("I;16", "I;16B", "I;16L", "I")


class LiveSceneRequest(BaseModel):
    """POST /v1/scenes/live."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field("", max_length=256)
    params: SceneParams = Field(default_factory=SceneParams)
    intrinsics: LiveCamera = Field(description="Pinhole camera of colour and depth (registered).")
    depth_scale: float = Field(1000.0, gt=0, description="Depth PNG units per metre (1000: mm).")


class LiveSceneCreated(BaseModel):
    id: str
    status: SceneStatus


class FramesAccepted(BaseModel):
    id: str
    accepted: int = Field(description="Frames of this request now in the scene's log.")
    frames_received: int = Field(description="Frames the scene has received in all.")


def create_live_scene(
    store: Store, jobs: JobQueue, frames: FrameLog, request: LiveSceneRequest, tenant: str
) -> SceneRecord:
    """Record the scene as live (``tenant``'s), open its frame log and put its job on the live
    bus."""
    check_image_size(request.intrinsics.w, request.intrinsics.h, "the camera")
    check_prompt_lists_exist(store, request.params, tenant)
    scene_id = uuid.uuid4().hex
    record = SceneRecord(
        id=scene_id,
        name=request.name.strip() or "live",
        status=SceneStatus.live,
        format="live",
        tenant=tenant,
        params=request.params,
        stats={"frames_received": 0, "frames_integrated": 0},
    )
    frames.create(scene_id, LiveSetup(request.intrinsics, request.depth_scale))
    store.put_scene(record)
    try:
        jobs.submit(IngestJob(scene_id=scene_id, upload_path=""))
    except BaseException:
        store.delete_scene(scene_id)
        frames.delete(scene_id)
        raise
    return record


def live_setup(store: Store, frames: FrameLog, scene_id: str, caller: Caller) -> LiveSetup:
    """The camera of a scene that takes frames; 404 unknown (or another tenant's), 409 when it is
    not (or no more) live."""
    record = require_scene(store, caller, scene_id)
    setup = frames.setup(scene_id) if record.status is SceneStatus.live else None
    if setup is None:
        raise Conflict(f"scene {scene_id!r} is {record.status.value}, not live: it takes no frames")
    return setup


def _image(data: bytes, where: str) -> Image.Image:
    if not data:
        raise InvalidInput(f"{where}: empty")
    try:
        return Image.open(io.BytesIO(data))
    except (UnidentifiedImageError, OSError, ValueError, Image.DecompressionBombError) as e:
        raise InvalidInput(f"{where}: not an image ({e})") from e


def parse_pose(values: str | list[float], where: str) -> tuple[float, ...]:
    """16 numbers (whitespace or comma separated, or a JSON array, row-major) of a rigid transform."""
    if isinstance(values, str):
        text = values.strip()
        try:
            numbers = json.loads(text) if text.startswith("[") else text.replace(",", " ").split()
            flat = [float(v) for v in np.asarray(numbers, dtype=object).reshape(-1)]
        except (ValueError, TypeError) as e:
            raise InvalidInput(f"{where}: 16 numbers expected ({e})") from e
    else:
        flat = [float(v) for v in values]
    if len(flat) != 16:
        raise InvalidInput(f"{where}: 16 numbers (a 4x4 matrix) expected, got {len(flat)}")
    check_pose(np.array(flat, dtype=np.float64).reshape(4, 4), where)
    return tuple(flat)


def check_frame(
    k: int,
    setup: LiveSetup,
    color: bytes,
    depth: bytes,
    pose: str | list[float],
    timestamp: float | None = None,
    index: int | None = None,
) -> LiveFrame:
    """Frame ``k`` of a request as the log keeps it; InvalidInput naming the frame and the field."""
    cam = setup.camera
    image = _image(color, f"frame {k}: color")
    if image.format not in ("JPEG", "PNG"):
        raise InvalidInput(f"frame {k}: color: JPEG or PNG expected, got {image.format}")
    if image.size != (cam.w, cam.h):
        raise InvalidInput(
            f"frame {k}: color: {image.size[0]}x{image.size[1]}, the camera is {cam.w}x{cam.h}"
        )
    image = _image(depth, f"frame {k}: depth")
    if image.format != "PNG" or image.mode not in _DEPTH_MODES:
        raise InvalidInput(
            f"frame {k}: depth: a 16-bit single-channel PNG expected, got {image.format} {image.mode}"
        )
    if image.size != (cam.w, cam.h):
        raise InvalidInput(
            f"frame {k}: depth: {image.size[0]}x{image.size[1]}, the camera is {cam.w}x{cam.h}"
        )
    values = parse_pose(pose, f"frame {k}: world_T_camera")
    if timestamp is not None and not math.isfinite(timestamp):
        raise InvalidInput(f"frame {k}: timestamp: not a finite number")
    if index is not None and index < 0:
        raise InvalidInput(f"frame {k}: index: must be >= 0")
    return LiveFrame(color, depth, FrameMeta(values, timestamp, index, time.time()))
