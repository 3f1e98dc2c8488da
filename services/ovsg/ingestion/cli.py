"""``ovsg ingestion``: a worker in the Redis Stream consumer group, with /healthz and /metrics."""

from __future__ import annotations

import argparse
import logging
import signal
import threading


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "ingestion",
        help="run an ingestion worker (Redis Stream consumer: frames -> cloud -> segments -> crops)",
        description="Consume upload jobs from the Redis Stream ovsg:jobs (consumer group 'ingestion'), "
        "build each scene and hand crops to the encoder and features to selection. Run several for "
        "throughput; each takes one scene at a time.",
    )
    p.add_argument("--redis", default=None, help="store and job bus (default: OVSG_REDIS_URL)")
    p.add_argument("--encoder", default=None, help="encoder gRPC target (default: OVSG_ENCODER_ADDR)")
    p.add_argument("--selection", default=None, help="selection gRPC target (default: OVSG_SELECTION_ADDR)")
    p.add_argument("--data", default=None, help="blob volume with uploads (default: OVSG_DATA_DIR)")
    p.add_argument("--consumer", default=None, help="consumer name in the group (default: host-pid)")
    p.add_argument("--http-port", type=int, default=9100, help="port for /healthz and /metrics (0: off)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..common.encoder_client import EncoderClient
    from ..common.jobs import RedisJobQueue
    from ..common.logs import setup_logging
    from ..common.selection_client import SelectionClient
    from ..common.settings import get_settings
    from ..common.store import RedisStore
    from ..common.threads import configure_threads
    from .health import serve_health
    from .pipeline import ScenePipeline
    from .worker import IngestionWorker

    settings = get_settings()
    setup_logging(settings.log_level)
    # torch only cuts crops here: many small kernels, which a second intra-op thread slows down
    # (measured: 2,614 crops/s on one thread vs 501 on two while another process used a core).
    configure_threads(torch_threads=1)
    redis_url = args.redis or settings.redis_url
    data_dir = Path(args.data or settings.data_dir)
    store = RedisStore(redis_url)
    jobs = RedisJobQueue(redis_url)
    encoder = EncoderClient(args.encoder or settings.encoder_addr)
    selection = SelectionClient(args.selection or settings.selection_addr)
    pipeline = ScenePipeline(
        store,
        encoder,
        selection,
        data_dir / "scratch",
        settings.max_unpacked_bytes,
    )
    worker = IngestionWorker(store, jobs, pipeline, consumer=args.consumer)
    if args.http_port:
        serve_health(args.http_port, lambda: worker.alive and store.ping())
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    worker.start()
    logging.getLogger(__name__).info("ingestion worker started (redis %s)", redis_url)
    stop.wait()
    worker.stop()
    return 0
