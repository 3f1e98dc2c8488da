"""Every part of every ovsg process, built from ``Settings``: the one place services are put together.

The CLI's commands, ``ovsg serve``, the tests and the benchmarks build through these functions, so a
knob is read in one place and a constructor argument cannot be forgotten in one entry point only.
Each ``build_*`` returns the parts of one process with a ``close()`` that releases them in order.
Service modules are imported inside the functions: a process loads only its own role's stack (the
query and selection roles never import torch or numba).
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from .common import keys
from .common.auth import KeyRing
from .common.encoder_client import EncoderClient
from .common.frames import FrameLog, LocalFrameLog, RedisFrameLog
from .common.grpc_util import GrpcServer, ServerOptions, grpc_address
from .common.interfaces import EncoderAPI, SelectionAPI
from .common.jobs import JobQueue, LocalJobQueue, RedisJobQueue
from .common.schemas import IngestJob, SceneStatus
from .common.selection_client import SelectionClient
from .common.settings import Settings
from .common.store import LocalStore, RedisStore, Store
from .common.uploads import upload_path

if TYPE_CHECKING:
    from fastapi import FastAPI

    from .encoder.service import EncoderService
    from .ingestion.live import LiveWorker
    from .ingestion.pipeline import ScenePipeline
    from .ingestion.worker import IngestionWorker
    from .query.app import Lifespan
    from .query.search import Searcher
    from .selection.service import SelectionService

log = logging.getLogger(__name__)


# --- parts --------------------------------------------------------------------------------------------
def redis_store(settings: Settings) -> RedisStore:
    # Point clouds, features and thumbnails go to the data volume every role that writes or reads
    # them mounts (query, ingestion, selection); Redis keeps records, object rows and jobs.
    return RedisStore(settings.redis_url, blob_dir=settings.data_dir / "blobs")


def local_store(settings: Settings) -> LocalStore:
    return LocalStore(settings.data_dir / "store")


def redis_jobs(settings: Settings) -> RedisJobQueue:
    return RedisJobQueue(settings.redis_url, reclaim_idle_ms=int(settings.job_reclaim_s * 1000))


def redis_live_jobs(settings: Settings) -> RedisJobQueue:
    return RedisJobQueue(
        settings.redis_url,
        reclaim_idle_ms=int(settings.job_reclaim_s * 1000),
        stream=keys.LIVE_JOBS_STREAM,
        group=keys.LIVE_JOBS_GROUP,
    )


def redis_frames(settings: Settings) -> RedisFrameLog:
    return RedisFrameLog(settings.redis_url)


def encoder_service(settings: Settings) -> EncoderService:
    from .encoder.models import ClipOptions, parse_buckets
    from .encoder.service import EncoderService

    return EncoderService(
        settings.model,
        device=settings.device,
        max_batch=settings.encoder_max_batch,
        max_wait_ms=settings.encoder_max_wait_ms,
        max_queue=settings.encoder_max_queue,
        precision=settings.precision,
        text_cache_size=settings.text_cache_size,
        redis_url=settings.redis_url if settings.text_cache_shared else None,
        options=ClipOptions(
            compile=settings.encoder_compile,
            batch_buckets=parse_buckets(settings.encoder_batch_buckets),
            channels_last=settings.encoder_channels_last,
            sdpa_backend=settings.encoder_sdpa_backend,
        ),
    )


def encoder_client(settings: Settings) -> EncoderClient:
    return EncoderClient(
        settings.encoder_addr,
        timeout_s=settings.grpc_timeout_s,
        crops_per_request=settings.encode_batch,
        max_in_flight=settings.encode_in_flight,
        token=settings.internal_token,
    )


def warn_if_open(settings: Settings, role: str) -> None:
    """An internal gRPC port without a token answers anyone who can reach it: say so loudly."""
    if not settings.internal_token:
        log.warning(
            "!!! OVSG_INTERNAL_TOKEN is not set: the %s gRPC port on %s accepts calls from anyone who "
            "can reach it (forged FinalizeScene, free encoder time). Set the same token on every service.",
            role,
            settings.host,
        )


def server_options(settings: Settings) -> ServerOptions:
    return ServerOptions(
        max_connection_age_s=settings.grpc_max_connection_age_s,
        max_connection_age_grace_s=settings.grpc_max_connection_age_grace_s,
        drain_grace_s=settings.drain_grace_s,
    )


def selection_client(settings: Settings) -> SelectionClient:
    return SelectionClient(
        settings.selection_addr, timeout_s=settings.grpc_timeout_s, token=settings.internal_token
    )


def selection_service(settings: Settings, store: Store, encoder: EncoderAPI) -> SelectionService:
    from .selection.service import SelectionService

    # The default prompt lists follow the model the encoder actually runs (its info()), not a setting.
    return SelectionService(
        store,
        encoder,
        prompt_template=settings.prompt_template,
        idle_scene_ttl_s=settings.selection_idle_s,
    )


def pipeline(settings: Settings, store: Store, encoder: EncoderAPI, selection: SelectionAPI) -> ScenePipeline:
    from .ingestion.pipeline import PipelineConfig, ScenePipeline

    return ScenePipeline(
        store,
        encoder,
        selection,
        scratch_dir=settings.data_dir / "scratch",
        max_unpacked_bytes=settings.max_unpacked_bytes,
        config=PipelineConfig(encode_batch=settings.encode_batch, max_in_flight=settings.encode_in_flight),
    )


def worker(
    settings: Settings, store: Store, jobs: JobQueue, scene_pipeline: ScenePipeline
) -> IngestionWorker:
    from .ingestion.worker import IngestionWorker

    return IngestionWorker(
        store,
        jobs,
        scene_pipeline,
        consumer=settings.consumer,
        heartbeat_s=settings.job_heartbeat_s,
        max_attempts=settings.job_max_attempts,
    )


def live_workers(
    settings: Settings,
    store: Store,
    jobs: JobQueue,
    frames: FrameLog,
    encoder: EncoderAPI,
    scene_pipeline: ScenePipeline,
) -> list[LiveWorker]:
    """``live_sessions`` workers on the live job bus (each maps one live scene at a time)."""
    from .ingestion.live import LiveConfig, LiveWorker

    config = LiveConfig(
        update_s=settings.live_update_s,
        idle_s=settings.live_idle_s,
        idle_action=settings.live_idle_action,
        views_frames=settings.live_view_frames,
        encode_batch=settings.encode_batch,
        prompt_template=settings.prompt_template,
    )
    base = settings.consumer or f"ingestion-{os.uname().nodename}-{os.getpid()}"
    return [
        LiveWorker(
            store,
            jobs,
            frames,
            encoder,
            scene_pipeline,
            config,
            scratch_dir=settings.data_dir / "scratch",
            consumer=f"{base}-live{i}",
            heartbeat_s=settings.job_heartbeat_s,
        )
        for i in range(settings.live_sessions)
    ]


def searcher(settings: Settings, store: Store, encoder: EncoderAPI) -> Searcher:
    from .query.search import build_searcher

    return build_searcher(
        store, encoder, scene_cache_size=settings.scene_cache_size, text_cache_size=settings.text_cache_size
    )


def query_app(
    settings: Settings,
    store: Store,
    jobs: JobQueue,
    encoder: EncoderAPI,
    shared_searcher: Searcher,
    lifespan: Lifespan | None = None,
    frames: FrameLog | None = None,
    live_jobs: JobQueue | None = None,
) -> FastAPI:
    from .query.app import create_app

    return create_app(
        store,
        jobs,
        encoder,
        settings,
        searcher=shared_searcher,
        lifespan=lifespan,
        frames=frames,
        live_jobs=live_jobs,
    )


# --- processes -----------------------------------------------------------------------------------------
@dataclass
class Process:
    """The parts of one process; ``close()`` runs the closers last-built first."""

    closers: list[Callable[[], Any]] = field(default_factory=list)

    def close(self) -> None:
        for close in reversed(self.closers):
            try:
                close()
            except Exception:  # keep closing the rest
                log.warning("error while closing", exc_info=True)
        self.closers.clear()


@dataclass
class EncoderProcess(Process):
    service: EncoderService | None = None
    server: GrpcServer | None = None


def build_encoder(settings: Settings) -> EncoderProcess:
    """``ovsg encoder``: the model behind its gRPC server (not started)."""
    from .encoder.server import create_server

    proc = EncoderProcess()
    proc.service = encoder_service(settings)
    proc.closers.append(proc.service.close)
    address = grpc_address(settings.host, settings.encoder_port)
    warn_if_open(settings, "encoder")
    proc.server = create_server(proc.service, address, server_options(settings), settings.internal_token)
    return proc


@dataclass
class SelectionProcess(Process):
    server: GrpcServer | None = None


def build_selection(settings: Settings) -> SelectionProcess:
    """``ovsg selection``: selection over Redis and a remote encoder, behind its gRPC server."""
    from .selection.server import create_server

    proc = SelectionProcess()
    store = redis_store(settings)
    proc.closers.append(store.close)
    encoder = encoder_client(settings)
    proc.closers.append(encoder.close)
    service = selection_service(settings, store, encoder)
    address = grpc_address(settings.host, settings.selection_port)
    warn_if_open(settings, "selection")
    proc.server = create_server(service, address, server_options(settings), settings.internal_token)
    return proc


@dataclass
class IngestionProcess(Process):
    store: RedisStore | None = None
    worker: IngestionWorker | None = None
    live_workers: list[LiveWorker] = field(default_factory=list)


def build_ingestion(settings: Settings) -> IngestionProcess:
    """``ovsg ingestion``: a worker (not started) on the Redis job stream and live workers on the
    live one, with remote encoder and selection."""
    proc = IngestionProcess()
    proc.store = redis_store(settings)
    jobs = redis_jobs(settings)
    live_jobs = redis_live_jobs(settings)
    frames = redis_frames(settings)
    encoder = encoder_client(settings)
    selection = selection_client(settings)
    proc.closers += [
        proc.store.close,
        jobs.close,
        live_jobs.close,
        frames.close,
        encoder.close,
        selection.close,
    ]
    scene_pipeline = pipeline(settings, proc.store, encoder, selection)
    proc.worker = worker(settings, proc.store, jobs, scene_pipeline)
    proc.live_workers = live_workers(settings, proc.store, live_jobs, frames, encoder, scene_pipeline)
    return proc


@dataclass
class QueryProcess(Process):
    app: FastAPI | None = None
    grpc: GrpcServer | None = None


def build_query(settings: Settings) -> QueryProcess:
    """One ``ovsg query`` process: the REST app and the gRPC Query (and Ingest) server over Redis, sharing one
    scene cache and cross-scene index. The app's lifespan starts the gRPC server and closes
    everything; every worker process binds the same gRPC port (SO_REUSEPORT, gRPC's default on
    Linux), so the kernel spreads gRPC connections over the workers as it does HTTP ones."""
    from .query import ingest_grpc
    from .query.grpc_server import create_server

    proc = QueryProcess()
    store = redis_store(settings)
    jobs = redis_jobs(settings)
    live_jobs = redis_live_jobs(settings)
    frames = redis_frames(settings)
    encoder = encoder_client(settings)
    proc.closers += [store.close, jobs.close, live_jobs.close, frames.close, encoder.close]
    shared = searcher(settings, store, encoder)
    api_keys = KeyRing.load(settings.api_keys, settings.api_keys_file)
    if not api_keys.enabled:
        log.warning("OVSG_API_KEYS is not set: REST and gRPC Query answer anyone, as one tenant")
    grpc_server = create_server(
        shared,
        grpc_address(settings.host, settings.grpc_port),
        server_options(settings),
        api_keys,
        also=[ingest_grpc.binding(store, frames, api_keys)],
    )
    proc.grpc = grpc_server

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        grpc_server.start()  # serves from its own thread pool
        shared.index.warm_in_background()
        try:
            yield
        finally:
            grpc_server.stop()  # drains for drain_grace_s
            proc.close()

    proc.app = query_app(settings, store, jobs, encoder, shared, lifespan, frames, live_jobs)
    return proc


QUERY_WORKER_SETTINGS = "OVSG_QUERY_WORKER_SETTINGS"  # the parent's resolved Settings, as JSON


def query_worker_app() -> FastAPI:
    """The app factory uvicorn calls in each ``ovsg query`` worker process: the parent's settings
    (flags included) arrive as JSON in the environment."""
    from . import runtime

    settings = Settings.model_validate_json(os.environ[QUERY_WORKER_SETTINGS])
    runtime.configure(runtime.Role.query, settings)
    proc = build_query(settings)
    assert proc.app is not None
    return proc.app


@dataclass
class EmbeddedSystem(Process):
    """``ovsg serve``: the four services in one process, in-process calls, a directory store."""

    app: FastAPI | None = None
    store: LocalStore | None = None
    jobs: LocalJobQueue | None = None
    encoder: EncoderService | None = None
    selection: SelectionService | None = None
    worker: IngestionWorker | None = None
    frames: LocalFrameLog | None = None
    live_workers: list[LiveWorker] = field(default_factory=list)


def build_embedded(settings: Settings) -> EmbeddedSystem:
    """Everything of ``ovsg serve`` with the worker running; ``close()`` stops it."""
    system = EmbeddedSystem()
    system.store = local_store(settings)
    system.jobs = LocalJobQueue()
    system.encoder = encoder_service(settings)
    system.closers.append(system.encoder.close)
    system.selection = selection_service(settings, system.store, system.encoder)
    scene_pipeline = pipeline(settings, system.store, system.encoder, system.selection)
    system.worker = worker(settings, system.store, system.jobs, scene_pipeline)
    _requeue_unfinished(settings, system.store, system.jobs)
    system.worker.start()
    system.closers.append(system.worker.stop)
    system.frames = LocalFrameLog()
    live_jobs = LocalJobQueue()
    system.live_workers = live_workers(
        settings, system.store, live_jobs, system.frames, system.encoder, scene_pipeline
    )
    for live_worker in system.live_workers:
        live_worker.start()
        system.closers.append(live_worker.stop)
    shared = searcher(settings, system.store, system.encoder)
    system.app = query_app(
        settings, system.store, system.jobs, system.encoder, shared, frames=system.frames, live_jobs=live_jobs
    )
    return system


def _requeue_unfinished(settings: Settings, store: Store, jobs: JobQueue) -> None:
    """The in-memory queue dies with the process: scenes left queued/running by a previous run are
    queued again if their upload is still there, else marked failed."""
    for rec in store.list_scenes():
        if rec.status is SceneStatus.live or rec.format == "live" and rec.status is SceneStatus.running:
            # Its frames were held in memory only (ovsg serve's frame log).
            store.delete_artifacts(rec.id)
            store.update_scene(
                rec.id, status=SceneStatus.failed, error="server restarted while the scene was live"
            )
            continue
        if rec.status not in (SceneStatus.queued, SceneStatus.running):
            continue
        path = upload_path(settings.data_dir, rec.id)
        if path.exists():
            jobs.submit(IngestJob(scene_id=rec.id, upload_path=str(path.absolute())))
        else:
            store.update_scene(
                rec.id, status=SceneStatus.failed, error="server restarted and the upload is gone"
            )
