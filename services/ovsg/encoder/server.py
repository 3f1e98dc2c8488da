"""gRPC front of an EncoderService: request validation, Matrix conversion, status codes."""

from __future__ import annotations

import logging

import grpc
import numpy as np

from ..common import grpc_util
from ..common.errors import InvalidInput
from ..common.limits import check_texts
from ..v1 import common_pb2, encoder_pb2, encoder_pb2_grpc
from .service import EncoderService

log = logging.getLogger(__name__)

SERVICE_NAME = encoder_pb2.DESCRIPTOR.services_by_name["Encoder"].full_name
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
        return grpc_util.to_matrix(self._service.encode_texts(check_texts(request.texts)))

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


def binding(service: EncoderService) -> grpc_util.ServiceBinding:
    return grpc_util.ServiceBinding(
        encoder_pb2_grpc.add_EncoderServicer_to_server, EncoderServicer(service), SERVICE_NAME
    )


def create_server(
    service: EncoderService,
    address: str,
    options: grpc_util.ServerOptions | None = None,
    token: str | None = None,
) -> grpc_util.GrpcServer:
    """The encoder server (not started) on ``address`` ("host:0" picks a free port); with ``token``
    every call but the health check must carry it (OVSG_INTERNAL_TOKEN)."""
    name = f"encoder {service.info().name}"
    auth = grpc_util.token_check(token) if token else None
    return grpc_util.build_server(address, [binding(service)], name, HANDLER_THREADS, options, auth)
