"""One exception hierarchy, mapped once to HTTP status codes and once to gRPC status codes.

Several classes share a gRPC status (FAILED_PRECONDITION: Conflict and ModelUnavailable), so a
server also sends the class's ``code`` in the trailing metadata entry ``ovsg-error``; the client
raises the same class again (``from_grpc_error``). Only ``transient`` errors are worth retrying:
the gRPC channel retries UNAVAILABLE and RESOURCE_EXHAUSTED, the ingestion worker re-queues a scene
that failed with one.
"""

from __future__ import annotations

import grpc


class OvsgError(Exception):
    """Base class. ``code`` is a stable machine-readable string for the JSON error body."""

    http_status = 500
    grpc_status = grpc.StatusCode.INTERNAL
    code = "internal"
    transient = False  # True: the same request may succeed later (retry, re-queue)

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


class SceneNotBegun(Conflict):
    """Selection holds no state for the scene (never begun, or its process restarted since): the
    caller may begin it again and send its views again."""

    code = "scene_not_begun"


class TooLarge(OvsgError):
    """The request is bigger than a limit allows; sending it again will not help."""

    http_status = 413
    grpc_status = grpc.StatusCode.INVALID_ARGUMENT  # not RESOURCE_EXHAUSTED: the channel retries that
    code = "too_large"


class Overloaded(OvsgError):
    """A bounded queue is full; the caller should back off and retry."""

    http_status = 503
    grpc_status = grpc.StatusCode.RESOURCE_EXHAUSTED
    code = "overloaded"
    transient = True


class Unavailable(OvsgError):
    """Another service cannot be reached (yet); the caller may retry."""

    http_status = 503
    grpc_status = grpc.StatusCode.UNAVAILABLE
    code = "unavailable"
    transient = True


class ModelUnavailable(OvsgError):
    """Model weights cannot be found or loaded; the message says what to set."""

    http_status = 503
    grpc_status = grpc.StatusCode.FAILED_PRECONDITION
    code = "model_unavailable"


GRPC_ERROR_KEY = "ovsg-error"  # trailing metadata: the OvsgError class's code


def _subclasses(cls: type[OvsgError]) -> list[type[OvsgError]]:
    return [cls] + [sub for child in cls.__subclasses__() for sub in _subclasses(child)]


def error_class(code: str) -> type[OvsgError]:
    """The class whose ``code`` this is (OvsgError itself for an unknown code)."""
    return next((c for c in _subclasses(OvsgError) if c.code == code), OvsgError)


# For errors that carry no ovsg-error metadata: gRPC's own (deadline, connection) or a foreign server.
_FROM_GRPC_STATUS = {
    grpc.StatusCode.INVALID_ARGUMENT: InvalidInput,
    grpc.StatusCode.NOT_FOUND: NotFound,
    grpc.StatusCode.FAILED_PRECONDITION: Conflict,
    grpc.StatusCode.RESOURCE_EXHAUSTED: Overloaded,
    grpc.StatusCode.UNAVAILABLE: Unavailable,
    grpc.StatusCode.DEADLINE_EXCEEDED: Unavailable,
    grpc.StatusCode.UNAUTHENTICATED: Unauthorized,
}


def from_grpc_error(err: grpc.RpcError) -> OvsgError:
    """Turn a failed call back into the exception the remote side raised."""
    status = err.code() if hasattr(err, "code") else grpc.StatusCode.UNKNOWN
    details = (err.details() if hasattr(err, "details") else None) or str(err)
    trailing = err.trailing_metadata() if hasattr(err, "trailing_metadata") else None
    code = dict(trailing or ()).get(GRPC_ERROR_KEY)
    if code is not None:
        return error_class(code)(details)
    return _FROM_GRPC_STATUS.get(status, OvsgError)(f"{details} (gRPC {status.name})")
