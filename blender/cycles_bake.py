"""PRT transfer baked with Cycles: the world emits SH basis functions, a DIFFUSE bake reads
the shadowed, cosine-weighted integral at every vertex.

Recipe (blender-extension-notes §9, verified there): the world is an equirectangular
float image (Non-Color, set before the pixels are written) holding three SH basis
functions in R, G, B; its importance sampling is off (negative lobes bake to 0 in
Blender 3.4 otherwise); adaptive sampling and denoising are off. A DIFFUSE bake with
the DIRECT pass only (+ INDIRECT for bounces > 0) and no colour pass into a FLOAT_COLOR
point attribute returns (1/π)∫ L(ω) V(ω) max(0, n·ω) dω, so tᵢ = π × baked value.

The mesh is baked in a throwaway scene with an identity transform, in model
coordinates, so world directions are model-frame directions. Nothing of the user's
scene is changed; everything temporary is removed afterwards, also on errors.
"""
from __future__ import annotations

import math

import bpy
import numpy as np

from ..core.prt import transfer
from ..core.render import sh
from .compat import node_tree
from .faces import build_mesh
from .raycast import drain

ENV_SIZE = (256, 128)


def basis_environment(indices, width=ENV_SIZE[0], height=ENV_SIZE[1]) -> np.ndarray:
    """RGBA float32 (height, width, 4), row 0 = bottom: Y_{indices[c]}(ω) in channel c."""
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    phi = (0.5 - u) * 2 * math.pi
    lat = (v - 0.5) * math.pi
    LAT, PHI = np.meshgrid(lat, phi, indexing="ij")
    d = np.stack([np.cos(LAT) * np.cos(PHI), np.cos(LAT) * np.sin(PHI), np.sin(LAT)], -1).reshape(-1, 3)
    Y = sh.basis(d, max(indices) + 1)
    out = np.zeros((height * width, 4), np.float32)
    out[:, 3] = 1.0
    for c, i in enumerate(indices):
        out[:, c] = Y[:, i]
    return out.reshape(height, width, 4)


class _TempBakeScene:
    """A scene with one mesh object, a diffuse material and an SH world; removed on exit."""

    def __init__(self, points, triangles, albedo=0.8):
        self.points, self.triangles, self.albedo = points, triangles, albedo

    def __enter__(self):
        self.scene = bpy.data.scenes.new("momo_prt bake")
        self.mesh = build_mesh("momo_prt bake", self.points, self.triangles, np.ones((len(self.points), 3)))
        self.obj = bpy.data.objects.new("momo_prt bake", self.mesh)
        self.scene.collection.objects.link(self.obj)
        self.mat = bpy.data.materials.new("momo_prt bake")
        nodes, mlinks = node_tree(self.mat, clear=True)
        out = nodes.new("ShaderNodeOutputMaterial")
        bsdf = nodes.new("ShaderNodeBsdfDiffuse")
        bsdf.inputs["Color"].default_value = (self.albedo, self.albedo, self.albedo, 1.0)
        mlinks.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
        self.mesh.materials.append(self.mat)
        self.world = bpy.data.worlds.new("momo_prt bake")
        wn, wlinks = node_tree(self.world, clear=True)
        wout = wn.new("ShaderNodeOutputWorld")
        bg = wn.new("ShaderNodeBackground")
        self.env = wn.new("ShaderNodeTexEnvironment")
        self.env.interpolation = "Linear"
        wlinks.new(self.env.outputs["Color"], bg.inputs["Color"])
        wlinks.new(bg.outputs["Background"], wout.inputs["Surface"])
        self.world.cycles.sampling_method = "NONE"
        self.scene.world = self.world
        self.image = bpy.data.images.new("momo_prt bake env", *ENV_SIZE, alpha=False, float_buffer=True)
        self.image.colorspace_settings.name = "Non-Color"      # before writing pixels
        self.env.image = self.image
        self.attr = self.mesh.color_attributes.new("prt_bake", "FLOAT_COLOR", "POINT")
        self.mesh.color_attributes.active_color = self.attr
        return self

    def __exit__(self, *exc):
        for coll, item in ((bpy.data.objects, self.obj), (bpy.data.meshes, self.mesh),
                           (bpy.data.materials, self.mat), (bpy.data.worlds, self.world),
                           (bpy.data.images, self.image), (bpy.data.scenes, self.scene)):
            try:
                coll.remove(item)
            except (ReferenceError, RuntimeError):
                pass


def bake_transfer(points, triangles, normals=None, samples: int = transfer.DEFAULT_SAMPLES,
                  bands: int = transfer.DEFAULT_BANDS, bounces: int = 0, device: str = "CPU", albedo: float = 0.8,
                  progress=None, cancel=None) -> np.ndarray:
    """Transfer (N, bands²) by Cycles bakes (three SH functions per bake); see
    :func:`bake_transfer_steps`."""
    return drain(bake_transfer_steps(points, triangles, normals, samples, bands, bounces, device, albedo),
                 progress, cancel)


def bake_transfer_steps(points, triangles, normals=None, samples: int = transfer.DEFAULT_SAMPLES,
                        bands: int = transfer.DEFAULT_BANDS, bounces: int = 0, device: str = "CPU",
                        albedo: float = 0.8):
    """Generator: one Cycles bake (three SH functions) per step, yielding (done, total);
    returns the transfer (N, bands²).

    ``normals`` is ignored (Cycles uses the mesh's smooth shading normals). ``samples``
    are Cycles samples per bake. With ``bounces`` > 0 the indirect pass adds
    interreflections off a grey diffuse surface of reflectance ``albedo``.
    """
    transfer.check_bands(bands)
    transfer.check_samples(samples)
    if not isinstance(bounces, (int, np.integer)) or bounces < 0:
        raise transfer.MomoError(f"bounces must be a non-negative integer, got {bounces!r}")
    n = transfer.n_coefficients(bands)
    groups = [list(range(i, min(i + 3, n))) for i in range(0, n, 3)]
    out = np.zeros((len(points), n))
    with _TempBakeScene(points, triangles, albedo) as tmp:
        sc = tmp.scene
        sc.render.engine = "CYCLES"
        sc.cycles.device = device
        sc.cycles.samples = samples
        sc.cycles.use_adaptive_sampling = False
        sc.cycles.use_denoising = False
        sc.cycles.max_bounces = max(bounces, 1)
        sc.cycles.diffuse_bounces = bounces
        bake = sc.render.bake
        bake.target = "VERTEX_COLORS"
        bake.use_pass_direct = True
        bake.use_pass_indirect = bounces > 0
        bake.use_pass_color = False
        passes = {"DIRECT", "INDIRECT"} if bounces > 0 else {"DIRECT"}
        for g, idx in enumerate(groups):
            yield g, len(groups)
            tmp.image.pixels.foreach_set(basis_environment(idx).ravel())
            tmp.image.update()
            with bpy.context.temp_override(scene=sc, view_layer=sc.view_layers[0], active_object=tmp.obj,
                                           object=tmp.obj, selected_objects=[tmp.obj],
                                           selected_editable_objects=[tmp.obj]):
                sc.view_layers[0].objects.active = tmp.obj
                tmp.obj.select_set(True, view_layer=sc.view_layers[0])
                bpy.ops.object.bake(type="DIFFUSE", pass_filter=passes, target="VERTEX_COLORS", use_clear=True)
            buf = np.empty(len(tmp.attr.data) * 4, np.float32)
            tmp.attr.data.foreach_get("color", buf)
            vals = buf.reshape(-1, 4)
            for c, i in enumerate(idx):
                out[:, i] = math.pi * vals[:, c]
        yield len(groups), len(groups)
    return out
