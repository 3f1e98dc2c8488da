"""One exception hierarchy, mapped once to HTTP status codes and once to gRPC status codes."""

from __future__ import annotations

import grpc


class OvsgError(Exception):
    """Base class. ``code`` is a stable machine-readable string for the JSON error body."""

    http_status = 500
    grpc_status = grpc.StatusCode.INTERNAL
    code = "internal"

    def __init__(self, message: str):
        super().__init__(message)
        self.message = message


class InvalidInput(OvsgError):
    """Something the client sent is malformed (bad archive, bad pose row, bad parameter...)."""

    http_status = 400
    grpc_status = grpc.StatusCode.INVALID_ARGUMENT
    code = "invalid_input"


class Unauthorized(OvsgError):
    http_status = 401
    grpc_status = grpc.StatusCode.UNAUTHENTICATED
    code = "unauthorized"


class NotFound(OvsgError):
    http_status = 404
    grpc_status = grpc.StatusCode.NOT_FOUND
    code = "not_found"


class Conflict(OvsgError):
    """The resource exists but is not in a state that allows the request (e.g. scene not ready)."""

    http_status = 409
    grpc_status = grpc.StatusCode.FAILED_PRECONDITION
    code = "conflict"


class TooLarge(OvsgError):
    http_status = 413
    grpc_status = grpc.StatusCode.RESOURCE_EXHAUSTED
    code = "too_large"


class Overloaded(OvsgError):
    """A bounded queue is full; the caller should back off and retry."""

    http_status = 503
    grpc_status = grpc.StatusCode.RESOURCE_EXHAUSTED
    code = "overloaded"


class Unavailable(OvsgError):
    http_status = 503
    grpc_status = grpc.StatusCode.UNAVAILABLE
    code = "unavailable"


class ModelUnavailable(OvsgError):
    """Model weights cannot be found or loaded; the message says what to set."""

    http_status = 503
    grpc_status = grpc.StatusCode.FAILED_PRECONDITION
    code = "model_unavailable"


_FROM_GRPC = {
    grpc.StatusCode.INVALID_ARGUMENT: InvalidInput,
    grpc.StatusCode.NOT_FOUND: NotFound,
    grpc.StatusCode.FAILED_PRECONDITION: Conflict,
    grpc.StatusCode.RESOURCE_EXHAUSTED: Overloaded,
    grpc.StatusCode.UNAVAILABLE: Unavailable,
    grpc.StatusCode.DEADLINE_EXCEEDED: Unavailable,
    grpc.StatusCode.UNAUTHENTICATED: Unauthorized,
}


def from_grpc_error(err: grpc.RpcError) -> OvsgError:
    """Turn a failed call back into the exception the remote side raised (best effort)."""
    status = err.code() if hasattr(err, "code") else grpc.StatusCode.UNKNOWN
    details = err.details() if hasattr(err, "details") else str(err)
    cls = _FROM_GRPC.get(status, OvsgError)
    return cls(f"{details} (gRPC {status.name})")
