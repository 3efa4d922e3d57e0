"""CPU visibility ray casting (the ``bvh`` backend): Embree or Blender's BVH ray caster.

Needs ``mathutils`` (real Blender, or ``import bpy`` from the bpy wheel first). Every
vertex uses the same direction set; only directions in its upper hemisphere (n·ω > 0)
are cast. Rays start ``offset`` × bounding-box diagonal above the surface along the
normal, which avoids self-hits on the vertex's own triangles.

Three ray-cast methods give the same answers on generic geometry (single precision
everywhere; rays lying exactly in a triangle's plane may differ):

* ``"embree"`` — Intel Embree occlusion queries on all cores (:mod:`core.prt.embree`,
  needs the ``embreex`` wheel: Linux x64, Windows x64), by far the fastest;
* ``"batch"`` — Blender's BVH, all rays of a chunk in one Geometry Nodes Raycast
  evaluation (:mod:`.batch_raycast`, multi-threaded C++);
* ``"loop"`` — ``mathutils.bvhtree.BVHTree.ray_cast`` once per ray from Python (one
  thread; ``jobs`` > 1 forks processes).

``"auto"`` (the default) is ``"embree"`` where available, else ``"batch"``.
"""
from __future__ import annotations

import numpy as np

from ..core.errors import MomoError
from ..core.prt import embree, rays, transfer
from ..core.prt.embree import EmbreeRayCaster
from ..core.steps import drive


class Cancelled(MomoError):
    """A bake was cancelled; nothing was written."""


def load_mathutils():
    """Blender's mathutils, imported when a ray cast needs it (this module imports without it)."""
    try:
        import bpy  # noqa: F401  (the bpy wheel provides mathutils only after import bpy)
    except ImportError:
        pass
    import mathutils
    import mathutils.bvhtree
    return mathutils


def sphere_directions(n: int) -> np.ndarray:
    return transfer.sphere_directions(n)


def _bvh(points, triangles):
    BVHTree = load_mathutils().bvhtree.BVHTree
    return BVHTree.FromPolygons([tuple(map(float, p)) for p in points],
                                [tuple(map(int, t)) for t in triangles], all_triangles=True)


METHODS = ("auto", "embree", "batch", "loop")
BATCH_RAYS = rays.BATCH_RAYS


def _check_method(method):
    if method not in METHODS:
        raise MomoError(f"ray cast method must be one of {', '.join(METHODS)}, got {method!r}")


def resolve_method(method: str = "auto") -> str:
    """The method ``method`` stands for here: ``"auto"`` → ``"embree"`` if the embreex wheel
    imports, else ``"batch"``; asking for ``"embree"`` without it is an error."""
    _check_method(method)
    if method == "auto":
        return "embree" if embree.available() else "batch"
    if method == "embree" and not embree.available():
        raise MomoError("ray cast method 'embree' needs the embreex wheel (pip install embreex; "
                        "Linux x64 / Windows x64) — use 'batch' or 'loop'")
    return method


def visibility_steps(points, triangles, normals, directions, offset: float = 1e-3, vertices=None, chunk=256,
                     method: str = "auto"):
    """Generator form of :func:`visibility`: yields (done, total) vertices while casting
    (every ``chunk`` vertices, or every batch) and returns the (N, S) visibility."""
    method = resolve_method(method)
    if method != "loop":
        return (yield from _visibility_batched(points, triangles, normals, directions, offset, vertices, method))
    Vector = load_mathutils().Vector
    origins, dirs, upper = _rays(points, normals, directions, offset, vertices)
    bvh = _bvh(points, triangles)
    out = np.zeros(upper.shape, bool)
    origin_list = origins.tolist()
    dir_vecs = [Vector(d) for d in dirs.tolist()]
    ray_cast = bvh.ray_cast
    for start in range(0, len(origins), chunk):
        yield start, len(origins)
        stop = min(start + chunk, len(origins))
        for v in range(start, stop):
            o = Vector(origin_list[v])
            cand = np.flatnonzero(upper[v]).tolist()
            hit = [ray_cast(o, dir_vecs[s])[0] is None for s in cand]   # the only per-ray Python
            out[v, cand] = hit
    yield len(origins), len(origins)
    return out


_rays = rays.ray_setup


def _caster(method, points, triangles):
    if method == "embree":
        return EmbreeRayCaster(points, triangles)
    load_mathutils()
    # bpy-only path (Geometry Nodes): this module must import where only mathutils is loaded lazily
    from .batch_raycast import BatchRayCaster
    return BatchRayCaster(points, triangles)


def _visibility_batched(points, triangles, normals, directions, offset, vertices, method):
    return rays.visibility_batched_steps(points, triangles, normals, directions, offset, vertices,
                                         lambda p, t: _caster(method, p, t), BATCH_RAYS)


def drain(steps, progress=None, cancel=None):
    """Run a step generator to its return value, reporting progress; ``cancel()`` → Cancelled."""
    def check():
        if cancel is not None and cancel():
            raise Cancelled("cancelled")
    return drive(steps, lambda step: progress(*step[:2]) if progress is not None else None, check)


def visibility(points, triangles, normals, directions, offset: float = 1e-3, vertices=None, progress=None,
               cancel=None, method: str = "auto") -> np.ndarray:
    """(N, S) bool: True where the ray from the vertex along direction s escapes.

    Directions below the vertex's tangent plane are reported False (they carry no
    weight in the transfer). ``vertices`` restricts the result to those vertex ids.
    ``progress(done, total)`` is called every 256 vertices (every batch); ``cancel()``
    returning True raises :class:`Cancelled`.
    """
    return drain(visibility_steps(points, triangles, normals, directions, offset, vertices, method=method),
                 progress, cancel)


def ambient_occlusion(points, triangles, normals, n_directions: int = 256, offset: float = 1e-3,
                      progress=None, vertices=None, method: str = "auto") -> np.ndarray:
    """Cosine-weighted visibility per vertex, (1/π)∫V(ω)·max(0, n·ω)dω ∈ [0, 1]: the
    ambient part of the PRT bake (t₀/(π·Y₀) of a 1-band transfer), ≈ (4/S) Σ_{n·ω>0} V·(n·ω)."""
    dirs = sphere_directions(n_directions)
    vis = visibility(points, triangles, normals, dirs, offset, vertices, progress, method=method)
    N = np.asarray(normals, np.float64)
    if vertices is not None:
        N = N[vertices]
    return np.clip(transfer.ambient_occlusion(transfer.transfer_from_visibility(N, dirs, vis, 1)), 0.0, 1.0)


def bake_transfer_steps(points, triangles, normals, samples: int = transfer.DEFAULT_SAMPLES,
                        bands: int = transfer.DEFAULT_BANDS, offset: float = 1e-3, method: str = "auto"):
    """Generator: yields (done, total) while ray casting, returns the transfer (N, bands²)."""
    transfer.check_bands(bands)
    transfer.check_samples(samples)
    dirs = sphere_directions(samples)
    vis = yield from visibility_steps(points, triangles, normals, dirs, offset, method=method)
    return transfer.transfer_from_visibility(normals, dirs, vis, bands)


def bake_transfer(points, triangles, normals, samples: int = transfer.DEFAULT_SAMPLES,
                  bands: int = transfer.DEFAULT_BANDS, offset: float = 1e-3, progress=None, cancel=None, jobs: int = 1, method: str = "auto") -> np.ndarray:
    """Occlusion-only transfer (N, bands²) by BVH ray casting (see ``core.prt.transfer``).

    The ``"embree"`` and ``"batch"`` methods use every core by themselves. With
    ``method="loop"``, ``jobs`` > 1 splits the vertices over that many forked processes
    (CLI/benchmarks; not from Blender's UI).
    """
    method = resolve_method(method)
    if jobs <= 1 or method != "loop":
        return drain(bake_transfer_steps(points, triangles, normals, samples, bands, offset, method), progress,
                     cancel)
    transfer.check_bands(bands)
    transfer.check_samples(samples)
    # imported only here: in Debian's Blender 3.4 merely importing concurrent.futures' process
    # pool makes Blender crash at exit (addon_utils.disable_all)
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
    return transfer.transfer_from_visibility(normals, dirs, vis, bands)


_PARALLEL = None


def _visibility_part(vertices):
    points, triangles, normals, dirs, offset = _PARALLEL
    return drain(visibility_steps(points, triangles, normals, dirs, offset, vertices, method="loop"))
