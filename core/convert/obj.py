"""A Wavefront OBJ reader for the face-model sources (positions, UVs, polygons).

Only what statistical face models ship is read: ``v x y z`` (extra columns, e.g. vertex
colours, are ignored), ``vt u v``, and ``f`` with ``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn``
corners (1-based or negative indices). Polygons are triangulated as fans (0, i, i+1), which for
the convex quads of registered face meshes keeps the orientation. Parsing is vectorised per
record type; a 27k-vertex head reads in well under a second.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..errors import ModelFileError
from ..files.limits import check_magnitude


@dataclass(frozen=True)
class ObjMesh:
    """points (N, 3) float64 in the file's units; triangles (M, 3) int64 vertex indices;
    uvs (T, 2) float64; triangle_uvs (M, 3) int64 indices into ``uvs`` (−1 where a corner has
    none); polygon_of_triangle (M,) the source polygon each triangle came from."""

    points: np.ndarray
    triangles: np.ndarray
    uvs: np.ndarray
    triangle_uvs: np.ndarray
    polygon_of_triangle: np.ndarray


def _read_lines(path):
    if not os.path.isfile(path):
        raise ModelFileError(path, "", "file not found")
    try:
        with open(path, "rb") as f:
            return f.read().splitlines()
    except OSError as e:
        raise ModelFileError(path, "", f"cannot read ({e.strerror or e})") from None


def _numbers(path, lines, tag, columns):
    if not lines:
        return np.zeros((0, columns))
    try:
        rows = [l.split()[1:columns + 1] for l in lines]
        a = np.array(rows, dtype=np.float64)
    except ValueError:
        raise ModelFileError(path, f"'{tag}' records", f"expected {columns} numbers per line") from None
    if a.ndim != 2 or a.shape[1] != columns:
        raise ModelFileError(path, f"'{tag}' records", f"expected {columns} numbers per line")
    if not np.isfinite(a).all():
        raise ModelFileError(path, f"'{tag}' records", "contain NaN or Inf")
    check_magnitude(path, f"'{tag}' records", a)
    return a


def _records(lines, tag: bytes):
    """The lines of one record type: its tag followed by any white space (spaces or tabs)."""
    return [l for l in lines if l.startswith(tag) and len(l) > len(tag) and l[len(tag):len(tag) + 1].isspace()]


def read_obj_points(path) -> np.ndarray:
    """Only the vertex positions (N, 3) — what a morph target file adds to a shared topology."""
    lines = _read_lines(path)
    return _numbers(path, _records(lines, b"v"), "v", 3)


def read_obj(path) -> ObjMesh:
    lines = _read_lines(path)
    points = _numbers(path, _records(lines, b"v"), "v", 3)
    uvs = _numbers(path, _records(lines, b"vt"), "vt", 2)
    faces = [l.split()[1:] for l in _records(lines, b"f")]
    if not faces:
        raise ModelFileError(path, "'f' records", "the file has no faces")
    n, t = len(points), len(uvs)
    tri_v, tri_t, poly = [], [], []
    try:
        for k, corners in enumerate(faces):
            if len(corners) < 3:
                raise ValueError
            parts = [c.split(b"/") for c in corners]
            v = [int(p[0]) for p in parts]
            vt = [int(p[1]) if len(p) > 1 and p[1] else 0 for p in parts]
            for i in range(1, len(v) - 1):
                tri_v.append((v[0], v[i], v[i + 1]))
                tri_t.append((vt[0], vt[i], vt[i + 1]))
                poly.append(k)
    except (ValueError, IndexError):
        raise ModelFileError(path, f"'f' record {k + 1}", "is not a list of v[/vt[/vn]] corners") from None
    tv = np.array(tri_v, np.int64)
    tt = np.array(tri_t, np.int64)
    tv = np.where(tv < 0, tv + n, tv - 1)
    given = tt != 0
    tt = np.where(tt < 0, tt + t, tt - 1)      # 0 (absent) → −1
    if tv.min() < 0 or tv.max() >= n:
        raise ModelFileError(path, "'f' records", f"vertex index out of range 1…{n}")
    if tt.max() >= t or (given & (tt < 0)).any():
        raise ModelFileError(path, "'f' records", f"texture-coordinate index out of range 1…{t} (or −{t}…−1)")
    return ObjMesh(points, tv, uvs, tt, np.array(poly, np.int64))
