"""Visibility ray casting with mathutils' BVH tree (Blender's C ray caster).

Needs ``mathutils`` (real Blender, or ``import bpy`` from the bpy wheel first). Every
vertex uses the same direction set; only directions in its upper hemisphere (n·ω > 0)
are cast. Rays start ``offset`` × bounding-box diagonal above the surface along the
normal, which avoids self-hits on the vertex's own triangles.
"""
from __future__ import annotations

import numpy as np

from ..core import transfer as tr
from ..core.errors import MomoError


class Cancelled(MomoError):
    """A bake was cancelled; nothing was written."""


def _mathutils():
    try:
        import bpy  # noqa: F401  (the bpy wheel provides mathutils only after import bpy)
    except ImportError:
        pass
    import mathutils
    import mathutils.bvhtree
    return mathutils


def sphere_directions(n: int) -> np.ndarray:
    return tr.sphere_directions(n)


def _bvh(points, triangles):
    BVHTree = _mathutils().bvhtree.BVHTree
    return BVHTree.FromPolygons([tuple(map(float, p)) for p in points],
                                [tuple(map(int, t)) for t in triangles], all_triangles=True)


def visibility_steps(points, triangles, normals, directions, offset: float = 1e-3, vertices=None, chunk=256):
    """Generator form of :func:`visibility`: yields (done, total) every ``chunk`` vertices
    and returns the (N, S) visibility."""
    Vector = _mathutils().Vector
    P = np.asarray(points, np.float64)
    N = np.asarray(normals, np.float64)
    dirs = np.asarray(directions, np.float64)
    bvh = _bvh(P, triangles)
    eps = offset * float(np.linalg.norm(P.max(0) - P.min(0)))
    if vertices is not None:
        P, N = P[vertices], N[vertices]
    origins = (P + eps * N).tolist()
    upper = (N @ dirs.T) > 0.0
    out = np.zeros(upper.shape, bool)
    dir_vecs = [Vector(d) for d in dirs.tolist()]
    ray_cast = bvh.ray_cast
    for start in range(0, len(P), chunk):
        yield start, len(P)
        stop = min(start + chunk, len(P))
        for v in range(start, stop):
            o = Vector(origins[v])
            cand = np.flatnonzero(upper[v]).tolist()
            hit = [ray_cast(o, dir_vecs[s])[0] is None for s in cand]   # the only per-ray Python
            out[v, cand] = hit
    yield len(P), len(P)
    return out


def drain(steps, progress=None, cancel=None):
    """Run a step generator to its return value, reporting progress; ``cancel()`` → Cancelled."""
    while True:
        if cancel is not None and cancel():
            steps.close()
            raise Cancelled("cancelled")
        try:
            done, total = next(steps)[:2]
        except StopIteration as stop:
            return stop.value
        if progress is not None:
            progress(done, total)


def visibility(points, triangles, normals, directions, offset: float = 1e-3, vertices=None, progress=None,
               cancel=None) -> np.ndarray:
    """(N, S) bool: True where the ray from the vertex along direction s escapes.

    Directions below the vertex's tangent plane are reported False (they carry no
    weight in the transfer). ``vertices`` restricts the result to those vertex ids.
    ``progress(done, total)`` is called every 256 vertices; ``cancel()`` returning
    True raises :class:`Cancelled`.
    """
    return drain(visibility_steps(points, triangles, normals, directions, offset, vertices), progress, cancel)


def ambient_occlusion(points, triangles, normals, n_directions: int = 256, offset: float = 1e-3,
                      progress=None, vertices=None) -> np.ndarray:
    """Cosine-weighted visibility per vertex, (1/π)∫V(ω)·max(0, n·ω)dω ∈ [0, 1]: the
    ambient part of the PRT bake (t₀/(π·Y₀) of a 1-band transfer), ≈ (4/S) Σ_{n·ω>0} V·(n·ω)."""
    dirs = sphere_directions(n_directions)
    vis = visibility(points, triangles, normals, dirs, offset, vertices, progress)
    N = np.asarray(normals, np.float64)
    if vertices is not None:
        N = N[vertices]
    return np.clip(tr.ambient_occlusion(tr.transfer_from_visibility(N, dirs, vis, 1)), 0.0, 1.0)


def bake_transfer_steps(points, triangles, normals, samples: int = tr.DEFAULT_SAMPLES,
                        bands: int = tr.DEFAULT_BANDS, offset: float = 1e-3):
    """Generator: yields (done, total) while ray casting, returns the transfer (N, bands²)."""
    tr.check_bands(bands)
    tr.check_samples(samples)
    dirs = sphere_directions(samples)
    vis = yield from visibility_steps(points, triangles, normals, dirs, offset)
    return tr.transfer_from_visibility(normals, dirs, vis, bands)


def bake_transfer(points, triangles, normals, samples: int = tr.DEFAULT_SAMPLES, bands: int = tr.DEFAULT_BANDS,
                  offset: float = 1e-3, progress=None, cancel=None, jobs: int = 1) -> np.ndarray:
    """Occlusion-only transfer (N, bands²) by BVH ray casting (see ``core.transfer``).

    ``jobs`` > 1 splits the vertices over that many forked processes (CLI/benchmarks;
    not from Blender's UI).
    """
    if jobs <= 1:
        return drain(bake_transfer_steps(points, triangles, normals, samples, bands, offset), progress, cancel)
    tr.check_bands(bands)
    tr.check_samples(samples)
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    global _PARALLEL
    dirs = sphere_directions(samples)
    parts = np.array_split(np.arange(len(points)), jobs)
    _PARALLEL = (points, triangles, normals, dirs, offset)
    with ProcessPoolExecutor(jobs, mp_context=mp.get_context("fork")) as pool:
        vis = np.concatenate(list(pool.map(_visibility_part, parts)))
    if progress is not None:
        progress(len(points), len(points))
    return tr.transfer_from_visibility(normals, dirs, vis, bands)


_PARALLEL = None


def _visibility_part(vertices):
    points, triangles, normals, dirs, offset = _PARALLEL
    return drain(visibility_steps(points, triangles, normals, dirs, offset, vertices))
