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
    "max_upload_mb",
    "scene_cache_size",
    "grpc_timeout_s",
    "log_level",
]


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser(
        "query",
        help="REST API and gRPC Query service over Redis (distributed mode)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    settings_module.add_arguments(parser, SETTINGS, aliases={"http_port": "--port", "data_dir": "--data"})
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from .. import runtime, wiring

    settings = settings_module.from_args(args)
    runtime.configure(runtime.Role.query, settings)
    proc = wiring.build_query(settings)
    assert proc.app is not None and proc.grpc is not None
    proc.grpc.start()  # serves from its own thread pool
    log.info("ovsg query: REST on %s:%d, gRPC on port %d", settings.host, settings.http_port, proc.grpc.port)
    try:
        uvicorn.run(
            proc.app,
            host=settings.host,
            port=settings.http_port,
            workers=1,
            log_level=settings.log_level.lower(),
        )
    finally:
        proc.grpc.stop(grace_s=5)
        proc.close()
    return 0
