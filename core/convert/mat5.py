"""A bounded reader of MATLAB v5/v7 ``.mat`` files: numeric full matrices only, every size checked.

scipy's reader is written for trusted files: a mutated ``.mat`` can make it read outside its
buffers and crash the process (found by ``tests/core/fuzz_readers.py``). This reader walks the
file's data elements by their tags and reads only what they hold: each element within the file
(or its decompressed ``miCOMPRESSED`` block, inflated at most to the array limit of
:mod:`core.files.limits`), the dimensions within the limit, the real part exactly
dimensions × item size bytes. What a face model does not need (cells, structs, sparse, complex,
character arrays) is listed but refused when read.

Layout (MathWorks, "MAT-File Format", v5): a 128-byte header (text, subsystem offset, version
0x0100, endian indicator ``IM`` little-endian / ``MI`` big-endian), then data elements: an
8-byte tag (type, byte count) — or a 4-byte "small element" tag with up to 4 bytes of data —
and the data padded to 8 bytes. A variable is an ``miMATRIX`` element: array flags (its class),
dimensions, name, real part (column-major).
"""
from __future__ import annotations

import struct
import zlib

import numpy as np

from ..errors import ModelFileError
from ..files.limits import check_array, max_array_bytes

MI_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 9: "f8", 12: "i8", 13: "u8"}
MI_MATRIX, MI_COMPRESSED = 14, 15
NUMERIC_CLASSES = {6: "f8", 7: "f4", 8: "i1", 9: "u1", 10: "i2", 11: "u2", 12: "i4", 13: "u4", 14: "i8", 15: "u8"}
CLASS_NAMES = {1: "cell", 2: "struct", 3: "object", 4: "char", 5: "sparse"}
HEADER_BYTES = 128


class _Elements:
    """Data elements of a byte buffer (``end`` bytes from ``at``), each checked to lie within it."""

    def __init__(self, path, data: bytes, order: str):
        self.path, self.data, self.order = path, data, order

    def tag(self, at: int, end: int, what: str):
        """(type, byte count, data start, next element) of the element at ``at``."""
        if at + 8 > end:
            raise ModelFileError(self.path, what, "the file ends inside a data element's tag")
        first, second = struct.unpack_from(self.order + "II", self.data, at)
        if first >> 16:                                     # a small element: type and count in 4 bytes
            kind, count, start, step = first & 0xFFFF, first >> 16, at + 4, 8
            if count > 4:
                raise ModelFileError(self.path, what, f"a small data element says it holds {count} bytes (at most 4)")
        else:
            kind, count, start = first, second, at + 8
            step = 8 + count + (-count % 8 if kind != MI_COMPRESSED else 0)
        if start + count > end:
            raise ModelFileError(self.path, what, f"a data element of {count} bytes runs past the end of the file")
        return kind, count, start, min(at + step, end) if kind == MI_COMPRESSED else at + step


def _inflate(path, block: bytes, limit: int, what: str) -> bytes:
    """A compressed element's bytes, at most ``limit`` of them (a larger one is refused)."""
    d = zlib.decompressobj()
    try:
        out = d.decompress(block, limit + 1)
    except zlib.error as e:
        raise ModelFileError(path, what, f"compressed data cannot be read ({e})") from None
    if len(out) > limit:
        raise ModelFileError(path, what, f"decompresses to more than {limit / 2**30:.3g} GiB (MOMO_PRT_MAX_ARRAY_BYTES)")
    return out


class Mat5:
    """The variables of a v5 ``.mat`` file: ``names`` and their ``shape``; :meth:`read` one."""

    def __init__(self, path):
        self.path = path
        with open(path, "rb") as f:
            data = f.read()
        if len(data) < HEADER_BYTES:
            raise ModelFileError(path, "", "not a MATLAB file (shorter than its 128-byte header)")
        indicator = data[126:128]
        if indicator not in (b"IM", b"MI"):
            raise ModelFileError(path, "", "not a MATLAB v5 file (no endian indicator in its header)")
        self.order = "<" if indicator == b"IM" else ">"
        self.data = data
        self.variables = {}                 # name → (shape, class, element bytes, compressed)
        elements = _Elements(path, data, self.order)
        at = HEADER_BYTES
        while at + 8 <= len(data):
            kind, count, start, at = elements.tag(at, len(data), "data element")
            body = data[start:start + count]
            if kind == MI_COMPRESSED:
                head = _inflate_head(path, body)
                inner = _Elements(path, head, self.order)
                k2, c2, s2, _ = inner.tag(0, len(head), "compressed element") if len(head) >= 8 else (0, 0, 0, 0)
                if k2 != MI_MATRIX:
                    continue
                self._header(inner, s2, min(len(head), s2 + c2), body, True)
            elif kind == MI_MATRIX:
                self._header(elements, start, start + count, body, False)

    def _header(self, elements, start, end, body, compressed):
        """Note the variable whose miMATRIX element's data starts at ``start``: flags, dimensions, name."""
        kind, count, s, at = elements.tag(start, end, "array flags")
        if kind != 6 or count < 8:
            raise ModelFileError(self.path, "", "a variable without array flags")
        flags = struct.unpack_from(self.order + "I", elements.data, s)[0]
        kind, count, s, at = elements.tag(at, end, "dimensions")
        if kind != 5 or count % 4 or count == 0:
            raise ModelFileError(self.path, "", "a variable without dimensions")
        shape = tuple(int(v) for v in np.frombuffer(elements.data, self.order + "i4", count // 4, s))
        kind, count, s, at = elements.tag(at, end, "name")
        name = bytes(elements.data[s:s + count]).decode("latin-1", "replace")
        if any(n < 0 for n in shape):
            raise ModelFileError(self.path, name, f"negative dimensions {shape}")
        self.variables[name] = (shape, flags & 0xFF, bool(flags & 0x0800), body, compressed)

    def read(self, name) -> np.ndarray:
        """Variable ``name`` as a numpy array (its dimensions, column-major as MATLAB stores it)."""
        shape, cls, complex_, body, compressed = self.variables[name]
        if cls not in NUMERIC_CLASSES or complex_:
            what = "complex" if complex_ else CLASS_NAMES.get(cls, f"class {cls}")
            raise ModelFileError(self.path, name, f"is a {what} array, expected a real numeric matrix")
        check_array(self.path, name, shape, np.float64)
        data = _inflate(self.path, body, max_array_bytes() + 4096, name) if compressed else body
        elements = _Elements(self.path, data, self.order)
        kind, count, start, _ = elements.tag(0, len(data), name) if compressed else (MI_MATRIX, len(data), 0, 0)
        end = start + count
        at = start
        for what in ("array flags", "dimensions", "name"):
            at = elements.tag(at, end, what)[3]
        kind, count, s, _ = elements.tag(at, end, "real part")
        if kind not in MI_TYPES:
            raise ModelFileError(self.path, name, f"its data has MATLAB type {kind}, not a number type")
        dtype = np.dtype(MI_TYPES[kind]).newbyteorder(self.order)
        n = int(np.prod(shape, dtype=np.int64))
        if count != n * dtype.itemsize:
            raise ModelFileError(self.path, name, f"holds {count} bytes of data for dimensions {shape} "
                                                  f"({n * dtype.itemsize} expected)")
        values = np.frombuffer(data, dtype, n, s)
        return values.reshape(shape, order="F").astype(np.dtype(NUMERIC_CLASSES[cls]).newbyteorder("="))


def _inflate_head(path, block: bytes) -> bytes:
    """The first bytes of a compressed element (enough for its tag, flags, dimensions and name)."""
    d = zlib.decompressobj()
    try:
        return d.decompress(block, 4096)
    except zlib.error as e:
        raise ModelFileError(path, "", f"compressed data cannot be read ({e})") from None


def is_mat5(data: bytes) -> bool:
    return len(data) >= HEADER_BYTES and data[126:128] in (b"IM", b"MI")


__all__ = ["Mat5", "is_mat5"]
