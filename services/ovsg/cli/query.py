"""``ovsg query``: the REST API and the gRPC Query service of a distributed deployment.

Scenes live in Redis (redis_url), jobs go to its stream, text is embedded by the encoder service
(encoder_addr). REST and gRPC share one scene cache.
"""

from __future__ import annotations

import argparse
import logging

from ..common import settings as settings_module

log = logging.getLogger(__name__)

SETTINGS = [
    "host",
    "http_port",
    "grpc_port",
    "redis_url",
    "encoder_addr",
    "data_dir",
    "api_keys",
    "api_keys_file",
    "public_metrics",
    "public_docs",
    "max_upload_mb",
    "live_max_request_mb",
    "scene_cache_size",
    "text_cache_size",
    "workers",
    "access_log",
    "grpc_timeout_s",
    "grpc_max_connection_age_s",
    "grpc_max_connection_age_grace_s",
    "drain_grace_s",
    "log_level",
]


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "query",
        help="REST API and gRPC Query service over Redis (distributed mode)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    settings_module.add_arguments(parser, SETTINGS, aliases={"http_port": "--port", "data_dir": "--data"})
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import os

    import uvicorn

    from .. import runtime, wiring

    settings = settings_module.from_args(args)
    runtime.configure(runtime.Role.query, settings)
    # One process per CPU by default: a query is ~0.1 ms of numpy and the rest is Python serving
    # HTTP, which one process (one GIL) runs on one core (issue 14: 1 worker 540 req/s on 2 cores).
    workers = settings.workers or runtime.usable_cpus()
    os.environ[wiring.QUERY_WORKER_SETTINGS] = settings.model_dump_json()
    log.info(
        "ovsg query: %d worker(s), REST on %s:%d, gRPC on port %d",
        workers,
        settings.host,
        settings.http_port,
        settings.grpc_port,
    )
    uvicorn.run(
        "ovsg.wiring:query_worker_app",
        factory=True,
        host=settings.host,
        port=settings.http_port,
        workers=workers,
        access_log=settings.access_log,
        log_level=settings.log_level.lower(),
    )
    return 0
