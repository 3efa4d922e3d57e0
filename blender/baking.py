"""The one place that chooses how SH occlusion transfer is baked.

Backends: ``"bvh"`` — the CPU ray caster (occlusion only; kernel ``method`` auto | embree |
batch | loop, see ``raycast``) — or ``"cycles"`` — Cycles DIFFUSE bakes (``device`` CPU | GPU;
``bounces`` > 0 adds interreflections). Both give the transfer (N, bands²) of core.prt.transfer.

The bake modules are imported where a bake runs: ``cycles_bake`` needs bpy, and this module is
imported by every CLI command, which must run (``info``, ``params``, …) in a Python without Blender.
"""
from __future__ import annotations

from ..core.errors import MomoError

BACKENDS = ("bvh", "cycles")


def check(backend: str, bounces: int = 0) -> None:
    if backend not in BACKENDS:
        raise MomoError(f"unknown bake backend '{backend}' (choose {' or '.join(BACKENDS)})")
    if backend == "bvh" and bounces:
        raise MomoError("light bounces need the Cycles backend; the bvh ray caster is occlusion only (bounces 0)")


def bake_steps(backend, points, triangles, normals, samples, bands, bounces=0, device="CPU", method="auto"):
    """The bake as a generator of (done, total) progress; returns the transfer."""
    check(backend, bounces)
    if backend == "cycles":
        from . import cycles_bake
        return cycles_bake.bake_transfer_steps(points, triangles, normals, samples, bands, bounces, device)
    from . import raycast
    return raycast.bake_transfer_steps(points, triangles, normals, samples, bands, method=method)


def bake_function(backend, samples, bands, bounces=0, device="CPU", method="auto", jobs=1, progress=None):
    """``bake(points, triangles, normals) -> transfer`` for the transfer-model builder and the
    CLI (``jobs`` > 1: forked processes for the ``loop`` kernel)."""
    check(backend, bounces)
    from . import raycast

    def bake(points, triangles, normals):
        if backend == "bvh" and jobs > 1:
            return raycast.bake_transfer(points, triangles, normals, samples, bands, progress=progress, jobs=jobs,
                                         method=method)
        return raycast.drain(bake_steps(backend, points, triangles, normals, samples, bands, bounces, device, method),
                             progress)
    return bake


def require_ray_casting() -> None:
    """Fail with one line when Blender's mathutils (and so ray casting) is unavailable."""
    try:
        from . import raycast
        raycast.load_mathutils()
    except ImportError:
        raise MomoError("ray casting needs Blender (mathutils / Cycles): run it with blender -b -P cli.py "
                        "or the bpy venv") from None
