"""Visibility ray casting with mathutils' BVH tree (Blender's C ray caster).

Needs ``mathutils`` (real Blender, or ``import bpy`` from the bpy wheel first).
"""
from __future__ import annotations

import numpy as np


def sphere_directions(n: int) -> np.ndarray:
    """``n`` near-uniform unit directions (Fibonacci spiral), (n, 3)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def _mathutils():
    try:
        import bpy  # noqa: F401  (the bpy wheel provides mathutils only after import bpy)
    except ImportError:
        pass
    import mathutils
    import mathutils.bvhtree
    return mathutils


def _bvh(points, triangles):
    BVHTree = _mathutils().bvhtree.BVHTree
    return BVHTree.FromPolygons([tuple(map(float, p)) for p in points],
                                [tuple(map(int, t)) for t in triangles], all_triangles=True)


def ambient_occlusion(points, triangles, normals, n_directions: int = 256, offset: float = 1e-3,
                      progress=None, vertices=None) -> np.ndarray:
    """Cosine-weighted visibility per vertex, (1/π)∫V(ω)·max(0, n·ω)dω ∈ [0, 1].

    Monte-Carlo estimate with the same ``n_directions`` Fibonacci directions for every
    vertex: AO ≈ (4/S) Σ_{n·ω>0} V(ω)(n·ω), which is 1 for an unoccluded vertex up
    to the quadrature error. Rays start ``offset`` × bounding-box diagonal above the
    surface, along the normal, to avoid self-hits.
    """
    Vector = _mathutils().Vector
    P = np.asarray(points, np.float64)
    N = np.asarray(normals, np.float64)
    dirs = sphere_directions(n_directions)
    bvh = _bvh(P, triangles)
    eps = offset * float(np.linalg.norm(P.max(0) - P.min(0)))
    if vertices is not None:
        P, N = P[vertices], N[vertices]
    origins = P + eps * N
    cos = N @ dirs.T                       # (N, S)
    ao = np.zeros(len(P))
    dir_vecs = [Vector(d) for d in dirs]
    ray_cast = bvh.ray_cast
    for v in range(len(P)):
        o = Vector(origins[v])
        row = cos[v]
        total = 0.0
        for s in np.flatnonzero(row > 0.0):
            if ray_cast(o, dir_vecs[s])[0] is None:
                total += row[s]
        ao[v] = total
        if progress is not None and v % 512 == 0:
            progress(v, len(P))
    return np.clip(ao * (4.0 / n_directions), 0.0, 1.0)
