"""PNG/JPEG images through Blender's image API, with no colour management.

Convention (as scalismo-faces): an 8-bit value k is read as k/255; writing stores
byte = ⌊clamp(v, 0, 1)·255⌋. 16-bit PNGs read as k/65535. Arrays are float64 RGBA
(H, W, 4), row 0 = top of the image (Blender's buffers start at the bottom).
Greyscale, grey+alpha, RGB, RGBA, palette and 16-bit PNGs are all expanded to RGBA.
"""
from __future__ import annotations

import contextlib
import os
import sys
import tempfile

import bpy
import numpy as np

from ..core.files.atomic import atomic_path
from ..core.files.image_header import ImageFileError, check_image_file

NON_COLOR = "Non-Color"




# what libjpeg says of a file whose data ends before the image does (it then fills the rest grey)
JPEG_DATA_ENDS_EARLY = (b"Corrupt JPEG data", b"Premature end of JPEG file")


@contextlib.contextmanager
def _blender_log_held_back():
    """Hold back what Blender's C code prints on stdout/stderr (its image loader logs
    "ERROR IMB_load_image_from_memory: …" for a bad file); shown again unless the caller raises
    its own one-line error. Yields ``held()``: what was held back so far (bytes)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 1)
        os.dup2(held.fileno(), 2)

        def so_far() -> bytes:
            fd = held.fileno()
            return os.pread(fd, os.fstat(fd).st_size, 0)
        failed = True
        try:
            yield so_far
            failed = False
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            if not failed:
                held.seek(0)
                text = held.read()
                if text:
                    os.write(2, text)


def read_image(path) -> np.ndarray:
    """RGBA float64 (H, W, 4) of an image file; values exactly k/255 (or k/65535). PNG and JPEG
    files are checked first (core/files/image_header.py: truncated files and sizes above the
    limit refused before decoding)."""
    path = os.fspath(path)
    check_image_file(path)          # whole, within the size limit: before Blender decodes it
    with _blender_log_held_back() as held:
        try:
            img = bpy.data.images.load(path, check_existing=False)
        except RuntimeError as e:
            raise ImageFileError(f"{path}: cannot read image ({str(e).strip().splitlines()[-1]})") from None
        try:
            img.colorspace_settings.name = NON_COLOR     # raw values, no view/display transform
            w, h = img.size
            if w == 0 or h == 0:
                raise ImageFileError(f"{path}: cannot read image (unsupported or corrupt file)")
            channels = img.channels
            buf = np.empty(w * h * channels, np.float32)
            img.pixels.foreach_get(buf)
            is_float, depth = img.is_float, img.depth
        finally:
            bpy.data.images.remove(img)
        if any(m in held() for m in JPEG_DATA_ENDS_EARLY):      # decoded by now: libjpeg has spoken
            raise ImageFileError(f"{path}: the JPEG's image data ends early (a truncated or damaged file; "
                                 "the decoder would fill the rest grey)")
    scale = 65535.0 if (is_float and depth > 64) or (is_float and _is_16bit_png(path)) else 255.0
    # values came through float32: recover the stored integers exactly (in place, in float32:
    # k/scale·scale is within ½ of k; a 4000×3000 photo is 48 M values)
    np.clip(buf, 0.0, 1.0, out=buf)
    np.multiply(buf, np.float32(scale), out=buf)
    np.rint(buf, out=buf)
    px = buf.reshape(h, w, channels)[::-1]
    out = np.empty((h, w, 4), np.float64)
    if channels in (1, 2):
        out[..., :3] = px[..., :1]
    else:
        out[..., :3] = px[..., :3]
    if channels in (2, 4):
        out[..., 3] = px[..., -1]
    else:
        out[..., 3] = scale
    out /= scale
    return out


def _is_16bit_png(path) -> bool:
    with open(path, "rb") as f:
        head = f.read(26)
    return head[:8] == b"\x89PNG\r\n\x1a\n" and head[24] == 16


def to_bytes(rgba: np.ndarray) -> np.ndarray:
    """⌊clamp(v, 0, 1)·255⌋ as uint8 (the reference's quantisation)."""
    return np.minimum(np.floor(np.clip(np.asarray(rgba, np.float64), 0.0, 1.0) * 255.0), 255).astype(np.uint8)


def write_png(path, image: np.ndarray) -> None:
    """Write an RGB or RGBA float image (H, W, 3|4), row 0 = top, as an 8-bit RGBA PNG (atomic)."""
    a = np.asarray(image, np.float64)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ImageFileError(f"{path}: expected an (H, W, 3) or (H, W, 4) image, got {a.shape}")
    h, w = a.shape[:2]
    if a.shape[2] == 3:
        a = np.concatenate([a, np.ones((h, w, 1))], axis=2)
    if not np.isfinite(a).all():
        raise ImageFileError(f"{path}: image contains NaN or Inf")
    k = to_bytes(a)
    img = bpy.data.images.new("momo_prt_write", w, h, alpha=True, float_buffer=False)
    try:
        img.colorspace_settings.name = NON_COLOR     # set first: changing it later rebuilds the buffer
        img.alpha_mode = "STRAIGHT"
        img.pixels.foreach_set((k[::-1].astype(np.float32) / 255.0).ravel())
        with atomic_path(path) as tmp:
            img.filepath_raw = tmp
            img.file_format = "PNG"
            img.save()
    finally:
        bpy.data.images.remove(img)
