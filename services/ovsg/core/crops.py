"""Crops in bulk: boxes cut from a frame and resized to the encoder's input size with torch's
uint8 channels-last bilinear kernel with antialiasing (``F.interpolate(..., antialias=True)``):
no float copy of the frame, no per-crop PIL round trip, proper area filtering for large boxes.
Measured here (2 threads, 640x480 frame, 224 px output): ~1,650 crops/s for large boxes, faster
for small ones, versus ~175 crops/s for roi_align with adaptive sampling."""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image


def integer_boxes(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    """Round x0 y0 x1 y1 boxes outwards to whole pixels inside the image, at least 1 px wide."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    x0 = np.clip(np.floor(b[:, 0]), 0, width - 1)
    y0 = np.clip(np.floor(b[:, 1]), 0, height - 1)
    x1 = np.clip(np.ceil(b[:, 2]), x0 + 1, width)
    y1 = np.clip(np.ceil(b[:, 3]), y0 + 1, height)
    return np.stack([x0, y0, x1, y1], axis=1).astype(np.int64)


def crop_and_resize(image: np.ndarray, boxes: np.ndarray, size: int) -> np.ndarray:
    """(H, W, 3) uint8 and (K, 4) x0 y0 x1 y1 boxes (pixels) -> (K, size, size, 3) uint8."""
    h, w = image.shape[:2]
    ib = integer_boxes(boxes, w, h)
    if len(ib) == 0:
        return np.zeros((0, size, size, 3), dtype=np.uint8)
    # An NHWC array seen as NCHW is exactly torch's channels_last layout: no copy.
    image = np.ascontiguousarray(image)
    if not image.flags.writeable:  # decoded images are often read-only; torch wants writable memory
        image = image.copy()
    frame = torch.from_numpy(image).permute(2, 0, 1)[None]
    crops = [
        F.interpolate(frame[:, :, y0:y1, x0:x1], size=(size, size), mode="bilinear", antialias=True)
        for x0, y0, x1, y1 in ib.tolist()
    ]
    return torch.cat(crops).permute(0, 2, 3, 1).contiguous().numpy()


def thumbnail_jpeg(image: np.ndarray, box: np.ndarray | Sequence[float], max_side: int = 256) -> bytes:
    """The selected view's crop at source resolution (downscaled to max_side), JPEG-encoded."""
    h, w = image.shape[:2]
    x0, y0, x1, y1 = integer_boxes(np.asarray(box), w, h)[0].tolist()
    crop = Image.fromarray(np.ascontiguousarray(image[y0:y1, x0:x1]))
    crop.thumbnail((max_side, max_side))
    buf = io.BytesIO()
    crop.save(buf, format="JPEG", quality=90)
    return buf.getvalue()
