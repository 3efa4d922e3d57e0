"""Occlusion rays for the transfer bake, independent of the ray caster.

A caster is any object with ``hits(origins (R, 3), directions (R, 3)) -> (R,) bool`` (True where
the ray hits the mesh at a positive distance) that is also a context manager: Intel Embree
(:mod:`.embree`, here in core: no Blender needed, so a worker process can bake) or Blender's
BVH (``blender.batch_raycast``). Conventions: ray origins sit ``offset`` × the bounding-box
diagonal above the surface along the vertex normal; only directions with n·ω > 0 are cast.
"""
from __future__ import annotations

import numpy as np

from . import transfer
from .embree import EmbreeRayCaster
from ..steps import drive

BATCH_RAYS = 1 << 20   # rays per batch (progress / cancel granularity)


def ray_setup(points, normals, directions, offset, vertices=None):
    """(origins (V, 3), directions (S, 3), upper (V, S)): the rays of each vertex and which
    directions are cast (n·ω > 0)."""
    P = np.asarray(points, np.float64)
    N = np.asarray(normals, np.float64)
    dirs = np.asarray(directions, np.float64)
    eps = offset * float(np.linalg.norm(P.max(0) - P.min(0)))
    if vertices is not None:
        P, N = P[vertices], N[vertices]
    return P + eps * N, dirs, (N @ dirs.T) > 0.0


def visibility_batched_steps(points, triangles, normals, directions, offset, vertices, make_caster,
                             batch_rays=BATCH_RAYS):
    """Generator: yields (done, total) vertices per batch of about ``batch_rays`` rays and
    returns the (V, S) visibility (True where the ray escapes); ``make_caster(points,
    triangles)`` gives the caster."""
    origins, dirs, upper = ray_setup(points, normals, directions, offset, vertices)
    origins, dirs32 = origins.astype(np.float32), dirs.astype(np.float32)
    columns = np.arange(len(dirs), dtype=np.intp)
    out = np.zeros(upper.shape, bool)
    counts = upper.sum(1)
    per_vertex = np.cumsum(counts)
    n_batches = max(1, -(-int(per_vertex[-1] if len(origins) else 0) // batch_rays))
    bounds = np.unique(np.r_[0, np.searchsorted(per_vertex, np.arange(1, n_batches) * batch_rays), len(origins)])
    with make_caster(points, triangles) as caster:
        for start, stop in zip(bounds[:-1], bounds[1:]):
            yield int(start), len(origins)
            mask = upper[start:stop]
            # rays in row-major (vertex, direction) order: one vertex's rays stay together,
            # which keeps the BVH traversal coherent (direction-major order is 2x slower)
            ray_dirs = np.take(dirs32, np.broadcast_to(columns, mask.shape)[mask], axis=0)
            out[start:stop][mask] = ~caster.hits(np.repeat(origins[start:stop], counts[start:stop], 0), ray_dirs)
    yield len(origins), len(origins)
    return out


def embree_transfer(points, triangles, normals, samples: int = transfer.DEFAULT_SAMPLES,
                    bands: int = transfer.DEFAULT_BANDS, offset: float = 1e-3) -> np.ndarray:
    """The occlusion-only transfer (N, bands²) with Embree; the same as Blender's ray caster
    with method ``embree`` (``blender.raycast``)."""
    transfer.check_bands(bands)
    transfer.check_samples(samples)
    dirs = transfer.sphere_directions(samples)
    visible = drive(visibility_batched_steps(points, triangles, normals, dirs, offset, None, EmbreeRayCaster))
    return transfer.transfer_from_visibility(normals, dirs, visible, bands)
