"""gRPC helpers: channels (round robin, retries, message sizes), servers with the standard health
check, ndarray <-> Matrix conversion and the OvsgError -> status code mapping."""

from __future__ import annotations

import functools
import json
import logging
import signal
import threading
from collections.abc import Callable
from concurrent import futures
from typing import Any, TypeVar

import grpc
import numpy as np
from grpc_health.v1 import health, health_pb2, health_pb2_grpc

from ..v1 import common_pb2
from .errors import OvsgError

log = logging.getLogger(__name__)

MAX_MESSAGE_BYTES = 128 * 1024 * 1024

# Client-side load balancing over every address a target resolves to (a DNS name with several A
# records, as docker compose --scale and a Kubernetes headless Service give, or an ipv4: list),
# plus gRPC's own retry with exponential backoff and jitter for overload and lost replicas.
_SERVICE_CONFIG = {
    "loadBalancingConfig": [{"round_robin": {}}],
    "methodConfig": [
        {
            "name": [{}],
            "retryPolicy": {
                "maxAttempts": 5,
                "initialBackoff": "0.1s",
                "maxBackoff": "2s",
                "backoffMultiplier": 2,
                "retryableStatusCodes": ["UNAVAILABLE", "RESOURCE_EXHAUSTED"],
            },
        }
    ],
}

CHANNEL_OPTIONS = [
    ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
    ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
    ("grpc.service_config", json.dumps(_SERVICE_CONFIG)),
    ("grpc.enable_retries", 1),
    # gRPC keeps a copy of each request to retry it, 256 KiB by default; a 32-crop request is
    # several MB, and without room for it a call would not be retried at all.
    ("grpc.per_rpc_retry_buffer_size", MAX_MESSAGE_BYTES),
    # Re-resolve DNS quickly so replicas that come and go are picked up.
    ("grpc.dns_min_time_between_resolutions_ms", 2000),
    ("grpc.initial_reconnect_backoff_ms", 200),
    ("grpc.max_reconnect_backoff_ms", 2000),
]


def make_channel(target: str) -> grpc.Channel:
    return grpc.insecure_channel(target, options=CHANNEL_OPTIONS)


def create_server(
    address: str,
    add_servicers: Callable[[grpc.Server], None],
    service_names: list[str],
    max_workers: int = 8,
) -> tuple[grpc.Server, int, health.HealthServicer]:
    """Build (not start) a server bound to ``address`` (port 0 picks a free one).

    Returns the server, the bound port and the health servicer (already SERVING for every name).
    """
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=max_workers),
        options=[
            ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
            ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
        ],
    )
    add_servicers(server)
    health_servicer = health.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    for name in ["", *service_names]:
        health_servicer.set(name, health_pb2.HealthCheckResponse.SERVING)
    port = server.add_insecure_port(address)
    if port == 0:
        raise OSError(f"could not bind gRPC server to {address}")
    return server, port, health_servicer


def serve_until_signal(
    server: grpc.Server,
    health_servicer: health.HealthServicer,
    name: str,
    port: int,
    grace_s: float = 10.0,
    on_started: Callable[[int], None] | None = None,
) -> None:
    """Start ``server``, block until SIGTERM/SIGINT, then drain: health says NOT_SERVING, no new
    calls are taken and calls in flight get ``grace_s`` to finish."""
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
    server.start()
    log.info("%s serving on port %d", name, port)
    if on_started is not None:
        on_started(port)
    while not stop.wait(1.0):  # a timed wait keeps the main thread responsive to signals
        pass
    log.info("%s stopping: finishing calls in flight (up to %.0f s)", name, grace_s)
    health_servicer.enter_graceful_shutdown()
    server.stop(grace_s).wait()


def check_health(target: str, service: str = "", timeout: float = 2.0) -> bool:
    with make_channel(target) as ch:
        try:
            resp = health_pb2_grpc.HealthStub(ch).Check(
                health_pb2.HealthCheckRequest(service=service), timeout=timeout
            )
        except grpc.RpcError:
            return False
        return resp.status == health_pb2.HealthCheckResponse.SERVING


def to_matrix(m: np.ndarray) -> common_pb2.Matrix:
    m = np.ascontiguousarray(m, dtype="<f4")
    if m.ndim != 2:
        raise ValueError(f"expected a 2-D matrix, got shape {m.shape}")
    return common_pb2.Matrix(rows=m.shape[0], cols=m.shape[1], data=m.tobytes())


def from_matrix(msg: common_pb2.Matrix) -> np.ndarray:
    expected = msg.rows * msg.cols * 4
    if len(msg.data) != expected:
        raise ValueError(f"matrix {msg.rows}x{msg.cols} needs {expected} bytes, got {len(msg.data)}")
    return np.frombuffer(msg.data, dtype="<f4").reshape(msg.rows, msg.cols)


F = TypeVar("F", bound=Callable[..., Any])


def map_errors(fn: F) -> F:
    """Servicer method decorator: OvsgError and ValueError leave as gRPC status codes."""

    @functools.wraps(fn)
    def wrapper(self: Any, request: Any, context: grpc.ServicerContext) -> Any:
        try:
            return fn(self, request, context)
        except OvsgError as e:
            context.abort(e.grpc_status, e.message)
        except ValueError as e:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, str(e))
        except Exception as e:  # a bug: log it, answer INTERNAL, keep serving
            log.exception("unhandled error in %s", fn.__name__)
            context.abort(grpc.StatusCode.INTERNAL, f"{type(e).__name__}: {e}")

    return wrapper  # type: ignore[return-value]
