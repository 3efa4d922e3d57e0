"""The shading decomposition of a fitted face, per vertex: what "Inspect" shows.

Modes (``INSPECT_MODES``: id, label, tooltip — the one list the operator, its scene property
and the panel use): albedo; shading (irradiance of albedo 1 — with self-shadowing when a
transfer model is given); shadowing (PRT shading ÷ local shading, 1 = unshadowed, clipped to
[0, 1.5]; without a transfer model the baked ambient occlusion); full (albedo × shading, as the
fitter renders it); difference (|full − photo| × 4 at the vertices facing the camera, sampled
at their nearest pixel). Colours are linear RGB, vertex order as the model's.
"""
from __future__ import annotations

import numpy as np

from . import projection, sh
from ..errors import MomoError
from ..model.mesh import vertex_normals
from .colormap import colormap, nice_scale
from .renderer import PRTRenderer

INSPECT_MODES = [
    ("ALBEDO", "Albedo", "The fitted albedo (the material, lit by the SH world in Material/Rendered view)"),
    ("SHADING", "Shading", "Irradiance only: the light the surface receives (with self-shadowing if PRT)"),
    ("SHADOWING", "Shadowing", "PRT shading ÷ local shading (1 = unshadowed), or the baked ambient occlusion"),
    ("FULL", "Full", "Albedo × shading, as the fitter renders it"),
    ("DIFFERENCE", "Difference", "|rendered − photo| at every visible vertex (×4)"),
    ("SHAPE_UNCERTAINTY", "Shape uncertainty",
     "Posterior std of each vertex's position as the face lies over the photo (fit with posterior samples): "
     "dark blue 0 → yellow at the panel's scale"),
    ("COLOR_UNCERTAINTY", "Colour uncertainty",
     "Posterior std of each vertex's albedo (fit with posterior samples): dark blue 0 → yellow at the panel's scale"),
]
UNCERTAINTY_MODES = {"SHAPE_UNCERTAINTY": "position_std", "COLOR_UNCERTAINTY": "albedo_std"}


def uncertainty_scale(values) -> float:
    """The colour scale's top of an uncertainty map: the 99th percentile rounded up to 1, 2, 2.5
    or 5 × 10ᵏ (what the legend shows)."""
    return nice_scale(float(np.percentile(values, 99)))


def uncertainty_colors(values) -> np.ndarray:
    """Per-vertex RGB (N, 3) of an uncertainty map: the ramp of ``uncertainty.colormap`` over
    0 … ``uncertainty_scale(values)``."""
    v = np.asarray(values, np.float64)
    return colormap(v / uncertainty_scale(v))


def vertex_shading(model, params, mode, transfer_model=None, ambient_occlusion=None, target=None, uncertainty=None):
    """Per-vertex RGB (N, 3) of an inspect ``mode`` for the fit ``params`` of ``model``.

    ``ambient_occlusion`` (N, 3): the shadowing shown without a transfer model; ``target``
    (H, W, 3|4): the photo, for the difference; ``uncertainty``: {"position_std": (N,),
    "albedo_std": (N,)} of the fit's posterior samples, for the uncertainty modes."""
    if mode not in {m[0] for m in INSPECT_MODES}:
        raise MomoError(f"unknown inspect mode '{mode}'")
    if mode in UNCERTAINTY_MODES:
        if not uncertainty or UNCERTAINTY_MODES[mode] not in uncertainty:
            raise MomoError("no posterior samples: fit with Posterior samples > 0 (Fit > Options)")
        return uncertainty_colors(uncertainty[UNCERTAINTY_MODES[mode]])
    points = model.shape_points(params.momo.shape or None,
                                (params.momo.expression or None) if model.has_expression else None)
    albedo = model.colors(params.momo.color or None)
    if mode == "ALBEDO":
        return albedo
    n_world = vertex_normals(points, model.triangles) @ projection.pose_rotation(params.pose).T
    local = sh.lambert_shading(n_world, np.ones_like(albedo), params.environment_map.array)
    if transfer_model is not None:
        shading = PRTRenderer(model, transfer_model).vertex_radiance(params.with_momo(params.momo.copy_with(color=())))
        shading = shading / np.maximum(model.colors(), 1e-6)      # radiance of albedo 1
    else:
        shading = local
    if mode == "SHADING":
        return shading
    if mode == "SHADOWING":
        if transfer_model is not None:
            return np.clip(shading / np.where(np.abs(local) > 1e-6, local, 1e-6), 0.0, 1.5)
        if ambient_occlusion is not None:
            return np.asarray(ambient_occlusion, np.float64)
        raise MomoError("shadowing needs a transfer model (or a baked transfer) for this face")
    full = albedo * shading
    if mode == "FULL":
        return full
    if target is None:
        raise MomoError("no target photo: fit the face first")
    win = projection.project(params, points)
    H, W = target.shape[:2]
    x, y = np.round(win[:, 0]).astype(int), np.round(win[:, 1]).astype(int)
    inside = (x >= 0) & (x < W) & (y >= 0) & (y < H) & (n_world[:, 2] > 0)
    out = np.zeros_like(full)
    out[inside] = np.abs(full[inside] - target[y[inside], x[inside], :3]) * 4
    return out
