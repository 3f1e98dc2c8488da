"""/v1/scenes/live and /v1/scenes/{id}/frames|finish: live scenes (docs/live.md)."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile

from ...common.errors import Conflict, InvalidInput, TooLarge
from ...common.frames import FrameLog, LiveFrame
from ...common.jobs import JobQueue
from ..deps import CallerDep, Context, QueryContext
from ..live import (
    FramesAccepted,
    LiveSceneCreated,
    LiveSceneRequest,
    check_frame,
    create_live_scene,
    live_setup,
)

router = APIRouter(prefix="/v1/scenes", tags=["live"])

FRAME_FIELDS = ("color", "depth", "world_T_camera", "timestamp", "index")
MAX_FRAMES_PER_REQUEST = 64

_FRAMES_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["color", "depth", "world_T_camera"],
                    "description": "One or more frames: the k-th color, depth, world_T_camera (and "
                    "timestamp, index when sent) parts make frame k.",
                    "properties": {
                        "color": {"type": "array", "items": {"type": "string", "format": "binary"}},
                        "depth": {"type": "array", "items": {"type": "string", "format": "binary"}},
                        "world_T_camera": {
                            "type": "array",
                            "items": {"type": "string", "description": "16 numbers, row-major"},
                        },
                        "timestamp": {"type": "array", "items": {"type": "number"}},
                        "index": {"type": "array", "items": {"type": "integer"}},
                    },
                }
            }
        },
    }
}


def _parts(ctx: QueryContext) -> tuple[FrameLog, JobQueue]:
    if ctx.frames is None or ctx.live_jobs is None:
        raise Conflict("this server takes no live scenes")
    return ctx.frames, ctx.live_jobs


@router.post("/live", status_code=201, response_model=LiveSceneCreated)
def create_live(
    body: LiveSceneRequest, response: Response, ctx: Context, caller: CallerDep
) -> LiveSceneCreated:
    """Open a live scene: then POST its frames, query it while it grows, POST finish."""
    frames, jobs = _parts(ctx)
    record = create_live_scene(ctx.store, jobs, frames, body, caller.tenant)
    response.headers["Location"] = f"/v1/scenes/{record.id}"
    return LiveSceneCreated(id=record.id, status=record.status)


async def _text(value: str | UploadFile) -> str:
    if isinstance(value, UploadFile):
        return (await value.read()).decode("utf-8", "replace")
    return value


async def _bytes(value: str | UploadFile) -> bytes:
    return await value.read() if isinstance(value, UploadFile) else value.encode()


@router.post("/{scene_id}/frames", status_code=202, response_model=FramesAccepted, openapi_extra=_FRAMES_BODY)
async def post_frames(scene_id: str, request: Request, ctx: Context, caller: CallerDep) -> FramesAccepted:
    """Frames, in order; all of a request are taken or none (400 naming the frame and field)."""
    frames, _ = _parts(ctx)
    limit = ctx.settings.live_max_request_mb << 20
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > limit:
        raise TooLarge(f"a frames request may have at most {ctx.settings.live_max_request_mb} MiB")
    setup = await run_in_threadpool(live_setup, ctx.store, frames, scene_id, caller)
    n_parts = MAX_FRAMES_PER_REQUEST * len(FRAME_FIELDS)
    async with request.form(max_files=n_parts, max_fields=n_parts) as form:
        unknown = sorted(set(form.keys()) - set(FRAME_FIELDS))
        if unknown:
            raise InvalidInput(f"unknown form field {unknown[0]!r}; a frame has {', '.join(FRAME_FIELDS)}")
        parts = {name: form.getlist(name) for name in FRAME_FIELDS}
        n = len(parts["color"])
        if n == 0:
            raise InvalidInput("no frame: send color, depth and world_T_camera parts")
        if n > MAX_FRAMES_PER_REQUEST:
            raise InvalidInput(f"at most {MAX_FRAMES_PER_REQUEST} frames per request, got {n}")
        for name in FRAME_FIELDS:
            got = len(parts[name])
            if got != n and (got or name in ("depth", "world_T_camera")):
                raise InvalidInput(
                    f"{n} color parts but {got} {name} parts: frame {min(got, n)}: {name}: missing"
                )
        batch: list[LiveFrame] = []
        for k in range(n):
            timestamp = await _text(parts["timestamp"][k]) if parts["timestamp"] else None
            index = await _text(parts["index"][k]) if parts["index"] else None
            try:
                ts = None if timestamp is None else float(timestamp)
                idx = None if index is None else int(index)
            except ValueError as e:
                raise InvalidInput(f"frame {k}: timestamp or index: not a number ({e})") from e
            color = await _bytes(parts["color"][k])
            depth = await _bytes(parts["depth"][k])
            pose = await _text(parts["world_T_camera"][k])
            batch.append(await run_in_threadpool(check_frame, k, setup, color, depth, pose, ts, idx))
    received = await run_in_threadpool(frames.append, scene_id, batch)
    return FramesAccepted(id=scene_id, accepted=len(batch), frames_received=received)


@router.post("/{scene_id}/finish", status_code=202, response_model=FramesAccepted)
def finish(scene_id: str, ctx: Context, caller: CallerDep) -> FramesAccepted:
    """No more frames: the scene's remaining work runs and it ends ready (or failed)."""
    frames, _ = _parts(ctx)
    live_setup(ctx.store, frames, scene_id, caller)
    received = frames.finish(scene_id)
    return FramesAccepted(id=scene_id, accepted=0, frames_received=received)
