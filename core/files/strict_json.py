"""JSON the project writes: valid for a strict parser, or not written.

Python's ``json`` writes ``NaN`` and ``Infinity``, which are not JSON: a strict parser refuses the
file. :func:`dumps` names the first value that is not a finite number (its path in the document)
in one line instead, so a result is finite or the command fails saying why.
"""
from __future__ import annotations

import json
import math

from ..errors import MomoError
from .atomic import atomic_write_text


def non_finite(doc, path="") -> str | None:
    """The path (``a.b[2]``) of the first float in ``doc`` that is NaN or infinite; None if none."""
    stack = [(path, doc)]
    while stack:
        where, v = stack.pop()
        if isinstance(v, float):
            if not math.isfinite(v):
                return where or "(the document)"
        elif isinstance(v, dict):
            stack.extend((f"{where}.{k}" if where else str(k), x) for k, x in reversed(list(v.items())))
        elif isinstance(v, (list, tuple)):
            stack.extend((f"{where}[{i}]", x) for i, x in reversed(list(enumerate(v))))
    return None


def dumps(doc, what: str, **kwargs) -> str:
    """``json.dumps(doc, **kwargs)`` with every number finite; a MomoError naming ``what`` (a file,
    or "the result") and the field otherwise."""
    where = non_finite(doc)
    if where is not None:
        raise MomoError(f"{what}: {where}: not a finite number — the result is undefined (nothing written)")
    return json.dumps(doc, allow_nan=False, **kwargs)


def write(path, doc, indent: int = 2) -> None:
    """``doc`` as a JSON file at ``path`` (atomically, a newline at the end), every number finite."""
    atomic_write_text(path, dumps(doc, str(path), indent=indent) + "\n")


__all__ = ["dumps", "non_finite", "write"]
