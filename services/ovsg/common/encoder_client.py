"""EncoderClient: EncoderAPI over gRPC (no torch needed).

One channel to a target that may resolve to several replicas (``ipv4:a:p,b:p`` or ``dns:///name:p``);
the channel balances calls round robin and retries UNAVAILABLE / RESOURCE_EXHAUSTED with jittered
backoff (service config in grpc_util). Big image batches are cut into small requests sent
concurrently, so every replica gets a share and a lost replica costs only its requests' retries.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Sequence

import grpc
import numpy as np

from ..v1 import encoder_pb2, encoder_pb2_grpc
from . import grpc_util
from .errors import InvalidInput, from_grpc_error
from .interfaces import ModelInfo

TEXTS_PER_REQUEST = 256


class EncoderClient:
    """Implements ``ovsg.common.interfaces.EncoderAPI``; thread-safe."""

    def __init__(
        self,
        target: str,
        timeout_s: float = 60.0,
        crops_per_request: int = 32,
        max_in_flight: int = 4,
        wait_for_ready: bool = True,
        token: str | None = None,
    ):
        """``token``: the internal service token the server requires (OVSG_INTERNAL_TOKEN)."""
        self.target = target
        self._timeout_s = timeout_s
        self._crops_per_request = crops_per_request
        self._max_in_flight = max_in_flight
        # Wait (within the deadline) for a replica to come up instead of failing at once.
        self._wait_for_ready = wait_for_ready
        self._channel = grpc_util.make_channel(self.target, token)
        self._stub = encoder_pb2_grpc.EncoderStub(self._channel)
        self._info: ModelInfo | None = None
        self._info_lock = threading.Lock()

    def info(self) -> ModelInfo:
        with self._info_lock:
            if self._info is None:
                try:
                    msg = self._stub.GetModelInfo(
                        encoder_pb2.ModelInfoRequest(),
                        timeout=self._timeout_s,
                        wait_for_ready=self._wait_for_ready,
                    )
                except grpc.RpcError as e:
                    raise from_grpc_error(e) from e
                self._info = ModelInfo(
                    msg.name, msg.dim, msg.input_size, msg.logit_scale, msg.device, msg.dtype
                )
            return self._info

    def encode_images(self, crops: np.ndarray) -> np.ndarray:
        if (
            not isinstance(crops, np.ndarray)
            or crops.dtype != np.uint8
            or crops.ndim != 4
            or crops.shape[3] != 3
        ):
            raise InvalidInput("crops must be a uint8 array of shape (N, S, S, 3)")
        count, height, width = crops.shape[:3]
        requests = [
            encoder_pb2.EncodeImagesRequest(
                count=len(chunk), height=height, width=width, pixels=np.ascontiguousarray(chunk).tobytes()
            )
            for chunk in (
                crops[i : i + self._crops_per_request] for i in range(0, count, self._crops_per_request)
            )
        ]
        return self._call_all(self._stub.EncodeImages, requests)

    def encode_texts(self, texts: Sequence[str]) -> np.ndarray:
        texts = list(texts)
        requests = [
            encoder_pb2.EncodeTextsRequest(texts=texts[i : i + TEXTS_PER_REQUEST])
            for i in range(0, len(texts), TEXTS_PER_REQUEST)
        ]
        return self._call_all(self._stub.EncodeTexts, requests)

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> EncoderClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _call_all(self, method: grpc.UnaryUnaryMultiCallable, requests: list) -> np.ndarray:
        """Send requests with at most ``max_in_flight`` outstanding; results in request order."""
        if not requests:
            return np.zeros((0, self.info().dim), dtype=np.float32)
        in_flight: deque[grpc.Future] = deque()
        results: list[np.ndarray] = []
        try:
            for request in requests:
                in_flight.append(
                    method.future(request, timeout=self._timeout_s, wait_for_ready=self._wait_for_ready)
                )
                if len(in_flight) >= self._max_in_flight:
                    results.append(grpc_util.from_matrix(in_flight.popleft().result()))
            while in_flight:
                results.append(grpc_util.from_matrix(in_flight.popleft().result()))
        except grpc.RpcError as e:
            for future in in_flight:
                future.cancel()
            raise from_grpc_error(e) from e
        return np.concatenate(results)
