"""EncoderService: the in-process EncoderAPI (model + dynamic batching + text cache).

``ovsg serve`` passes this object to the other services directly; the gRPC server wraps the same
object, so both paths batch identically.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

from ..common.errors import InvalidInput
from ..common.interfaces import ModelInfo
from . import metrics
from .batcher import Batcher
from .models import ClipOptions, load_model
from .text_cache import TextEmbeddingCache

log = logging.getLogger(__name__)


class EncoderService:
    """Implements ``ovsg.common.interfaces.EncoderAPI``; safe to call from many threads at once.

    ``max_batch`` rows per forward pass, fired early after ``max_wait_ms``; at most ``max_queue`` rows
    waiting before callers get Overloaded. ``precision``: auto (fp32 on CPU, bf16/fp16 on CUDA),
    fp32, bf16, fp16. ``redis_url`` adds a text cache shared by every replica of the model.
    ``options``: the GPU options of a CLIP image tower (``models.ClipOptions``).
    """

    def __init__(
        self,
        model_name: str,
        device: str = "auto",
        max_batch: int = 64,
        max_wait_ms: float = 5.0,
        max_queue: int = 4096,
        *,
        precision: str = "auto",
        text_cache_size: int = 4096,
        redis_url: str | None = None,
        options: ClipOptions | None = None,
    ):
        self._model = load_model(model_name, device=device, precision=precision, options=options)
        self._info = self._model.info()
        self.max_batch = max_batch
        self._images: Batcher[np.ndarray, np.ndarray] = Batcher(
            self._encode_image_batch, len, max_batch, max_wait_ms, max_queue, kind="image"
        )
        self._texts: Batcher[list[str], np.ndarray] = Batcher(
            self._encode_text_batch, len, max_batch, max_wait_ms, max_queue, kind="text"
        )
        self._text_cache = TextEmbeddingCache(model_name, self._info.dim, text_cache_size, redis_url)
        metrics.watch_device_memory(self._info.device)
        log.info("encoder ready: %s", self._info)

    def info(self) -> ModelInfo:
        return self._info

    def encode_images(self, crops: np.ndarray) -> np.ndarray:
        size = self._info.input_size
        if not isinstance(crops, np.ndarray) or crops.dtype != np.uint8 or crops.ndim != 4:
            raise InvalidInput("crops must be a uint8 array of shape (N, S, S, 3)")
        if crops.shape[1:] != (size, size, 3):
            raise InvalidInput(
                f"crops must be {size}x{size} RGB for {self._info.name}, got {crops.shape[1:]}"
            )
        chunks = [crops[i : i + self.max_batch] for i in range(0, len(crops), self.max_batch)]
        return self._gather(self._images, chunks)

    def encode_texts(self, texts: Sequence[str]) -> np.ndarray:
        if isinstance(texts, str):  # a programming error, not a request (edges check requests)
            raise TypeError("texts must be a list of strings, not one string")
        texts = list(texts)
        known = self._text_cache.get_many(texts)
        missing = list(dict.fromkeys(t for t in texts if t not in known))
        if missing:
            chunks = [missing[i : i + self.max_batch] for i in range(0, len(missing), self.max_batch)]
            fresh = dict(zip(missing, self._gather(self._texts, chunks), strict=True))
            self._text_cache.put_many(fresh)
            known.update(fresh)
        out = np.zeros((len(texts), self._info.dim), dtype=np.float32)
        for row, text in enumerate(texts):
            out[row] = known[text]
        return out

    def close(self) -> None:
        self._images.close()
        self._texts.close()
        self._text_cache.close()
        self._model.close()

    def __enter__(self) -> EncoderService:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _gather(self, batcher: Batcher, chunks: list) -> np.ndarray:
        if not chunks:
            return np.zeros((0, self._info.dim), dtype=np.float32)
        return np.concatenate([f.result() for f in batcher.submit_many(chunks)])

    def _encode_image_batch(self, chunks: Sequence[np.ndarray]) -> list[np.ndarray]:
        features = self._model.encode_images(np.concatenate(chunks))
        metrics.ENCODED.labels("image").inc(len(features))
        return np.split(features, np.cumsum([len(c) for c in chunks[:-1]]))

    def _encode_text_batch(self, chunks: Sequence[list[str]]) -> list[np.ndarray]:
        features = self._model.encode_texts([t for chunk in chunks for t in chunk])
        metrics.ENCODED.labels("text").inc(len(features))
        return np.split(features, np.cumsum([len(c) for c in chunks[:-1]]))
