"""The REST application: ``create_app`` wires the injected store, job bus and encoder to the routers."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractAsyncContextManager

from fastapi import Depends, FastAPI

from .. import __version__
from ..common.auth import KeyRing
from ..common.frames import FrameLog
from ..common.interfaces import EncoderAPI
from ..common.jobs import JobQueue
from ..common.settings import Settings
from ..common.store import Store
from .deps import QueryContext, get_caller
from .http_errors import install_error_handlers
from .metrics import MetricsMiddleware
from .routes import events, export, graph, health, live, prompt_lists, scenes, search, viewer
from .search import Searcher, build_searcher

Lifespan = Callable[[FastAPI], AbstractAsyncContextManager[None]]


def create_app(
    store: Store,
    jobs: JobQueue,
    encoder: EncoderAPI,
    settings: Settings,
    *,
    searcher: Searcher | None = None,
    lifespan: Lifespan | None = None,
    frames: FrameLog | None = None,
    live_jobs: JobQueue | None = None,
) -> FastAPI:
    """The FastAPI app; the caller owns (and closes) store, jobs and encoder.

    Pass ``searcher`` to share one scene cache with the gRPC server of the same process, and
    ``frames`` and ``live_jobs`` (the live scenes' frame logs and job bus) to take live scenes, and
    ``lifespan`` to start and stop what the process runs beside the app (``ovsg query``). The
    process should run single-threaded BLAS (``ovsg.runtime``): queries
    are small matrix products served many at a time.
    """
    (settings.data_dir / "uploads").mkdir(parents=True, exist_ok=True)
    docs = settings.public_docs
    app = FastAPI(
        title="ovsg",
        version=__version__,
        description="Open-vocabulary 3D scene graphs: upload RGB-D frames, ask where things are.",
        lifespan=lifespan,
        docs_url="/docs" if docs else None,
        redoc_url="/redoc" if docs else None,
        openapi_url="/openapi.json" if docs else None,
    )
    keys = KeyRing.load(settings.api_keys, settings.api_keys_file)
    app.state.query = QueryContext(
        store=store,
        jobs=jobs,
        encoder=encoder,
        settings=settings,
        searcher=searcher or build_searcher(store, encoder),
        frames=frames,
        live_jobs=live_jobs,
        keys=keys,
    )
    install_error_handlers(app)
    app.add_middleware(MetricsMiddleware)
    # Every /v1 route resolves its caller (CallerDep, or caller_of on the hot query path), which
    # checks the key; the router-wide dependency is a second guard, only when keys are set: solving
    # it cost ~10 % of a query. Search first: routes are matched in order, queries are the hot path.
    api_key = [Depends(get_caller)] if keys.enabled else []
    app.include_router(search.router, dependencies=api_key)
    app.include_router(live.router, dependencies=api_key)
    app.include_router(scenes.router, dependencies=api_key)
    app.include_router(prompt_lists.router, dependencies=api_key)
    app.include_router(graph.router, dependencies=api_key)
    app.include_router(export.router, dependencies=api_key)
    app.include_router(events.router, dependencies=api_key)
    app.include_router(viewer.router)  # a static page; its API calls carry the key
    app.include_router(health.router)
    if settings.public_metrics:
        app.include_router(health.metrics_router)
    return app
