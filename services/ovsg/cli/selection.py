"""``ovsg selection``: per-view entropy, per-object view selection and labelling; writes each
scene's object nodes and feature matrix to Redis. gRPC on selection_port."""

from __future__ import annotations

import argparse

from ..common import settings as settings_module

SETTINGS = [
    "host",
    "selection_port",
    "redis_url",
    "encoder_addr",
    "prompt_template",
    "selection_idle_s",
    "grpc_timeout_s",
    "grpc_max_connection_age_s",
    "grpc_max_connection_age_grace_s",
    "drain_grace_s",
    "log_level",
]


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("selection", help="run the selection service (gRPC)", description=__doc__)
    settings_module.add_arguments(parser, SETTINGS, aliases={"selection_port": "--port"})
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .. import runtime, wiring

    settings = settings_module.from_args(args)
    runtime.configure(runtime.Role.selection, settings)
    proc = wiring.build_selection(settings)
    assert proc.server is not None
    try:
        proc.server.serve_until_signal()
    finally:
        proc.close()
    return 0
