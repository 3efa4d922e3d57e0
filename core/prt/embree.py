"""Occlusion rays with Intel Embree (the ``embreex`` wheel), where it is installed.

Embree's occlusion query ("does the ray hit anything at t > 0?") is the question the
transfer bake asks, and answers it without finding the closest hit. ``embreex`` releases
the GIL inside a query, so a few Python threads cast disjoint slices of the rays in
parallel. Wheels exist for Linux x64 and Windows x64; elsewhere (macOS arm64, Blender's
own Python without the wheel) :func:`available` is False and Blender's ray caster falls back to
its BVH (``blender.batch_raycast``). Both give the same answer on generic geometry.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

_OCCLUDED = 0      # embreex's "OCCLUDED" query: 0 where the ray hits, -1 where it escapes


def available() -> bool:
    try:
        import embreex.mesh_construction  # noqa: F401
        import embreex.rtcore_scene  # noqa: F401
    except Exception:   # ImportError, or a wheel built for another NumPy ABI
        return False
    return True


class EmbreeRayCaster:
    """Occlusion ray casts against one triangle mesh (single precision, like Embree).

    ``hits(origins, directions)`` → (R,) bool, True where the ray hits the mesh at any
    positive distance. ``threads`` defaults to the number of CPUs.
    """

    def __init__(self, points, triangles, threads: int | None = None):
        # embreex is optional (see available()): imported when a caster is made
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
        self._scene = rtcore_scene.EmbreeScene()
        corners = np.asarray(points, np.float32)[np.asarray(triangles, np.int64)]
        self._mesh = TriangleMesh(self._scene, np.ascontiguousarray(corners))
        self.threads = max(1, threads or os.cpu_count() or 1)

    def _run(self, origins, directions):
        return self._scene.run(origins, directions, query="OCCLUDED") == _OCCLUDED

    def hits(self, origins, directions) -> np.ndarray:
        o = np.ascontiguousarray(np.asarray(origins).reshape(-1, 3), np.float32)
        d = np.ascontiguousarray(np.asarray(directions).reshape(-1, 3), np.float32)
        if len(o) == 0:
            return np.zeros(0, bool)
        if self.threads == 1 or len(o) < 4096:
            return self._run(o, d)
        bounds = np.linspace(0, len(o), self.threads + 1).astype(int)
        with ThreadPoolExecutor(self.threads) as pool:
            parts = pool.map(lambda ab: self._run(o[ab[0]:ab[1]], d[ab[0]:ab[1]]), zip(bounds[:-1], bounds[1:]))
            return np.concatenate(list(parts))

    def close(self):
        self._scene = self._mesh = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
