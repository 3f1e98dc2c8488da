"""``ovsg serve``: the whole system in one process.

The four services are composed here with in-process calls instead of gRPC, a directory store
instead of Redis and an in-memory job queue instead of the Redis Stream; the REST API is the very
app ``ovsg query`` serves. This module is the composition root, the one place that imports every
service.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)


@dataclass
class EmbeddedSystem:
    """Every part of ``ovsg serve``, wired, with the worker running. ``close()`` stops it."""

    app: object  # fastapi.FastAPI
    store: object
    jobs: object
    encoder: object
    selection: object
    worker: object

    def close(self) -> None:
        self.worker.stop()  # type: ignore[attr-defined]
        self.encoder.close()  # type: ignore[attr-defined]


def build_embedded(data_dir: Path, model: str, device: str = "auto") -> EmbeddedSystem:
    from .common.jobs import LocalJobQueue
    from .common.settings import get_settings
    from .common.store import LocalStore
    from .encoder.service import EncoderService
    from .ingestion.pipeline import ScenePipeline
    from .ingestion.worker import IngestionWorker
    from .query.app import create_app
    from .selection.service import SelectionService

    settings = get_settings().model_copy(update={"data_dir": Path(data_dir), "model": model})
    data_dir = Path(data_dir)
    store = LocalStore(data_dir / "store")
    jobs = LocalJobQueue()
    encoder = EncoderService(model, device=device)
    selection = SelectionService(store, encoder, model_name=model)
    pipeline = ScenePipeline(
        store,
        encoder,
        selection,
        data_dir / "scratch",
        settings.max_unpacked_bytes,
    )
    worker = IngestionWorker(store, jobs, pipeline, consumer="embedded")
    _requeue_unfinished(store, jobs, data_dir)
    worker.start()
    app = create_app(store, jobs, encoder, settings)
    return EmbeddedSystem(app, store, jobs, encoder, selection, worker)


def _requeue_unfinished(store, jobs, data_dir: Path) -> None:  # type: ignore[no-untyped-def]
    """The in-memory queue dies with the process: scenes left queued/running by a previous run are
    queued again if their upload is still there, else marked failed."""
    from .common.schemas import IngestJob, SceneStatus
    from .common.uploads import upload_path

    for rec in store.list_scenes():
        if rec.status not in (SceneStatus.queued, SceneStatus.running):
            continue
        path = upload_path(data_dir, rec.id)
        if path.exists():
            jobs.submit(IngestJob(scene_id=rec.id, upload_path=str(path)))
        else:
            store.update_scene(
                rec.id, status=SceneStatus.failed, error="server restarted and the upload is gone"
            )


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "serve",
        help="run everything in one process (REST API on --port, local directory store, no Redis)",
        description="The embedded default: ingestion, encoder, selection and the query API in one "
        "process with in-process calls and a local-directory store. Same REST API as `ovsg query`.",
    )
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--data", default=None, help="data directory (default: OVSG_DATA_DIR, ./data)")
    p.add_argument("--model", default=None, help="encoder model (default: OVSG_MODEL)")
    p.add_argument("--device", default=None, help="torch device: auto, cpu, cuda (default: OVSG_DEVICE)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from .common.logs import setup_logging
    from .common.settings import get_settings
    from .common.threads import configure_threads

    settings = get_settings()
    setup_logging(settings.log_level)
    data_dir = Path(args.data or settings.data_dir)
    model = args.model or settings.model
    system = build_embedded(data_dir, model, args.device or settings.device)
    configure_threads()
    log.info("ovsg serve: model %s, data %s, http://%s:%d", model, data_dir, args.host, args.port)
    try:
        uvicorn.run(system.app, host=args.host, port=args.port, log_level="warning")  # type: ignore[arg-type]
    finally:
        system.close()
    return 0
