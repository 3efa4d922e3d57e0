"""Triangle-mesh helpers (vectorised; no per-vertex Python)."""
from __future__ import annotations

import numpy as np
import scipy.sparse


def corner_components(points, triangles):
    """Per-corner coordinate rows: (a, b, c), each (3, M), contiguous (fast 1-D numpy ops)."""
    Pt = np.ascontiguousarray(np.asarray(points, np.float64).T)      # (3, N)
    tT = np.ascontiguousarray(np.asarray(triangles).T)               # (3, M)
    return (np.take(Pt, tT[0], axis=1), np.take(Pt, tT[1], axis=1), np.take(Pt, tT[2], axis=1))


def _cross_rows(u, v):
    return np.stack([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]])


def face_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit normals (M, 3) of triangles, normalize((p1 − p0) × (p2 − p0)).

    Counter-clockwise triangles seen from outside give outward normals.
    Degenerate triangles get a zero normal.
    """
    return face_normals_rows(points, triangles).T


def face_normals_rows(points, triangles) -> np.ndarray:
    """As ``face_normals`` but as (3, M) rows."""
    return face_normals_and_corners(points, triangles)[0]


def face_normals_and_corners(points, triangles):
    """(unit face normals (3, M), first corners a (3, M)) — rows, as ``face_normals_rows``."""
    a, b, c = corner_components(points, triangles)
    n = _cross_rows(b - a, c - a)
    length = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0), a


def vertex_normals(points: np.ndarray, triangles: np.ndarray, incidence=None, face_normal_rows=None) -> np.ndarray:
    """Unit vertex normals (N, 3): the normalised *unweighted* sum of the unit normals
    of the adjacent triangles (scalismo's TriangleMesh convention).

    ``incidence``: optional (M, N)-transposed sparse vertex-triangle matrix from
    ``incidence_matrix`` (faster for repeated calls on one triangulation).
    ``face_normal_rows``: the unit face normals (3, M) if already computed.
    """
    fn = face_normals_rows(points, triangles) if face_normal_rows is None else face_normal_rows
    if incidence is not None:
        acc = (incidence @ fn.T)                         # (N, 3)
        acc = np.ascontiguousarray(acc.T)
    else:
        n_vertices = len(points)
        t = np.asarray(triangles).T.reshape(-1)          # corner-major
        acc = np.stack([np.bincount(t, weights=np.tile(fn[k], 3), minlength=n_vertices) for k in range(3)])
    length = np.sqrt(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2])
    return np.divide(acc, length, out=np.zeros_like(acc), where=length > 0).T


def incidence_matrix(n_vertices: int, triangles: np.ndarray):
    """Sparse (N, M) matrix with a 1 where vertex i is a corner of triangle j."""
    t = np.asarray(triangles)
    rows = t.reshape(-1)
    cols = np.repeat(np.arange(len(t)), 3)
    return scipy.sparse.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(n_vertices, len(t)))


def triangle_areas(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    p = np.asarray(points, np.float64)
    t = np.asarray(triangles)
    return 0.5 * np.linalg.norm(np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]]), axis=1)
