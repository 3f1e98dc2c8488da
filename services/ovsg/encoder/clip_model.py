"""An open_clip model on one torch device: uint8 crops and prompts in, L2-normalised float32 rows out.

Preprocessing runs on the model's device as tensor ops (uint8 -> float -> mean/std), not PIL per
image: crops already arrive at the model's input size, so only the normalisation is left to do.

``ClipOptions`` are the GPU speed-ups of the image tower (docs/encoder.md, "GPU options"):
torch.compile with batches padded to fixed buckets (one compiled graph per bucket, never a
recompile for a new batch size; "reduce-overhead" replays them as CUDA graphs), channels-last
memory for the patch convolution, and a chosen scaled-dot-product attention kernel. All are off by
default; none was measured to help on a CPU.
"""

from __future__ import annotations

import bisect
import contextlib
import logging
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import Any, cast

import numpy as np
import torch
import torch.nn.functional as F

from ..common.errors import ModelUnavailable
from ..common.interfaces import ModelInfo
from .models import ClipOptions

log = logging.getLogger(__name__)

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


def bucket_chunks(n: int, buckets: Sequence[int]) -> list[tuple[int, int, int]]:
    """Split ``n`` rows into (start, stop, padded size) chunks: each chunk is at most the largest
    bucket and padded to the smallest bucket that holds it."""
    out = []
    for start in range(0, n, buckets[-1]):
        stop = min(start + buckets[-1], n)
        out.append((start, stop, buckets[bisect.bisect_left(buckets, stop - start)]))
    return out


_SDPA = {
    "flash": "FLASH_ATTENTION",
    "efficient": "EFFICIENT_ATTENTION",
    "cudnn": "CUDNN_ATTENTION",
    "math": "MATH",
}


def resolve_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    resolved = torch.device(device)
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise ModelUnavailable(f"device {device!r} requested but CUDA is not available; use --device cpu")
    return resolved


def resolve_precision(precision: str, device: torch.device) -> str:
    """``auto``: half precision on CUDA (bf16 where the GPU has it), fp32 on CPU."""
    if precision == "auto":
        if device.type != "cuda":
            return "fp32"
        return "bf16" if torch.cuda.is_bf16_supported() else "fp16"
    if precision not in DTYPES:
        raise ModelUnavailable(f"unknown precision {precision!r}; use one of auto, {', '.join(DTYPES)}")
    return precision


class ClipModel:
    """Wraps an fp32 open_clip model built on the CPU; moves and casts it to ``device``/``precision``."""

    def __init__(
        self,
        name: str,
        model: torch.nn.Module,
        tokenizer: Callable[[Sequence[str]], torch.Tensor],
        dim: int,
        device: torch.device,
        precision: str,
        options: ClipOptions | None = None,
    ):
        import open_clip

        preprocess = open_clip.get_model_preprocess_cfg(model)
        size = preprocess["size"]
        height, width = (size, size) if isinstance(size, int) else size
        if height != width:
            raise ModelUnavailable(f"{name}: only square image inputs are supported, model wants {size}")
        self.name = name
        self.dim = dim
        self.input_size = int(height)
        # exp() of the learned temperature, read before any cast to half precision.
        self.logit_scale = float(torch.as_tensor(model.logit_scale).detach().float().exp())
        self.device = device
        self._dtype = DTYPES[precision]
        # Any: open_clip's model classes share encode_image/encode_text but no base type declaring them.
        self._model: Any = model.to(device=device, dtype=self._dtype).eval()
        self.options = options or ClipOptions()
        if self.options.channels_last:
            self._model.visual.to(memory_format=torch.channels_last)
        tower = cast(Callable[[torch.Tensor], torch.Tensor], self._model.encode_image)
        if self.options.compile != "off":
            # Fixed shapes (the buckets): dynamic=False compiles one specialised graph per bucket.
            tower = torch.compile(tower, mode=self.options.compile, dynamic=False)
        self._encode_image = tower
        self._tokenizer = tokenizer
        # (x / 255 - mean) / std folded into one fused multiply-add per channel, done in the model's
        # dtype: uint8 values are exact in bf16/fp16, and no fp32 copy of the batch is materialised.
        std = torch.tensor(preprocess["std"], dtype=torch.float64).view(1, 3, 1, 1)
        mean = torch.tensor(preprocess["mean"], dtype=torch.float64).view(1, 3, 1, 1)
        self._scale = (1.0 / (255.0 * std)).to(device=device, dtype=self._dtype)
        self._shift = (-mean / std).to(device=device, dtype=self._dtype)
        # The image and text batchers run on separate threads; one forward pass at a time per device.
        self._lock = threading.Lock()

    def info(self) -> ModelInfo:
        dtype = str(self._dtype).removeprefix("torch.")
        return ModelInfo(
            self.name, self.dim, self.input_size, self.logit_scale, device=str(self.device), dtype=dtype
        )

    def _to_device(self, tensor: torch.Tensor) -> torch.Tensor:
        if self.device.type == "cuda":
            # Page-locked host memory lets the copy run asynchronously with respect to the host.
            return tensor.pin_memory().to(self.device, non_blocking=True)
        return tensor.to(self.device)

    def _finish(self, features: torch.Tensor) -> np.ndarray:
        return F.normalize(features.float(), dim=-1).cpu().numpy()

    def encode_images(self, crops: np.ndarray) -> np.ndarray:
        if len(crops) == 0:
            return np.zeros((0, self.dim), dtype=np.float32)
        if not self.options.buckets:
            return self._encode_pixels(crops)
        # Padded to a bucket with black crops; each row's feature does not depend on the others.
        out = []
        for start, stop, size in bucket_chunks(len(crops), self.options.buckets):
            chunk = crops[start:stop]
            if size > len(chunk):
                chunk = np.concatenate([chunk, np.zeros((size - len(chunk), *chunk.shape[1:]), chunk.dtype)])
            out.append(self._encode_pixels(chunk)[: stop - start])
        return np.concatenate(out)

    def _encode_pixels(self, crops: np.ndarray) -> np.ndarray:
        pixels = self._to_device(torch.from_numpy(np.ascontiguousarray(crops)))
        with self._lock, torch.inference_mode(), self._attention_kernel():
            images = torch.addcmul(self._shift, pixels.permute(0, 3, 1, 2).to(self._dtype), self._scale)
            if self.options.channels_last:
                images = images.contiguous(memory_format=torch.channels_last)
            return self._finish(self._encode_image(images))

    @contextlib.contextmanager
    def _attention_kernel(self) -> Iterator[None]:
        if self.options.sdpa_backend == "auto":
            yield
            return
        from torch.nn.attention import SDPBackend, sdpa_kernel

        with sdpa_kernel(getattr(SDPBackend, _SDPA[self.options.sdpa_backend])):
            yield

    def encode_texts(self, texts: Sequence[str]) -> np.ndarray:
        if len(texts) == 0:
            return np.zeros((0, self.dim), dtype=np.float32)
        tokens = self._to_device(self._tokenizer(list(texts)))
        with self._lock, torch.inference_mode():
            return self._finish(self._model.encode_text(tokens))

    def close(self) -> None:
        del self._model
        if self.device.type == "cuda":
            torch.cuda.empty_cache()
