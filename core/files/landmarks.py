"""Landmark files: TLMS text (2D / 3D) and scalismo landmark JSON.

TLMS: one landmark per line, ``name visibility x y [z]``, whitespace separated;
visibility is an integer, visible iff > 0. Coordinates are parsed as float32 and
widened, as scalismo-faces does, so a round trip gives float32-rounded values.
2D coordinates are window pixels: x right, y down, origin top-left, pixel i
sampled at coordinate i. 3D coordinates are model units (mm).
"""
from __future__ import annotations

import json
import numpy as np

from ..errors import LandmarkFileError
from .atomic import atomic_write_text
from ..render.landmarks import TLMSLandmark


def parse_tlms(text: str, dim: int, source: str = "<text>") -> list[TLMSLandmark]:
    if dim not in (2, 3):
        raise ValueError("dim must be 2 or 3")
    out, first = [], {}
    text = text.removeprefix("\ufeff")              # a UTF-8 byte-order mark is not part of the first name
    for lineno, line in enumerate(text.splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) != 2 + dim:
            raise LandmarkFileError(
                f"{source}:{lineno}: expected 'name visibility {' '.join('xyz'[:dim])}' "
                f"({2 + dim} fields), got {len(fields)}")
        name, vis = fields[0], fields[1]
        try:
            visible = int(vis) > 0
            with np.errstate(over="ignore"):          # beyond float32: inf, refused below
                coords = tuple(float(np.float32(float(v))) for v in fields[2:])
        except ValueError as e:
            raise LandmarkFileError(f"{source}:{lineno}: {e}") from None
        if not all(np.isfinite(coords)):
            raise LandmarkFileError(f"{source}:{lineno}: landmark '{name}' has a non-finite coordinate")
        if name in first:
            raise LandmarkFileError(f"{source}:{lineno}: landmark '{name}' is given twice (first on line {first[name]})")
        first[name] = lineno
        out.append(TLMSLandmark(name, coords, visible))
    return out


def read_tlms(path, dim: int) -> list[TLMSLandmark]:
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as e:
        raise LandmarkFileError(f"{path}: cannot read landmark file: {e}") from None
    return parse_tlms(text, dim, str(path))


def format_tlms(landmarks) -> str:
    lines = []
    for lm in landmarks:
        coords = " ".join("%.17g" % c for c in lm.point)
        lines.append(f"{lm.name} {1 if lm.visible else 0} {coords}")
    return "\n".join(lines) + ("\n" if lines else "")


def write_tlms(path, landmarks) -> None:
    atomic_write_text(path, format_tlms(landmarks))


def parse_landmark_json(text: str, source: str = "<json>") -> list[TLMSLandmark]:
    """scalismo landmark JSON: ``[{"id": name, "coordinates": [x, y, z], ...}, ...]``."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise LandmarkFileError(f"{source}: not valid JSON: {e.msg} at position {e.pos}") from None
    if not isinstance(data, list):
        raise LandmarkFileError(f"{source}: expected a JSON array of landmarks, got {type(data).__name__}")
    out = []
    for i, entry in enumerate(data):
        if not isinstance(entry, dict) or "id" not in entry or "coordinates" not in entry:
            raise LandmarkFileError(f"{source}: entry {i} is not a landmark object with 'id' and 'coordinates'")
        coords = entry["coordinates"]
        if (not isinstance(coords, list) or len(coords) != 3
                or not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in coords)):
            raise LandmarkFileError(f"{source}: entry {i} ('{entry['id']}'): coordinates must be 3 numbers")
        if not np.all(np.isfinite(coords)):
            raise LandmarkFileError(f"{source}: entry {i} ('{entry['id']}'): non-finite coordinate")
        out.append(TLMSLandmark(str(entry["id"]), tuple(float(c) for c in coords), True))
    return out


def format_landmark_json(names_points) -> str:
    return json.dumps([{"id": n, "coordinates": [float(c) for c in p]} for n, p in names_points],
                      separators=(",", ":"))


def match_to_vertices(points: np.ndarray, landmark_points: np.ndarray, tolerance: float):
    """Nearest vertex of each landmark point and whether it lies within ``tolerance``.

    Exact float equality fails on real files (JSON doubles vs float32 vertices), so
    the reference's exact lookup is replaced by a nearest-vertex search.
    """
    P = np.asarray(points, np.float64)
    L = np.asarray(landmark_points, np.float64).reshape(-1, 3)
    idx = np.empty(len(L), np.int64)
    dist = np.empty(len(L))
    for start in range(0, len(L), 64):  # chunked: (64, N) distance blocks
        block = L[start:start + 64]
        d2 = ((block[:, None, :] - P[None, :, :]) ** 2).sum(-1)
        j = np.argmin(d2, axis=1)
        idx[start:start + 64] = j
        dist[start:start + 64] = np.sqrt(d2[np.arange(len(block)), j])
    return idx, dist <= tolerance, dist


__all__ = ["TLMSLandmark", "parse_tlms", "read_tlms", "format_tlms", "write_tlms",
           "parse_landmark_json", "format_landmark_json", "match_to_vertices"]
