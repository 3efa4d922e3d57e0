"""8-bit PNG files from float images, with the standard library and numpy only (no Pillow: the
experiments' reports must work in any Blender, whose Python has neither Pillow nor matplotlib).

Quantisation as scalismo-faces: byte = ⌊clamp(v, 0, 1)·255⌋. Row 0 = top of the image.
"""
from __future__ import annotations

import struct
import zlib

import numpy as np

from .atomic import atomic_write_bytes


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def png_bytes(img) -> bytes:
    """An (H, W, 3|4) float image as the bytes of an RGB(A) 8-bit PNG."""
    a = np.asarray(img, np.float64)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ValueError(f"expected an (H, W, 3) or (H, W, 4) image, got {a.shape}")
    h, w, c = a.shape
    b = np.minimum(np.floor(np.clip(np.nan_to_num(a), 0.0, 1.0) * 255.0), 255).astype(np.uint8)
    rows = np.concatenate([np.zeros((h, 1), np.uint8), b.reshape(h, w * c)], axis=1)   # filter 0 per row
    header = struct.pack(">IIBBBBB", w, h, 8, 6 if c == 4 else 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + _chunk(b"IDAT", zlib.compress(rows.tobytes(), 6))
            + _chunk(b"IEND", b""))


def write_png(path, img) -> None:
    """Write ``img`` as an 8-bit PNG, atomically."""
    atomic_write_bytes(path, png_bytes(img))
