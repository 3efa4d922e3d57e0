"""A photo's size and completeness read from its file before anything decodes it.

PNG: the IHDR chunk gives the size; the chunks are walked by their lengths to IEND (a file cut
short misses it). JPEG: the SOF marker segment gives the size; the entropy-coded data after the
first SOS must end with an EOI marker (data appended after EOI, as some cameras write, is
allowed). A size above the limit is refused from the header alone, so a small file that would
decode into gigabytes (a "decompression bomb") never allocates them. Other formats Blender
reads (BMP, TIFF, EXR, …) are passed on unchecked.

The limit: :data:`DEFAULT_MAX_PIXELS` (100 megapixels, 4× a 24 MP camera's photo, ≈ 3.2 GB as
the float RGBA the fitter works on), or ``MOMO_PRT_MAX_IMAGE_PIXELS`` in the environment.
"""
from __future__ import annotations

import os
import struct

from ..errors import MomoError

DEFAULT_MAX_PIXELS = 100_000_000
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# start-of-frame markers (baseline, extended, progressive, lossless; Huffman and arithmetic)
JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


class ImageFileError(MomoError):
    pass


def max_pixels() -> int:
    """The photo size limit in pixels (``MOMO_PRT_MAX_IMAGE_PIXELS`` or the default)."""
    text = os.environ.get("MOMO_PRT_MAX_IMAGE_PIXELS", "")
    if not text:
        return DEFAULT_MAX_PIXELS
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        raise ImageFileError(f"MOMO_PRT_MAX_IMAGE_PIXELS = '{text}': expected a positive whole number of pixels")
    return value


def check_image_file(path) -> tuple[int, int] | None:
    """(width, height) of a PNG or JPEG file, after checking that it is whole and within the
    size limit; None for another format. One-line :class:`ImageFileError` naming the file."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise ImageFileError(f"{path}: is a folder, not an image file")
    if not os.path.isfile(path):
        raise ImageFileError(f"{path}: image file not found")
    with open(path, "rb") as f:
        head = f.read(8)
        f.seek(0)
        if head == PNG_SIGNATURE:
            size = _png(f, path)
        elif head[:2] == b"\xff\xd8":
            size = _jpeg(f.read(), path)
        else:
            return None
    w, h = size
    if w <= 0 or h <= 0:
        raise ImageFileError(f"{path}: image of {w}×{h} pixels (corrupt header)")
    limit = max_pixels()
    if w * h > limit:
        raise ImageFileError(f"{path}: image of {w}×{h} = {w * h:,} pixels is above the limit of {limit:,} "
                             "(MOMO_PRT_MAX_IMAGE_PIXELS); scale the photo down")
    return w, h


def _png(f, path):
    size = os.fstat(f.fileno()).st_size
    f.seek(8)
    dims = None
    while True:
        header = f.read(8)
        if len(header) < 8:
            raise ImageFileError(f"{path}: PNG file is truncated (it ends before its IEND chunk)")
        length, kind = struct.unpack(">I4s", header)
        if kind == b"IHDR":
            data = f.read(8)
            if len(data) < 8:
                raise ImageFileError(f"{path}: PNG file is truncated (in its IHDR chunk)")
            dims = struct.unpack(">II", data)
            f.seek(length - 8 + 4, 1)
        elif dims is None:
            raise ImageFileError(f"{path}: PNG file has no IHDR chunk first (corrupt header)")
        elif kind == b"IEND":
            return dims
        else:
            f.seek(length + 4, 1)           # data and CRC
        if f.tell() > size:
            raise ImageFileError(f"{path}: PNG file is truncated (its {ascii(kind.decode('latin-1'))[1:-1]} chunk is "
                                 "cut short)")


def _jpeg(data: bytes, path):
    i, dims = 2, None
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            raise ImageFileError(f"{path}: JPEG file is corrupt (no marker at byte {i})")
        marker = data[i + 1]
        if marker == 0xFF:                  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2:i + 4])
        if marker in JPEG_SOF and i + 9 <= len(data):
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            dims = (w, h)
        if marker == 0xDA:                  # start of scan: entropy-coded data follows
            if dims is None:
                raise ImageFileError(f"{path}: JPEG file has no frame header before its image data")
            if data.rfind(b"\xff\xd9", i + 2 + length) < 0:
                raise ImageFileError(f"{path}: JPEG file is truncated (its image data does not end with an "
                                     "end-of-image marker)")
            return dims
        i += 2 + length
    raise ImageFileError(f"{path}: JPEG file is truncated (it ends before its image data)")
