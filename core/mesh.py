"""Triangle-mesh helpers (vectorised; no per-vertex Python)."""
from __future__ import annotations

import numpy as np


def face_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit normals (M, 3) of triangles, normalize((p1 − p0) × (p2 − p0)).

    Counter-clockwise triangles seen from outside give outward normals.
    Degenerate triangles get a zero normal.
    """
    p = np.asarray(points, np.float64)
    t = np.asarray(triangles)
    n = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit vertex normals (N, 3): the normalised *unweighted* sum of the unit normals
    of the adjacent triangles (scalismo's TriangleMesh convention)."""
    fn = face_normals(points, triangles)
    n_vertices = len(points)
    t = np.asarray(triangles).reshape(-1)
    rep = np.repeat(fn, 3, axis=0)
    acc = np.stack([np.bincount(t, weights=rep[:, k], minlength=n_vertices) for k in range(3)], axis=1)
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, length, out=np.zeros_like(acc), where=length > 0)


def triangle_areas(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    p = np.asarray(points, np.float64)
    t = np.asarray(triangles)
    return 0.5 * np.linalg.norm(np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]]), axis=1)
