"""What a file may make this process allocate: one bounded-array check for every reader.

A file names the sizes of the arrays it holds; a hostile or broken one can name sizes far beyond
what it carries (a 46-byte pickle asking for 8 TiB, a 1.9 KB HDF5 file declaring a 10⁵ × 10⁵
dataset). Readers ask :func:`check_array` before memory is touched. The limit is
``MAX_ARRAY_BYTES`` per array, raised with the environment variable ``MOMO_PRT_MAX_ARRAY_BYTES``
(bytes; docs/formats.md).
"""
from __future__ import annotations

import math
import os

import numpy as np

from ..errors import ModelFileError

DEFAULT_MAX_ARRAY_BYTES = 4 << 30       # 4 GiB: BFM 2017's largest basis is 0.6 GB as float64
# no face model's number comes near this in any unit a source uses (µm, mm, m; colours 0–255):
# beyond it a value is a broken file, and the maths on it would overflow
MAX_MAGNITUDE = 1e15


def check_magnitude(path, field, a) -> None:
    """Raise :class:`ModelFileError` naming ``path`` and ``field`` where a number of the finite
    array ``a`` is beyond :data:`MAX_MAGNITUDE`."""
    if a.size and float(np.abs(a).max()) > MAX_MAGNITUDE:
        raise ModelFileError(path, field, f"holds values up to {float(np.abs(a).max()):.3g}, beyond any face "
                                          f"model's (at most {MAX_MAGNITUDE:.0e})")


def max_array_bytes() -> int:
    """The per-array limit in bytes (``MOMO_PRT_MAX_ARRAY_BYTES``, default 4 GiB)."""
    text = os.environ.get("MOMO_PRT_MAX_ARRAY_BYTES", "")
    try:
        value = int(text) if text else DEFAULT_MAX_ARRAY_BYTES
    except ValueError:
        value = DEFAULT_MAX_ARRAY_BYTES
    return value if value > 0 else DEFAULT_MAX_ARRAY_BYTES


def array_bytes(shape, dtype) -> int:
    """Bytes of an array of ``shape`` and ``dtype``; ValueError for a shape that is not a tuple of
    non-negative integers or a dtype numpy does not know."""
    shape = tuple(shape) if isinstance(shape, (tuple, list)) else (shape,)
    dims = []
    for n in shape:
        if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"shape {shape!r} is not non-negative whole numbers")
        dims.append(int(n))
    return math.prod(dims) * np.dtype(dtype).itemsize


def check_array(path, field, shape, dtype) -> None:
    """Raise :class:`ModelFileError` naming ``path`` and ``field`` where an array of ``shape`` and
    ``dtype`` is not a valid shape or would take more than :func:`max_array_bytes`."""
    try:
        n = array_bytes(shape, dtype)
    except (ValueError, TypeError) as e:
        raise ModelFileError(path, field, f"not a valid array ({e})") from None
    limit = max_array_bytes()
    if n > limit:
        raise ModelFileError(path, field, f"declares an array of {n / 2**30:.3g} GiB (shape {tuple(shape)}), over the "
                                          f"limit of {limit / 2**30:.3g} GiB (MOMO_PRT_MAX_ARRAY_BYTES)")


__all__ = ["DEFAULT_MAX_ARRAY_BYTES", "MAX_MAGNITUDE", "array_bytes", "check_array", "check_magnitude",
           "max_array_bytes"]
