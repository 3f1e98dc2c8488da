"""Decompression bombs for the intake tests, written without ever holding their decoded size."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_bomb(path: Path, width: int, height: int, depth16: bool = False) -> Path:
    """A valid PNG of ``width`` x ``height`` black pixels (RGB 8-bit, or grey 16-bit like a depth
    frame), compressed row by row: a 13000x13000 one is ~0.5 MB on disk and 0.5 GB decoded."""
    bit_depth, colour_type, channels = (16, 0, 2) if depth16 else (8, 2, 3)
    header = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    row = bytes(1 + width * channels)  # filter byte 0, then the row's zero samples
    deflate = zlib.compressobj(9)
    with path.open("wb") as out:
        out.write(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header))
        for _ in range(height):
            data = deflate.compress(row)
            if data:
                out.write(_chunk(b"IDAT", data))
        out.write(_chunk(b"IDAT", deflate.flush()) + _chunk(b"IEND", b""))
    return path
