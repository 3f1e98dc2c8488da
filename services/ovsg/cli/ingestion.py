"""``ovsg ingestion``: a worker in the Redis Stream consumer group (ovsg:jobs, group "ingestion"):
it builds each uploaded scene and hands crops to the encoder and features to selection. Run several
for throughput; each takes one scene at a time. /healthz and /metrics on health_port."""

from __future__ import annotations

import argparse
import logging
import signal
import threading

from ..common import settings as settings_module

log = logging.getLogger(__name__)

SETTINGS = [
    "redis_url",
    "encoder_addr",
    "selection_addr",
    "data_dir",
    "consumer",
    "health_port",
    "host",
    "encode_batch",
    "encode_in_flight",
    "job_heartbeat_s",
    "job_reclaim_s",
    "job_max_attempts",
    "live_update_s",
    "live_idle_s",
    "live_idle_action",
    "live_view_frames",
    "live_sessions",
    "drain_grace_s",
    "max_upload_mb",
    "grpc_timeout_s",
    "log_level",
]


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "ingestion",
        help="run an ingestion worker (Redis Stream consumer: frames -> cloud -> segments -> crops)",
        description=__doc__,
    )
    settings_module.add_arguments(parser, SETTINGS, aliases={"data_dir": "--data"})
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .. import runtime, wiring
    from ..ingestion.health import serve_health

    settings = settings_module.from_args(args)
    runtime.configure(runtime.Role.ingestion, settings)
    proc = wiring.build_ingestion(settings)
    assert proc.worker is not None and proc.store is not None
    worker, store = proc.worker, proc.store
    if settings.health_port:
        serve_health(settings.health_port, lambda: worker.alive and store.ping(), host=settings.host)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    worker.start()
    for live_worker in proc.live_workers:
        live_worker.start()
    log.info("ingestion worker %s started (redis %s)", worker.consumer, settings.redis_url)
    stop.wait()
    for live_worker in proc.live_workers:  # a live scene goes back on its bus, its frames stay logged
        live_worker.stop(timeout=settings.drain_grace_s)
    worker.stop(timeout=settings.drain_grace_s)  # its scene goes back on the bus for another worker
    if worker.alive:  # still inside a call that would not end: leave the job to a reclaim
        log.warning("worker %s did not stop in time; its job will be reclaimed", worker.consumer)
        return 1
    proc.close()
    return 0
