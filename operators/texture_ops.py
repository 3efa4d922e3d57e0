"""Bake the fitted face's photo textures (photo, de-lit local / PRT, their difference), show
them, and export the textured face (the same files as ``cli.py texture``)."""
from __future__ import annotations

import json
import os

import bpy
from bpy.props import EnumProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from ..blender import faces, textures
from ..blender.images import read_image
from ..core.texture import asset_export, photo_texture
from ..core.texture.uv import layout_for
from ..core.errors import MomoError
from ..core.files.params_io import from_json
from ..core.files.output_set import OutputSet
from ..core.fitting.problem.inputs import FitInputs
from ..core.files.transfer_model_io import read_transfer_model
from .common import FACE_MASK_IMAGE, active_face, poll_active_face


def _fit_inputs(obj):
    """(model path, photo path, transfer model path or '') of the face's last fit."""
    p = obj.momo_prt
    if not p.fit_rps:
        raise MomoError(f"'{obj.name}' has no fit yet (MoMo-PRT > Fit)")
    inputs = FitInputs.from_json(p.fit_inputs) if p.fit_inputs else None
    image = inputs.image if inputs else ""
    if not image or not os.path.isfile(image):
        raise MomoError(f"the fitted photo is missing: '{image}'")
    return inputs.model or p.model_path, image, inputs.transfer_model or ""


def bake_textures(obj, size: int, use_prt: bool = True):
    """(model, params, uv, FaceTextures) of the face's last fit."""
    model_path, image_path, tm_path = _fit_inputs(obj)
    model = faces.load_model(model_path)
    params = from_json(json.loads(obj.momo_prt.fit_rps))
    tm = read_transfer_model(tm_path) if (use_prt and tm_path) else None
    uv = layout_for(model, model_path)
    photo = read_image(image_path)
    mask = bpy.data.images.get(FACE_MASK_IMAGE) if obj.momo_prt.fit_occluded >= 0 else None
    face = None
    if mask is not None and tuple(mask.size) == (photo.shape[1], photo.shape[0]):
        face = textures.image_array(mask)[..., 0]      # the fit's segmentation: occluders left out
    return model, params, uv, photo_texture.bake(model, params, photo, uv, tm, photo_texture.TextureOptions(size=size),
                                                 face)


def _size_property():
    return IntProperty(name="Size", default=1024, min=64, max=8192, subtype="PIXEL",
                       description="Texture size (texels per side)")


class MOMO_PRT_OT_bake_photo_texture(bpy.types.Operator):
    """Project the fitted photo onto the face in a UV layout and divide the fitted light out (with
    self-shadowing for a PRT fit): a UV map, packed images and a material that relights"""

    bl_idname = "momo_prt.bake_photo_texture"
    bl_label = "Bake Photo Texture"
    bl_options = {"REGISTER", "UNDO"}

    size: _size_property()

    @classmethod
    def poll(cls, context):
        return poll_active_face(cls, context, needs_fit=True)

    def execute(self, context):
        obj = active_face(context)
        try:
            model, params, uv, result = bake_textures(obj, self.size)
        except (MomoError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        me = obj.data
        if len(me.vertices) != model.n_vertices:
            self.report({"ERROR"}, f"the face has {len(me.vertices)} vertices, the fitted model {model.n_vertices}")
            return {"CANCELLED"}
        textures.write_uv_map(me, uv)
        images = {"ALBEDO": result.albedo, "PHOTO": result.photo}
        if result.albedo_prt is not None:
            images["ALBEDO_LOCAL"] = result.albedo_local
            images["DIFFERENCE"] = result.delighting_difference()
        for kind, name, *_ in textures.TEXTURES:
            if kind in images:
                textures.image_from_array(name, images[kind])
            elif bpy.data.images.get(name) is not None:
                bpy.data.images.remove(bpy.data.images[name])     # stale: from an earlier PRT bake
        textures.show_texture(context, obj, "ALBEDO")
        context.scene.momo_prt.texture_mode = "ALBEDO"
        s = result.stats
        self.report({"INFO"}, f"Baked {self.size}² textures ({'PRT' if result.albedo_prt is not None else 'local'} "
                              f"de-lighting): photo on {100 * s['photo_fraction']:.0f}% of the layout")
        return {"FINISHED"}


class MOMO_PRT_OT_show_texture(bpy.types.Operator):
    """Show one of the baked textures on the face"""

    bl_idname = "momo_prt.show_texture"
    bl_label = "Show Texture"
    bl_options = {"REGISTER", "UNDO"}

    kind: EnumProperty(name="Texture", items=textures.TEXTURE_ITEMS, default="ALBEDO")

    @classmethod
    def poll(cls, context):
        return poll_active_face(cls, context, idle=False)

    def execute(self, context):
        try:
            textures.show_texture(context, active_face(context), self.kind)
        except KeyError as e:
            self.report({"ERROR"}, f"no {e.args[0]}: bake the photo texture first"
                                   + (" (with a PRT fit)" if self.kind in ("ALBEDO_LOCAL", "DIFFERENCE") else ""))
            return {"CANCELLED"}
        context.scene.momo_prt.texture_mode = self.kind
        return {"FINISHED"}


class MOMO_PRT_OT_export_textured_face(bpy.types.Operator, ExportHelper):
    """Write the textured face as files: textures (PNG), OBJ + MTL and glTF (.glb), as cli.py texture"""

    bl_idname = "momo_prt.export_textured_face"
    bl_label = "Export Textured Face"
    bl_options = {"REGISTER"}

    filename_ext = ""
    use_filter_folder = True
    directory: StringProperty(subtype="DIR_PATH")
    size: _size_property()

    @classmethod
    def poll(cls, context):
        return poll_active_face(cls, context, needs_fit=True)

    def execute(self, context):
        out = bpy.path.abspath(self.directory or os.path.dirname(self.filepath))
        try:
            with OutputSet(out, "export textured face", {"size": self.size}) as outputs:
                model, params, uv, result = bake_textures(active_face(context), self.size)
                paths = asset_export.write_textured_face(outputs.folder, model, params, uv, result)
                out, note = outputs.commit()
        except (MomoError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        if note:
            self.report({"INFO"}, note)
        self.report({"INFO"}, f"Wrote {len(paths)} files to {out}")
        return {"FINISHED"}


classes = (MOMO_PRT_OT_bake_photo_texture, MOMO_PRT_OT_show_texture, MOMO_PRT_OT_export_textured_face)
