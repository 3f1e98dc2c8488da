"""What the route handlers depend on, as ``Annotated`` aliases (FastAPI dependency injection)."""

from __future__ import annotations

import hmac
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Header, Request

from ..common.errors import Unauthorized
from ..common.frames import FrameLog
from ..common.interfaces import EncoderAPI
from ..common.jobs import JobQueue
from ..common.settings import Settings
from ..common.store import Store
from .scope import Caller
from .search import Searcher


@dataclass(frozen=True)
class QueryContext:
    store: Store
    jobs: JobQueue
    encoder: EncoderAPI
    settings: Settings
    searcher: Searcher
    frames: FrameLog | None = None  # live scenes' frame logs; None: this server takes no live scenes
    live_jobs: JobQueue | None = None


# Dependencies are `async def`: they never block, and a sync one costs a threadpool hop per request.
def context_of(request: Request) -> QueryContext:
    return request.app.state.query


async def get_context(request: Request) -> QueryContext:
    return context_of(request)


Context = Annotated[QueryContext, Depends(get_context)]


async def get_caller(
    x_api_key: Annotated[str | None, Header(description="One of OVSG_API_KEYS")] = None,
) -> Caller:
    return Caller(api_key=x_api_key)


CallerDep = Annotated[Caller, Depends(get_caller)]


async def require_api_key(
    ctx: Context, x_api_key: Annotated[str | None, Header(description="One of OVSG_API_KEYS")] = None
) -> None:
    """No-op unless OVSG_API_KEYS is set; then the X-API-Key header must hold one of them."""
    keys = ctx.settings.api_key_set
    if not keys:
        return
    # compare_digest against every key, so the answer's timing says nothing about a key.
    sent = (x_api_key or "").encode()
    matches = [hmac.compare_digest(sent, key.encode()) for key in keys]
    if not any(matches):
        raise Unauthorized("missing or wrong X-API-Key header")
