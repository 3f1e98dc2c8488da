"""``ovsg serve``: the whole system in one process (``ovsg.wiring.build_embedded``): the four services
with in-process calls, a directory store instead of Redis, an in-memory job queue instead of the
Redis Stream, and the very REST app ``ovsg query`` serves."""

from __future__ import annotations

import argparse
import logging

from ..common import settings as settings_module

log = logging.getLogger(__name__)

SETTINGS = [
    "host",
    "http_port",
    "data_dir",
    "model",
    "device",
    "precision",
    "torch_threads",
    "api_keys",
    "api_keys_file",
    "public_metrics",
    "public_docs",
    "access_log",
    "max_upload_mb",
    "live_update_s",
    "live_idle_s",
    "live_idle_action",
    "live_view_frames",
    "live_sessions",
    "live_max_request_mb",
    "log_level",
]


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "serve",
        help="run everything in one process (REST API, local directory store, no Redis)",
        description=__doc__,
    )
    settings_module.add_arguments(parser, SETTINGS, aliases={"http_port": "--port", "data_dir": "--data"})
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from .. import runtime, wiring

    settings = settings_module.from_args(args)
    runtime.configure(runtime.Role.serve, settings)
    system = wiring.build_embedded(settings)
    log.info(
        "ovsg serve: model %s, data %s, http://%s:%d",
        settings.model,
        settings.data_dir,
        settings.host,
        settings.http_port,
    )
    try:
        uvicorn.run(
            system.app,  # type: ignore[arg-type]
            host=settings.host,
            port=settings.http_port,
            access_log=settings.access_log,
            log_level="warning",
        )
    finally:
        system.close()
    return 0
