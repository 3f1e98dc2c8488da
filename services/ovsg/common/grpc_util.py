"""gRPC helpers: channels (round robin, retries, message sizes), the one server scaffolding (health
check, drain on SIGTERM), ndarray <-> Matrix conversion and the OvsgError -> status code mapping."""

from __future__ import annotations

import collections
import functools
import json
import logging
import signal
import threading
from collections.abc import Callable, Sequence
from concurrent import futures
from dataclasses import dataclass
from typing import Any, TypeVar

import grpc
import numpy as np
from grpc_health.v1 import health, health_pb2, health_pb2_grpc

from ..v1 import common_pb2
from .auth import INTERNAL_TOKEN_METADATA, check_token, metadata_value
from .errors import GRPC_ERROR_KEY, InvalidInput, OvsgError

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


def make_channel(
    target: str, token: str | None = None, extra_options: Sequence[tuple[str, Any]] = ()
) -> grpc.Channel:
    """A channel to ``target``; with ``token``, every call carries it as the internal service token."""
    channel = grpc.insecure_channel(target, options=[*CHANNEL_OPTIONS, *extra_options])
    if token is None:
        return channel
    return grpc.intercept_channel(channel, _TokenSender(token))


class _TokenSender(grpc.UnaryUnaryClientInterceptor, grpc.UnaryStreamClientInterceptor):
    """Adds the internal service token to every call's metadata (ovsg's RPCs are all unary
    requests; the health Watch is unary-stream)."""

    def __init__(self, token: str):
        self._entry = (INTERNAL_TOKEN_METADATA, token)

    def _with_token(self, details: grpc.ClientCallDetails) -> grpc.ClientCallDetails:
        return _CallDetails(
            details.method,
            details.timeout,
            [*(details.metadata or ()), self._entry],
            details.credentials,
            getattr(details, "wait_for_ready", None),
            getattr(details, "compression", None),
        )

    def intercept_unary_unary(self, continuation, client_call_details, request):
        return continuation(self._with_token(client_call_details), request)

    def intercept_unary_stream(self, continuation, client_call_details, request):
        return continuation(self._with_token(client_call_details), request)


class _CallDetails(
    collections.namedtuple(
        "_CallDetails", ("method", "timeout", "metadata", "credentials", "wait_for_ready", "compression")
    ),
    grpc.ClientCallDetails,
):
    """grpc.ClientCallDetails is an interface without a constructor; gRPC's own examples build it
    from a namedtuple like this."""


# Checks a call's invocation metadata; raises the OvsgError to answer (Unauthorized) to refuse it.
MetadataCheck = Callable[[Sequence[tuple[str, Any]]], None]
_HEALTH_PREFIX = "/grpc.health.v1.Health/"


class AuthInterceptor(grpc.ServerInterceptor):
    """Refuses every call but the health check (probes carry no credentials) that ``check``
    rejects, with the error's status code, message and ovsg-error code, before its handler runs."""

    def __init__(self, check: MetadataCheck):
        self._check = check

    def intercept_service(self, continuation, handler_call_details):
        if handler_call_details.method.startswith(_HEALTH_PREFIX):
            return continuation(handler_call_details)
        try:
            self._check(handler_call_details.invocation_metadata or ())
        except OvsgError as error:
            handler = continuation(handler_call_details)
            if handler is None:  # an unknown method: gRPC answers UNIMPLEMENTED
                return None
            return _refusing_handler(handler, error)
        return continuation(handler_call_details)


def _refusing_handler(handler: grpc.RpcMethodHandler, error: OvsgError) -> grpc.RpcMethodHandler:
    def refuse(request: Any, context: grpc.ServicerContext) -> Any:
        _abort(context, error)

    if handler.request_streaming:
        return grpc.stream_stream_rpc_method_handler(refuse)
    if handler.response_streaming:
        return grpc.unary_stream_rpc_method_handler(refuse)
    return grpc.unary_unary_rpc_method_handler(refuse)


def token_check(token: str) -> MetadataCheck:
    """The check of the internal services: the call carries ``token``."""

    def check(metadata: Sequence[tuple[str, Any]]) -> None:
        check_token(metadata_value(metadata, INTERNAL_TOKEN_METADATA), token)

    return check


@dataclass(frozen=True)
class ServiceBinding:
    """One gRPC service to put on a server: its generated ``add_*_to_server`` function, the
    servicer object and its full name (for the health check)."""

    add_to_server: Callable[[Any, grpc.Server], None]
    servicer: Any
    name: str


@dataclass(frozen=True)
class ServerOptions:
    """How every ovsg gRPC server treats its connections (``wiring.server_options`` from Settings)."""

    # Each client connection is closed (GOAWAY) after this long, +-10% jitter. Clients then connect
    # again and re-resolve DNS, which is how replicas added under one name get traffic: gRPC
    # re-resolves only when a connection ends. None: connections live forever.
    max_connection_age_s: float | None = None
    # Calls in flight on a connection being closed that way get this long to finish.
    max_connection_age_grace_s: float = 60.0
    # On SIGTERM: health NOT_SERVING, no new calls, calls in flight get this long.
    drain_grace_s: float = 30.0


class GrpcServer:
    """A gRPC server with the standard health check, built by :func:`build_server`; the one
    scaffolding every ovsg gRPC service runs on."""

    def __init__(
        self,
        server: grpc.Server,
        port: int,
        health_servicer: health.HealthServicer,
        name: str,
        drain_grace_s: float = 30.0,
    ):
        self.server, self.port, self.health, self.name = server, port, health_servicer, name
        self.drain_grace_s = drain_grace_s

    def start(self) -> GrpcServer:
        self.server.start()
        log.info("%s serving gRPC on port %d", self.name, self.port)
        return self

    def stop(self, grace_s: float | None = None) -> None:
        """Drain: health says NOT_SERVING, no new calls are taken, calls in flight get ``grace_s``."""
        grace_s = self.drain_grace_s if grace_s is None else grace_s
        log.info("%s stopping: finishing calls in flight (up to %.0f s)", self.name, grace_s)
        self.health.enter_graceful_shutdown()
        self.server.stop(grace_s).wait()

    def serve_until_signal(self, on_started: Callable[[int], None] | None = None) -> None:
        """Start, block until SIGTERM/SIGINT, then :meth:`stop`."""
        stop = threading.Event()
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, lambda *_: stop.set())
        self.start()
        if on_started is not None:
            on_started(self.port)
        while not stop.wait(1.0):  # a timed wait keeps the main thread responsive to signals
            pass
        self.stop()


def build_server(
    address: str,
    services: Sequence[ServiceBinding],
    name: str,
    max_workers: int = 8,
    options: ServerOptions | None = None,
    auth: MetadataCheck | None = None,
) -> GrpcServer:
    """A server (not started) bound to ``address`` ("host:0" picks a free port) with every service
    in ``services`` and the health check SERVING for each of them; with ``auth``, every other call
    must pass that check (:class:`AuthInterceptor`)."""
    options = options or ServerOptions()
    channel_args: list[tuple[str, int]] = [
        ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
        ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
    ]
    if options.max_connection_age_s is not None:
        channel_args += [
            ("grpc.max_connection_age_ms", int(options.max_connection_age_s * 1000)),
            ("grpc.max_connection_age_grace_ms", int(options.max_connection_age_grace_s * 1000)),
        ]
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=max_workers, thread_name_prefix=f"grpc-{name}"),
        options=channel_args,
        interceptors=[AuthInterceptor(auth)] if auth is not None else None,
    )
    for binding in services:
        binding.add_to_server(binding.servicer, server)
    health_servicer = health.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    for service_name in ["", *(b.name for b in services)]:
        health_servicer.set(service_name, health_pb2.HealthCheckResponse.SERVING)
    port = server.add_insecure_port(address)
    if port == 0:
        raise OSError(f"could not bind gRPC server to {address}")
    return GrpcServer(server, port, health_servicer, name, options.drain_grace_s)


def grpc_address(host: str, port: int) -> str:
    """host:port with an IPv6 literal bracketed, as gRPC expects."""
    return f"[{host}]:{port}" if ":" in host and not host.startswith("[") else f"{host}:{port}"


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


def _abort(context: grpc.ServicerContext, error: OvsgError) -> None:
    context.set_trailing_metadata(((GRPC_ERROR_KEY, error.code),))
    context.abort(error.grpc_status, error.message)


def map_errors(fn: F) -> F:
    """Servicer method decorator: OvsgError and ValueError leave as gRPC status codes."""

    @functools.wraps(fn)
    def wrapper(self: Any, request: Any, context: grpc.ServicerContext) -> Any:
        try:
            return fn(self, request, context)
        except OvsgError as e:
            _abort(context, e)
        except ValueError as e:
            _abort(context, InvalidInput(str(e)))
        except Exception as e:  # a bug: log it, answer INTERNAL, keep serving
            log.exception("unhandled error in %s", fn.__name__)
            context.abort(grpc.StatusCode.INTERNAL, f"{type(e).__name__}: {e}")

    return wrapper  # type: ignore[return-value]
