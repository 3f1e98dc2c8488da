"""gRPC front of an EncoderService: request validation, Matrix conversion, status codes."""

from __future__ import annotations

import logging
from collections.abc import Callable

import grpc
import numpy as np
from grpc_health.v1 import health

from ..common import grpc_util
from ..common.errors import InvalidInput
from ..v1 import common_pb2, encoder_pb2, encoder_pb2_grpc
from .service import EncoderService

log = logging.getLogger(__name__)

SERVICE_NAME = encoder_pb2.DESCRIPTOR.services_by_name["Encoder"].full_name
MAX_TEXTS_PER_REQUEST = 4096
# Handler threads block on their batch's future; enough of them lets many callers share one batch.
HANDLER_THREADS = 64


class EncoderServicer(encoder_pb2_grpc.EncoderServicer):
    def __init__(self, service: EncoderService):
        self._service = service

    def _crops(self, request: encoder_pb2.EncodeImagesRequest) -> np.ndarray:
        size = self._service.info().input_size
        if (request.height, request.width) != (size, size):
            raise InvalidInput(
                f"crops must be {size}x{size} (the model's input size), got {request.height}x{request.width}"
            )
        expected = request.count * request.height * request.width * 3
        if len(request.pixels) != expected:
            raise InvalidInput(
                f"pixels must hold count*height*width*3 = {expected} bytes, got {len(request.pixels)}"
            )
        return np.frombuffer(request.pixels, dtype=np.uint8).reshape(request.count, size, size, 3)

    @grpc_util.map_errors
    def EncodeImages(
        self, request: encoder_pb2.EncodeImagesRequest, context: grpc.ServicerContext
    ) -> common_pb2.Matrix:
        return grpc_util.to_matrix(self._service.encode_images(self._crops(request)))

    @grpc_util.map_errors
    def EncodeTexts(
        self, request: encoder_pb2.EncodeTextsRequest, context: grpc.ServicerContext
    ) -> common_pb2.Matrix:
        if len(request.texts) > MAX_TEXTS_PER_REQUEST:
            raise InvalidInput(f"at most {MAX_TEXTS_PER_REQUEST} texts per request, got {len(request.texts)}")
        return grpc_util.to_matrix(self._service.encode_texts(list(request.texts)))

    @grpc_util.map_errors
    def GetModelInfo(
        self, request: encoder_pb2.ModelInfoRequest, context: grpc.ServicerContext
    ) -> encoder_pb2.ModelInfo:
        info = self._service.info()
        return encoder_pb2.ModelInfo(
            name=info.name,
            dim=info.dim,
            input_size=info.input_size,
            logit_scale=info.logit_scale,
            device=info.device,
            dtype=info.dtype,
        )


def _build(service: EncoderService, address: str) -> tuple[grpc.Server, int, health.HealthServicer]:
    servicer = EncoderServicer(service)
    return grpc_util.create_server(
        address,
        lambda s: encoder_pb2_grpc.add_EncoderServicer_to_server(servicer, s),
        [SERVICE_NAME],
        max_workers=HANDLER_THREADS,
    )


def create_server(service: EncoderService, address: str) -> tuple[grpc.Server, int]:
    """Build (not start) the encoder server on ``address`` ("host:0" picks a free port)."""
    server, port, _health = _build(service, address)
    return server, port


def serve(
    service: EncoderService,
    address: str,
    grace_s: float = 10.0,
    on_started: Callable[[int], None] | None = None,
) -> None:
    """Serve until SIGTERM/SIGINT, then stop taking calls and let running ones finish (``grace_s``)."""
    server, port, health_servicer = _build(service, address)
    name = f"encoder {service.info().name}"
    grpc_util.serve_until_signal(server, health_servicer, name, port, grace_s, on_started)
    service.close()
