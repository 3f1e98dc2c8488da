"""``ovsg encoder``: serve one model over gRPC (dynamic batching across callers), print its info, or
fetch its weights into the Hugging Face cache (image build time)."""

from __future__ import annotations

import argparse
from dataclasses import asdict

from ..common import settings as settings_module

SETTINGS = [
    "host",
    "encoder_port",
    "metrics_port",
    "model",
    "device",
    "precision",
    "torch_threads",
    "encoder_max_batch",
    "encoder_compile",
    "encoder_batch_buckets",
    "encoder_channels_last",
    "encoder_sdpa_backend",
    "encoder_max_wait_ms",
    "encoder_max_queue",
    "text_cache_size",
    "text_cache_shared",
    "redis_url",
    "grpc_max_connection_age_s",
    "grpc_max_connection_age_grace_s",
    "drain_grace_s",
    "log_level",
]
ALIASES = {
    "encoder_port": "--port",
    "encoder_max_batch": "--max-batch",
    "encoder_max_wait_ms": "--max-wait-ms",
    "encoder_max_queue": "--max-queue",
    "torch_threads": "--threads",
}


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("encoder", help="CLIP encoder gRPC service", description=__doc__)
    parser.add_argument("--info", action="store_true", help="print model, dim, input size, logit scale, exit")
    parser.add_argument(
        "--fetch-weights",
        action="store_true",
        help="download the model's weights into the Hugging Face cache (HF_HOME), print the path, exit",
    )
    settings_module.add_arguments(parser, SETTINGS, aliases=ALIASES)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .. import runtime, wiring

    settings = settings_module.from_args(args)
    runtime.configure(runtime.Role.encoder, settings)
    # A model that cannot load raises ModelUnavailable; ovsg.cli.main prints its message.
    if args.fetch_weights:
        from ..encoder.models import fetch_weights

        print(fetch_weights(settings.model))
        return 0
    if args.info:
        service = wiring.encoder_service(settings)
        for key, value in asdict(service.info()).items():
            print(f"{key}: {value}")
        service.close()
        return 0
    proc = wiring.build_encoder(settings)
    assert proc.server is not None
    metrics_port = _start_metrics(settings.metrics_port)

    def announce(port: int) -> None:
        # One machine-readable line on stdout: supervisors and tests read the bound ports from it.
        print(f"ovsg-encoder listening port={port} metrics_port={metrics_port or ''}", flush=True)

    try:
        proc.server.serve_until_signal(on_started=announce)
    finally:
        proc.close()
    return 0


def _start_metrics(port: int | None) -> int | None:
    if port is None:
        return None
    from prometheus_client import start_http_server

    server, _thread = start_http_server(port)
    return int(server.server_port)
