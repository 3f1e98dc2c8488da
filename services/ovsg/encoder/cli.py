"""``ovsg encoder``: serve one model over gRPC, print its info, or fetch its weights."""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import asdict

from ..common.settings import get_settings

DEFAULT_PORT = 50051


def add_arguments(parser: argparse.ArgumentParser) -> None:
    settings = get_settings()
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help="gRPC port (0 picks a free one)")
    parser.add_argument("--host", default="[::]", help="address to bind")
    parser.add_argument(
        "--model",
        default=settings.model,
        help="ARCH:TAG (offline from the HF cache), ARCH:/path/to/checkpoint, random:ARCH or probe-color "
        "(default OVSG_MODEL)",
    )
    parser.add_argument(
        "--device", default=settings.device, help="auto, cpu, cuda, cuda:N (default OVSG_DEVICE)"
    )
    parser.add_argument(
        "--precision",
        default="auto",
        choices=["auto", "fp32", "bf16", "fp16"],
        help="auto: fp32 on CPU, bf16 (or fp16) on CUDA; bf16 pays off on CPUs with AMX",
    )
    parser.add_argument("--max-batch", type=int, default=64, help="rows per forward pass")
    parser.add_argument("--max-wait-ms", type=float, default=5.0, help="how long a batch waits to fill up")
    parser.add_argument("--max-queue", type=int, default=4096, help="rows waiting before RESOURCE_EXHAUSTED")
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch intra-op threads (default: OMP_NUM_THREADS, else all CPUs)",
    )
    parser.add_argument(
        "--text-cache-size", type=int, default=4096, help="in-process text embedding LRU size"
    )
    parser.add_argument(
        "--redis-url", default=None, help="share the text cache across replicas via this Redis"
    )
    parser.add_argument("--metrics-port", type=int, default=None, help="serve Prometheus /metrics here (off)")
    parser.add_argument("--info", action="store_true", help="print model, dim, input size, logit scale, exit")
    parser.add_argument(
        "--fetch-weights", action="store_true", help="download the model's weights into the HF cache, exit"
    )


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser("encoder", help="CLIP encoder gRPC service", description=__doc__)
    add_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=get_settings().log_level,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    # Imported here so that `ovsg --help` does not load the model stack.
    from .models import fetch_weights
    from .server import serve
    from .service import EncoderService

    # A model that cannot load raises ModelUnavailable; ovsg.cli.main prints its message.
    if args.fetch_weights:
        print(fetch_weights(args.model))
        return 0
    service = EncoderService(
        args.model,
        device=args.device,
        max_batch=args.max_batch,
        max_wait_ms=args.max_wait_ms,
        max_queue=args.max_queue,
        precision=args.precision,
        num_threads=args.threads,
        text_cache_size=args.text_cache_size,
        redis_url=args.redis_url,
    )
    if args.info:
        for key, value in asdict(service.info()).items():
            print(f"{key}: {value}")
        service.close()
        return 0
    metrics_port = _start_metrics(args.metrics_port)

    def announce(port: int) -> None:
        # One machine-readable line on stdout: supervisors and tests read the bound ports from it.
        print(f"ovsg-encoder listening port={port} metrics_port={metrics_port or ''}", flush=True)

    serve(service, f"{args.host}:{args.port}", on_started=announce)
    return 0


def _start_metrics(port: int | None) -> int | None:
    if port is None:
        return None
    from prometheus_client import start_http_server

    server, _thread = start_http_server(port)
    return int(server.server_port)
