"""Mesh checks the converters share: the triangles' orientation."""
from __future__ import annotations

import numpy as np


def outward(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """``triangles`` ordered counter-clockwise seen from outside (the project's convention):
    flipped as a whole where most area-weighted normals point towards the mesh's centroid
    (a face mask's or head's surface faces away from its centroid)."""
    P = np.asarray(points, np.float64)
    T = np.asarray(triangles, np.int64)
    a, b, c = P[T[:, 0]], P[T[:, 1]], P[T[:, 2]]
    n = np.cross(b - a, c - a)
    centre = P[np.unique(T)].mean(0)
    towards = np.einsum("ij,ij->i", n, (a + b + c) / 3.0 - centre)
    return T[:, [0, 2, 1]] if towards.sum() < 0 else T
