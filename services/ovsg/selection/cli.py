"""``ovsg selection``: run the selection gRPC service against a Redis store and a remote encoder."""

from __future__ import annotations

import argparse

from ..common.prompts import DEFAULT_TEMPLATE
from ..common.settings import get_settings

DEFAULT_PORT = 50052


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser(
        "selection",
        help="run the selection service (gRPC)",
        description="Per-view entropy, per-object view selection and labelling; writes object nodes "
        "and the feature matrix of each scene to Redis.",
    )
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"gRPC port (default {DEFAULT_PORT})")
    parser.add_argument("--encoder", default=None, help="encoder gRPC target (default: OVSG_ENCODER_ADDR)")
    parser.add_argument("--redis", default=None, help="store URL (default: OVSG_REDIS_URL)")
    parser.add_argument(
        "--prompt-template",
        default=DEFAULT_TEMPLATE,
        help="text sent to the encoder for a label, e.g. 'a photo of a {}' (default: the label itself)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # Imported here so that `ovsg --help` does not pay for gRPC channels and Redis clients.
    from ..common.encoder_client import EncoderClient
    from ..common.logs import setup_logging
    from ..common.store import RedisStore
    from ..common.threads import configure_threads
    from .server import serve

    settings = get_settings()
    setup_logging(settings.log_level)
    configure_threads(blas_threads=1)  # small products, many requests at once: parallel across calls
    store = RedisStore(args.redis or settings.redis_url)
    encoder = EncoderClient(args.encoder or settings.encoder_addr)
    try:
        serve(store, encoder, f"[::]:{args.port}", prompt_template=args.prompt_template)
    finally:
        store.close()
    return 0
