"""``ovsg query``: the REST API and the gRPC Query service of a distributed deployment.

Scenes live in Redis (OVSG_REDIS_URL), jobs go to its stream, text is embedded by the encoder
service (OVSG_ENCODER_ADDR). Handlers import their dependencies lazily so `ovsg --help` is fast.
"""

from __future__ import annotations

import argparse
import logging

log = logging.getLogger(__name__)

DEFAULT_PORT = 8080
DEFAULT_GRPC_PORT = 50053


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser(
        "query",
        help="REST API and gRPC Query service over Redis (distributed mode)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help="REST port")
    parser.add_argument("--grpc-port", type=int, default=DEFAULT_GRPC_PORT, help="gRPC Query port")
    parser.add_argument("--host", default="0.0.0.0", help="address both servers bind")
    parser.set_defaults(func=run)


def grpc_address(host: str, port: int) -> str:
    """host:port with an IPv6 literal bracketed, as gRPC expects."""
    return f"[{host}]:{port}" if ":" in host and not host.startswith("[") else f"{host}:{port}"


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from ..common.encoder_client import EncoderClient
    from ..common.jobs import RedisJobQueue
    from ..common.logs import setup_logging
    from ..common.settings import get_settings
    from ..common.store import RedisStore
    from ..common.threads import configure_threads
    from .app import create_app
    from .grpc_server import create_server
    from .scene_cache import SceneCache
    from .search import Searcher

    settings = get_settings()
    setup_logging(settings.log_level)
    configure_threads()  # one BLAS thread: see ovsg.common.threads
    store = RedisStore(settings.redis_url)
    jobs = RedisJobQueue(settings.redis_url)
    encoder = EncoderClient(settings.encoder_addr)
    searcher = Searcher(SceneCache(store), encoder)  # one cache for REST and gRPC
    app = create_app(store, jobs, encoder, settings, searcher=searcher)
    grpc_server, grpc_port = create_server(searcher, grpc_address(args.host, args.grpc_port))
    grpc_server.start()  # serves from its own thread pool
    log.info("ovsg query: REST on %s:%d, gRPC on port %d", args.host, args.port, grpc_port)
    try:
        uvicorn.run(app, host=args.host, port=args.port, workers=1, log_level=settings.log_level.lower())
    finally:
        grpc_server.stop(grace=5).wait()
        encoder.close()
        jobs.close()
        store.close()
    return 0
