"""``probe-color``: a deterministic colour-histogram "CLIP" for tests (ARCHITECTURE.md, "Probe model").

Pure numpy, no torch, so tests can assert meaning end to end without CLIP weights. The hue and
histogram code is written by hand because the spec fixes every threshold and bin; a library HSV
conversion would add a dependency for five lines of arithmetic.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

from ..common.interfaces import ModelInfo

BINS = ("red", "yellow", "green", "cyan", "blue", "magenta", "none", "unused")
DIM = len(BINS)
NONE_BIN = BINS.index("none")
LOGIT_SCALE = 100.0
INPUT_SIZE = 64
SATURATION_MIN = 0.35
VALUE_MIN = 40
_NEUTRAL_WORDS = {"gray", "grey", "white", "black"}
_WORD = re.compile(r"[a-z]+")


def _normalise(rows: np.ndarray) -> np.ndarray:
    norms = np.linalg.norm(rows, axis=1, keepdims=True)
    return np.divide(rows, norms, out=np.zeros_like(rows), where=norms > 0)


def central_region(crops: np.ndarray) -> np.ndarray:
    """The middle 2/3 of each crop's height and width."""
    height, width = crops.shape[1:3]
    top, left = round(height / 6), round(width / 6)
    return crops[:, top : height - top, left : width - left]


def hue_bins(pixels: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 RGB -> bin index per pixel: nearest of the six hues, or ``none``."""
    rgb = pixels.astype(np.float32)
    value = rgb.max(axis=-1)
    chroma = value - rgb.min(axis=-1)
    saturation = np.divide(chroma, value, out=np.zeros_like(value), where=value > 0)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    safe_chroma = np.where(chroma > 0, chroma, 1.0)
    # Standard HSV hue in sextants (0..6), chosen by which channel is the maximum.
    sextant = np.where(
        value == r,
        ((g - b) / safe_chroma) % 6.0,
        np.where(value == g, (b - r) / safe_chroma + 2.0, (r - g) / safe_chroma + 4.0),
    )
    nearest_hue = np.rint(sextant).astype(np.int64) % 6
    saturated = (saturation >= SATURATION_MIN) & (value >= VALUE_MIN)
    return np.where(saturated, nearest_hue, NONE_BIN)


class ProbeColorModel:
    """Implements the model half of EncoderAPI: (N, 64, 64, 3) uint8 -> (N, 8) and texts -> (N, 8)."""

    name = "probe-color"
    dim = DIM
    input_size = INPUT_SIZE
    logit_scale = LOGIT_SCALE

    def info(self) -> ModelInfo:
        return ModelInfo(self.name, DIM, INPUT_SIZE, LOGIT_SCALE, device="cpu", dtype="float32")

    def encode_images(self, crops: np.ndarray) -> np.ndarray:
        bins = hue_bins(central_region(crops)).reshape(len(crops), -1)
        counts = np.stack([np.bincount(row, minlength=DIM) for row in bins]).astype(np.float32)
        return _normalise(counts)

    def encode_texts(self, texts: Sequence[str]) -> np.ndarray:
        out = np.zeros((len(texts), DIM), dtype=np.float32)
        for row, text in enumerate(texts):
            for word in _WORD.findall(text.lower()):
                if word in _NEUTRAL_WORDS:
                    out[row, NONE_BIN] = 1.0
                elif word in BINS[:NONE_BIN]:
                    out[row, BINS.index(word)] = 1.0
        return _normalise(out)

    def close(self) -> None:
        """Nothing to release (same interface as the CLIP backend)."""
