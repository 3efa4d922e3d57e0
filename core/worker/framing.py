"""Messages on a byte stream: an 8-byte little-endian length, then a pickle.

Only plain data crosses (builtins and numpy arrays), so both ends need no shared classes:
the worker imports ``core`` under another package name than the add-on does.
"""
from __future__ import annotations

import pickle
import struct

_HEADER = struct.Struct("<Q")


def write(stream, message) -> None:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_HEADER.pack(len(data)) + data)
    stream.flush()


def _exactly(stream, n):
    chunks, left = [], n
    while left:
        chunk = stream.read(left)
        if not chunk:
            return None
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def read(stream):
    """The next message, or None at the end of the stream (also mid-message)."""
    header = _exactly(stream, _HEADER.size)
    if header is None:
        return None
    data = _exactly(stream, _HEADER.unpack(header)[0])
    return None if data is None else pickle.loads(data)
