"""A UV layout for a face-mask mesh: a bijective, low-distortion map onto the unit square.

Method: Floater's mean-value parameterisation (a Tutte embedding with mean-value weights,
which are positive, so a disk-shaped mesh maps without flipped or overlapping triangles when
its boundary goes onto a convex curve). The mesh's longest boundary loop is placed on a circle
by arc length; any other boundary loops (holes such as a mouth opening) stay free; every
interior vertex is the mean-value-weighted average of its neighbours — one sparse linear
solve per coordinate (scipy's SuperLU), seconds for BFM's 53k vertices. The circle is then
scaled into [margin, 1 − margin]².

Conventions: ``uv`` is (N, 2) float64 per vertex, u right, v up (Blender's UV convention), in
[0, 1]. ``layout_statistics`` reports flipped triangles (signed UV area ≤ 0 relative to the
majority orientation) and the area distortion (each triangle's UV-area share over its 3D-area
share).
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
import os

import h5py
import numpy as np
from scipy import sparse
from scipy.sparse.linalg import splu

from ..errors import MomoError
from ..files.atomic import atomic_path


class UVLayoutError(MomoError):
    pass


@dataclass(frozen=True, eq=False)
class CornerUV:
    """A UV layout with seams, as a model's source ships it (ICT-FaceKit, the Surrey model):
    ``uvs`` (T, 2) in [0, 1] (u right, v up) and ``corners`` (M, 3), the UV of each triangle
    corner — one vertex can have several UVs where the layout is cut. A per-vertex layout is an
    (N, 2) array instead; the texture code takes either (:func:`corner_uvs`)."""

    uvs: np.ndarray
    corners: np.ndarray


def corner_uvs(uv, triangles):
    """(uvs, corners) of either layout kind: a per-vertex (N, 2) layout's corners are the triangles."""
    if isinstance(uv, CornerUV):
        return np.asarray(uv.uvs, np.float64), np.asarray(uv.corners, np.int64)
    return np.asarray(uv, np.float64), np.asarray(triangles, np.int64)


def split_at_seams(points, triangles, uv):
    """(points, triangles, per-vertex uv) for exporters that need one UV per vertex (OBJ as we
    write it, glTF): each (vertex, UV) pair of the corners becomes a vertex; a per-vertex layout
    comes back unchanged."""
    if not isinstance(uv, CornerUV):
        return points, triangles, uv
    T = np.asarray(triangles, np.int64)
    pairs = np.stack([T.ravel(), np.asarray(uv.corners, np.int64).ravel()], 1)
    unique, inverse = np.unique(pairs, axis=0, return_inverse=True)
    return (np.asarray(points)[unique[:, 0]], inverse.reshape(-1, 3),
            np.asarray(uv.uvs, np.float64)[unique[:, 1]])


def boundary_loops(triangles: np.ndarray) -> list:
    """The mesh's boundary loops (vertex index arrays), longest first."""
    T = np.asarray(triangles, np.int64)
    edges = np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    key = np.sort(edges, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = edges[counts[inverse.reshape(-1)] == 1]          # directed as in their triangle
    nxt = {int(a): int(b) for a, b in boundary}
    loops, seen = [], set()
    for start in list(nxt):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt.get(v)
            if v is None:
                raise UVLayoutError("the mesh's boundary is not a set of closed loops (non-manifold edges)")
        loops.append(np.array(loop, np.int64))
    return sorted(loops, key=len, reverse=True)


def _mean_value_weights(points, triangles):
    """Sparse (N, N) matrix of Floater's mean-value weights w_ij = (tan(α/2) + tan(β/2)) / |p_i − p_j|."""
    P = np.asarray(points, np.float64)
    T = np.asarray(triangles, np.int64)
    rows, cols, vals = [], [], []
    for k in range(3):
        i, j, l = T[:, k], T[:, (k + 1) % 3], T[:, (k + 2) % 3]
        e1, e2 = P[j] - P[i], P[l] - P[i]
        n1, n2 = np.linalg.norm(e1, axis=1), np.linalg.norm(e2, axis=1)
        cos = np.clip((e1 * e2).sum(1) / np.maximum(n1 * n2, 1e-300), -1.0, 1.0)
        half = np.tan(np.arccos(cos) / 2.0)                  # the angle at i, halved
        # the angle at i lies beside both edges (i, j) and (i, l)
        rows += [i, i]
        cols += [j, l]
        vals += [half / np.maximum(n1, 1e-300), half / np.maximum(n2, 1e-300)]
    n = len(P)
    W = sparse.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    return W.tocsr()


def unwrap(points, triangles, margin: float = 0.02) -> np.ndarray:
    """Per-vertex UV (N, 2) in [margin, 1 − margin]² (see the module docstring)."""
    P = np.asarray(points, np.float64)
    T = np.asarray(triangles, np.int64)
    loops = boundary_loops(T)
    if not loops:
        raise UVLayoutError("the mesh has no boundary (a closed surface): a face mask is needed for a UV layout")
    outer = loops[0]
    seg = np.linalg.norm(P[np.roll(outer, -1)] - P[outer], axis=1)
    t = np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / seg.sum()
    circle = np.stack([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)], 1)
    n = len(P)
    used = np.zeros(n, bool)
    used[T.ravel()] = True
    fixed = np.zeros(n, bool)
    fixed[outer] = True
    free = np.flatnonzero(used & ~fixed)
    W = _mean_value_weights(P, T)
    L = sparse.diags(np.asarray(W.sum(axis=1)).ravel()) - W     # Σ_j w_ij (u_i − u_j) = 0 at free vertices
    uv = np.zeros((n, 2))
    uv[outer] = circle
    A = L[free][:, free].tocsc()
    B = L[free][:, outer]
    lu = splu(A)
    for c in range(2):
        uv[free, c] = lu.solve(-(B @ circle[:, c]))
    # orientation: the triangles counter-clockwise in UV, like the mesh seen from outside
    area = _signed_areas(uv, T)
    if np.sum(area < 0) > np.sum(area > 0):
        uv[:, 0] = -uv[:, 0]
    # upright: rotate the disk so that u follows the model's x and v its y (least squares,
    # the rotation of the polar decomposition), so that the texture shows the face upright
    X = np.c_[P[used, :2] - P[used, :2].mean(0)]
    A, *_ = np.linalg.lstsq(X, uv[used] - uv[used].mean(0), rcond=None)     # uv ≈ X A
    U, _, Vt = np.linalg.svd(A)
    R = U @ Vt                                                              # X-frame → uv-frame rotation
    if np.linalg.det(R) > 0:
        uv = uv @ R.T
    lo, hi = uv[used].min(0), uv[used].max(0)
    uv = (uv - lo) / (hi - lo).max() * (1 - 2 * margin) + margin
    uv[~used] = 0.0
    return uv


def _signed_areas(uv, triangles):
    a, b, c = uv[triangles[:, 0]], uv[triangles[:, 1]], uv[triangles[:, 2]]
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))


def layout_statistics(points, triangles, uv) -> dict:
    """Flipped triangles and the area distortion of a layout (UV-area share / 3D-area share:
    median, 5th and 95th percentiles, and the area-weighted mean of |log|)."""
    P = np.asarray(points, np.float64)
    T = np.asarray(triangles, np.int64)
    a2 = _signed_areas(np.asarray(uv, np.float64), T)
    a3 = 0.5 * np.linalg.norm(np.cross(P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]]), axis=1)
    ratio = (np.abs(a2) / np.abs(a2).sum()) / np.maximum(a3 / a3.sum(), 1e-300)
    log = np.log(np.maximum(ratio, 1e-300))
    return {"triangles": int(len(T)), "flipped": int(np.sum(a2 <= 0)),
            "area_ratio_median": float(np.median(ratio)), "area_ratio_p05": float(np.percentile(ratio, 5)),
            "area_ratio_p95": float(np.percentile(ratio, 95)),
            "mean_abs_log_area_ratio": float((np.abs(log) * a3).sum() / a3.sum())}


def mesh_fingerprint(points, triangles) -> str:
    """SHA-256 of the triangles (int64) and the points the layout was computed from (float32)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(np.asarray(triangles, np.int64)).tobytes())
    h.update(np.ascontiguousarray(np.asarray(points, np.float32)).tobytes())
    return h.hexdigest()


def layout_path(model_path) -> str:
    """Where a model file's layout is stored: next to it, ``face.h5`` → ``face.uv.h5``."""
    base = os.fspath(model_path).split("#", 1)[0]
    root, ext = os.path.splitext(base)
    return root + ".uv.h5"


def write_layout(path, uv, fingerprint: str) -> None:
    """HDF5 ``/uv/coordinates`` (N, 2) float64 (u right, v up, in [0, 1]) with the attributes
    ``meshFingerprint`` and ``method``; written atomically."""
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            d = f.create_dataset("uv/coordinates", data=np.asarray(uv, np.float64))
            d.attrs["meshFingerprint"] = fingerprint
            d.attrs["method"] = "mean-value Tutte embedding, longest boundary on a circle"


def read_layout(path, fingerprint: str | None = None):
    """The stored layout, or None when the file is missing or was made for another mesh."""
    if not os.path.exists(path):
        return None
    try:
        with h5py.File(path, "r") as f:
            d = f["uv/coordinates"]
            if fingerprint is not None and d.attrs.get("meshFingerprint") != fingerprint:
                return None
            return np.asarray(d[()], np.float64)
    except (OSError, KeyError) as e:
        raise UVLayoutError(f"{path}: not a UV layout file ({e})") from None


_MEMORY: dict = {}


def forget_layouts() -> None:
    """Drop the layouts held in memory (the next :func:`layout_for` reads or computes again)."""
    _MEMORY.clear()


def layout_for(model, model_path=None):
    """The model's UV layout: its source's own (a :class:`CornerUV`, for converted ICT-FaceKit
    and Surrey models — where artists expect the texture); else a per-vertex (N, 2) layout from
    memory, from the file next to ``model_path`` if it was made for this mesh, else computed from
    the mean shape (and stored there when writable)."""
    if getattr(model, "uv", None) is not None:
        uvs, corners = model.uv
        if corners.shape != (model.n_triangles, 3):
            raise UVLayoutError(f"the model's UV corners are {corners.shape}, its mesh has {model.n_triangles} triangles")
        return CornerUV(np.asarray(uvs, np.float64), np.asarray(corners, np.int64))
    # the mean shape as float32 (the fingerprint's values): a model read from a file (float32) and
    # the same model built in memory (float64) get the same layout, bit for bit
    points = np.asarray(model.shape_points(), np.float32).astype(np.float64)
    fp = mesh_fingerprint(points, model.triangles)
    if fp in _MEMORY:
        return _MEMORY[fp]
    uv = None
    path = layout_path(model_path) if model_path else None
    if path:
        uv = read_layout(path, fp)
    if uv is None:
        uv = unwrap(points, model.triangles)
        if path:
            try:
                write_layout(path, uv, fp)
            except OSError:
                pass        # a read-only model folder: the layout is recomputed next time (deterministic)
    if uv.shape != (model.n_vertices, 2):
        raise UVLayoutError(f"UV layout of {len(uv)} vertices for a model of {model.n_vertices}")
    _MEMORY.clear()
    _MEMORY[fp] = uv
    return uv


__all__ = ["UVLayoutError", "CornerUV", "corner_uvs", "split_at_seams", "boundary_loops", "unwrap", "layout_statistics", "mesh_fingerprint", "layout_path",
           "write_layout", "read_layout", "layout_for", "forget_layouts"]
