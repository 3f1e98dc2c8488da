"""/v1/scenes/{id}/events: a scene's status as Server-Sent Events, until it is ready or failed.

The store has no change notifications (a directory in ``ovsg serve``, plain keys in Redis), so the
stream reads the small status record every ``POLL_S`` and sends it when ``updated_at`` moved: the
ingestion worker writes progress at most every 0.25 s, so polling faster would send nothing new.
Used by the viewer (through fetch streaming, which can send X-API-Key; EventSource cannot) and by
``ovsg upload --wait``.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator

from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from ...common.schemas import SceneRecord, SceneStatus
from ...common.store import Store
from ..deps import CallerDep, Context
from ..scope import require_scene

router = APIRouter(prefix="/v1/scenes", tags=["scenes"])

POLL_S = 0.25
KEEPALIVE_S = 15.0  # a comment line, so proxies do not close an idle stream
FINAL = (SceneStatus.ready, SceneStatus.failed)


def sse(event: str, data: str) -> str:
    return f"event: {event}\ndata: {data}\n\n"


async def scene_stream(store: Store, scene_id: str, request: Request) -> AsyncIterator[str]:
    last_update: float | None = None
    last_sent = time.monotonic()
    while True:
        record: SceneRecord | None = await run_in_threadpool(store.get_scene, scene_id)
        if record is None:
            yield sse("deleted", f'{{"id": "{scene_id}"}}')
            return
        if record.updated_at != last_update:
            last_update, last_sent = record.updated_at, time.monotonic()
            yield sse("scene", record.model_dump_json())
        if record.status in FINAL:
            return
        if time.monotonic() - last_sent > KEEPALIVE_S:
            last_sent = time.monotonic()
            yield ": keep-alive\n\n"
        if await request.is_disconnected():
            return
        await asyncio.sleep(POLL_S)


@router.get(
    "/{scene_id}/events",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}}},
)
async def scene_events(scene_id: str, request: Request, ctx: Context, caller: CallerDep) -> StreamingResponse:
    """``event: scene`` with the record whenever it changes (the first at once), ending after the
    one that says ``ready`` or ``failed``; ``event: deleted`` if the scene goes away."""
    await run_in_threadpool(require_scene, ctx.store, caller, scene_id)  # 404 before the stream starts
    return StreamingResponse(
        scene_stream(ctx.store, scene_id, request),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )
