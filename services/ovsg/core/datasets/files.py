"""Reading the files RGB-D layouts are made of: images (PIL), depth PNGs, matrices as text.

Every error is an InvalidInput whose message starts with the file's path relative to the dataset
root, so a client can find what to fix.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from ovsg.common.errors import InvalidInput
from ovsg.common.limits import check_image_size

# PIL modes a 16-bit single-channel PNG can open as (older Pillow versions use 32-bit "I").
_DEPTH_MODES = ("I;16", "I;16B", "I;16L", "I")
_INVALID_RAW_DEPTH = 65535  # sensor "no reading" marker, like 0


def list_names(folder: Path) -> set[str]:
    """File names in ``folder`` (empty when it does not exist); one directory read for a whole layout."""
    try:
        return {e.name for e in os.scandir(folder) if e.is_file()}
    except (FileNotFoundError, NotADirectoryError):
        return set()


def _open_image(path: Path, name: str) -> Image.Image:
    if not path.is_file():
        raise InvalidInput(f"{name}: missing")
    try:
        image = Image.open(path)  # reads the header only
    except (UnidentifiedImageError, OSError, ValueError, Image.DecompressionBombError) as exc:
        raise InvalidInput(f"{name}: cannot decode image ({exc})") from exc
    try:
        check_image_size(image.width, image.height, name)  # before a byte of pixels is decoded
        image.load()
    except (OSError, ValueError, Image.DecompressionBombError) as exc:
        image.close()
        raise InvalidInput(f"{name}: cannot decode image ({exc})") from exc
    except BaseException:
        image.close()
        raise
    return image


def read_color(path: Path, name: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB; grey, palette, RGBA and CMYK images are converted."""
    with _open_image(path, name) as image:
        return np.asarray(image.convert("RGB"), dtype=np.uint8)


def read_depth(path: Path, name: str, units_per_metre: float) -> np.ndarray:
    """(H, W) float32 metres from a 16-bit PNG; raw 0 and 65535 (and anything negative) become 0."""
    with _open_image(path, name) as image:
        if image.mode not in _DEPTH_MODES:
            raise InvalidInput(
                f"{name}: depth must be a 16-bit single-channel PNG, got PIL mode {image.mode}"
            )
        raw = np.asarray(image)
    invalid = (raw <= 0) | (raw == _INVALID_RAW_DEPTH)
    depth = raw.astype(np.float32) / np.float32(units_per_metre)
    depth[invalid] = 0.0
    return depth


def parse_floats(text: str, where: str, count: int) -> list[float]:
    """``count`` whitespace-separated floats from one line; ``where`` names file and row."""
    fields = text.split()
    if len(fields) != count:
        raise InvalidInput(f"{where}: expected {count} floats, got {len(fields)}")
    try:
        return [float(f) for f in fields]
    except ValueError as exc:
        raise InvalidInput(f"{where}: {exc}") from exc


def data_lines(path: Path, name: str) -> list[tuple[int, str]]:
    """(1-based line number, text) of the non-blank lines that are not '#' comments."""
    if not path.is_file():
        raise InvalidInput(f"{name}: missing")
    try:
        text = path.read_text(encoding="utf-8")
    except (UnicodeDecodeError, OSError) as exc:
        raise InvalidInput(f"{name}: cannot read as text ({exc})") from exc
    lines = [(n, line.strip()) for n, line in enumerate(text.splitlines(), start=1)]
    return [(n, line) for n, line in lines if line and not line.startswith("#")]


def read_matrix(path: Path, name: str, rows: int, cols: int) -> np.ndarray:
    """A ``rows`` x ``cols`` float64 matrix written one row per line."""
    lines = data_lines(path, name)
    if len(lines) != rows:
        raise InvalidInput(f"{name}: expected {rows} rows of {cols} floats, got {len(lines)} rows")
    return np.array([parse_floats(text, f"{name} row {n}", cols) for n, text in lines], dtype=np.float64)
