"""What the route handlers depend on, as ``Annotated`` aliases (FastAPI dependency injection)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request, Security
from fastapi.security import APIKeyHeader

from ..common.auth import API_KEY_HEADER, KeyRing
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
    keys: KeyRing
    frames: FrameLog | None = None  # live scenes' frame logs; None: this server takes no live scenes
    live_jobs: JobQueue | None = None


# Dependencies are `async def`: they never block, and a sync one costs a threadpool hop per request.
def context_of(request: Request) -> QueryContext:
    return request.app.state.query


async def get_context(request: Request) -> QueryContext:
    return context_of(request)


Context = Annotated[QueryContext, Depends(get_context)]

# Declares the scheme in the OpenAPI document; the check itself is KeyRing.tenant (401 on a wrong
# or missing key when keys are set), so that REST and gRPC answer alike.
api_key_header = APIKeyHeader(
    name=API_KEY_HEADER,
    auto_error=False,
    description="One of OVSG_API_KEYS (or OVSG_API_KEYS_FILE); its tenant scopes what the call sees.",
)


def caller_of(request: Request) -> Caller:
    """The caller of a request, for handlers that skip dependency injection (the hot query path)."""
    return Caller(context_of(request).keys.tenant(request.headers.get(API_KEY_HEADER)))


async def get_caller(request: Request, key: Annotated[str | None, Security(api_key_header)]) -> Caller:
    return Caller(context_of(request).keys.tenant(key))


CallerDep = Annotated[Caller, Depends(get_caller)]
