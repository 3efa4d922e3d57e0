"""Bpy side of the photo textures: the face's UV map, the texture images (packed into the
.blend) and the textured material (core/texture/photo_texture.py computes the textures).

Material "MoMo textured": Image Texture (UV map ``UV_MAP``) → Principled BSDF base colour
(roughness 0.6), so the de-lit albedo relights under any world/HDRI in Material Preview,
EEVEE and Cycles; a Mix Shader with an Emission of the same image shows a texture unlit
(the photo texture carries its own light, the difference image is not a colour). Images hold
the model's linear values as they are (colour space Non-Color, as the albedo attribute).
"""
from __future__ import annotations

import bpy
import numpy as np

from .compat import node_tree
from .images import NON_COLOR
from ..core.errors import MomoError
from ..core.texture.uv import CornerUV

UV_MAP = "MoMo UV"
MATERIAL = "MoMo textured"
# texture kinds: (id, image name, label, tooltip, shown unlit)
TEXTURES = [
    ("ALBEDO", "MoMo albedo texture", "De-lit",
     "The photo with the fitted light (and, with PRT, the self-shadowing) divided out: relit by the world", False),
    ("PHOTO", "MoMo photo texture", "Photo", "The photo projected onto the face, its lighting included (unlit)", True),
    ("ALBEDO_LOCAL", "MoMo albedo texture (local)", "De-lit local",
     "De-lit with local shading only: the self-shadows stay in the texture", False),
    ("DIFFERENCE", "MoMo de-lighting difference", "PRT − local",
     "|PRT − local de-lit albedo| × 4: where self-shadowing was divided out (unlit)", True),
]
TEXTURE_ITEMS = [(k, label, tip) for k, _, label, tip, _ in TEXTURES]


def write_uv_map(me, uv, name: str = UV_MAP):
    """A UV map: with a per-vertex layout (N, 2) each loop at its vertex's UV (no seams); with
    a source's own layout (``CornerUV``, seams) each loop at its triangle corner's UV — the face
    meshes' loops are their triangles' corners in order (``faces.build_mesh``)."""
    layer = me.uv_layers.get(name) or me.uv_layers.new(name=name)
    if isinstance(uv, CornerUV):
        if len(me.loops) != uv.corners.size:
            raise MomoError(f"the UV layout has {uv.corners.size} corners, the mesh {len(me.loops)} loops")
        per_loop = np.asarray(uv.uvs, np.float32)[np.asarray(uv.corners).ravel()]
    else:
        loops = np.empty(len(me.loops), np.int64)
        me.loops.foreach_get("vertex_index", loops)
        per_loop = np.asarray(uv, np.float32)[loops]
    layer.data.foreach_set("uv", per_loop.ravel())
    me.uv_layers.active = layer
    return layer


def read_uv_map(me, name: str = UV_MAP) -> np.ndarray:
    """Per-loop UVs (L, 2) of a UV map."""
    a = np.empty(len(me.loops) * 2, np.float32)
    me.uv_layers[name].data.foreach_get("uv", a)
    return a.reshape(-1, 2)


def image_from_array(name: str, rgb: np.ndarray, pack: bool = True):
    """An RGBA byte image from (S, S, 3) values (row 0 = top), replacing one of that name;
    packed and with a fake user, so that it is saved with the .blend."""
    h, w = rgb.shape[:2]
    old = bpy.data.images.get(name)
    if old is not None:
        bpy.data.images.remove(old)
    img = bpy.data.images.new(name, w, h, alpha=False, float_buffer=False)
    img.colorspace_settings.name = NON_COLOR      # first: changing it later regenerates the pixels
    img.use_fake_user = True                      # kept in the .blend while the material shows another
    px = np.ones((h, w, 4), np.float32)
    px[..., :3] = np.clip(rgb[::-1], 0.0, 1.0)   # Blender's row 0 is the bottom
    img.pixels.foreach_set(px.ravel())
    if pack:
        img.pack()
    else:
        img.update()
    return img


def image_array(img) -> np.ndarray:
    """(H, W, 3) values of an image, row 0 = top."""
    w, h = img.size
    a = np.empty(w * h * img.channels, np.float32)
    img.pixels.foreach_get(a)
    return a.reshape(h, w, img.channels)[::-1, :, :3].astype(np.float64)


def textured_material(image, unlit: bool = False):
    """The material "MoMo textured" showing ``image`` (relit through the Principled BSDF, or
    unlit through the emission)."""
    mat = bpy.data.materials.get(MATERIAL)
    if mat is None:
        mat = bpy.data.materials.new(MATERIAL)
        nodes, links = node_tree(mat, clear=True)
        out = nodes.new("ShaderNodeOutputMaterial")
        out.location = (500, 0)
        mix = nodes.new("ShaderNodeMixShader")
        mix.name = "unlit"
        mix.location = (300, 0)
        bsdf = nodes.new("ShaderNodeBsdfPrincipled")
        bsdf.location = (0, 150)
        bsdf.inputs["Roughness"].default_value = 0.6
        emit = nodes.new("ShaderNodeEmission")
        emit.location = (0, -250)
        tex = nodes.new("ShaderNodeTexImage")
        tex.name = "texture"
        tex.location = (-400, 0)
        uvn = nodes.new("ShaderNodeUVMap")
        uvn.uv_map = UV_MAP
        uvn.location = (-600, 0)
        links.new(uvn.outputs["UV"], tex.inputs["Vector"])
        links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
        links.new(tex.outputs["Color"], emit.inputs["Color"])
        links.new(bsdf.outputs[0], mix.inputs[1])
        links.new(emit.outputs[0], mix.inputs[2])
        links.new(mix.outputs[0], out.inputs["Surface"])
    nodes, _ = node_tree(mat)
    nodes["texture"].image = image
    nodes["unlit"].inputs["Fac"].default_value = 1.0 if unlit else 0.0
    return mat


def show_texture(context, obj, kind: str) -> None:
    """Put texture ``kind`` (``TEXTURES``) on the face: its material, and Solid views set to
    show textures."""
    entry = next(t for t in TEXTURES if t[0] == kind)
    img = bpy.data.images.get(entry[1])
    if img is None:
        raise KeyError(entry[1])
    mat = textured_material(img, unlit=entry[4])
    me = obj.data
    if len(me.materials):
        me.materials[0] = mat
    else:
        me.materials.append(mat)
    for area in (context.screen.areas if context.screen else ()):
        if area.type == "VIEW_3D":
            area.spaces.active.shading.color_type = "TEXTURE"
