"""Inspect a fitted face (albedo, shading, shadowing, full, difference to the photo),
show target vs fitted landmarks, and export the fit (.rps, albedo image)."""
from __future__ import annotations

import json

import bpy
import numpy as np
from bpy.props import EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from ..blender import faces, view
from ..blender.images import read_image, write_png
from ..blender.compat import node_tree
from ..core import projection as pj
from ..core import sh
from ..core.errors import MomoError
from ..core.mesh import vertex_normals
from ..core.params import ColorTransform, SphericalHarmonicsLight
from ..core.params_io import from_json, write_rps
from ..core.renderer import MoMoRenderer, PRTRenderer
from ..core.transfer_model import read_transfer_model

INSPECT_ATTRIBUTE = "inspect"
INSPECT_MATERIAL = "MoMo inspect"
LANDMARK_COLLECTION = "MoMo landmarks"
MODES = [
    ("ALBEDO", "Albedo", "The fitted albedo (the material, lit by the SH world in Material/Rendered view)"),
    ("SHADING", "Shading", "Irradiance only: the light the surface receives (with self-shadowing if PRT)"),
    ("SHADOWING", "Shadowing", "PRT shading ÷ local shading (1 = unshadowed), or the baked ambient occlusion"),
    ("FULL", "Full", "Albedo × shading, as the fitter renders it"),
    ("DIFFERENCE", "Difference", "|rendered − photo| at every visible vertex (×4)"),
]


def _fit_params(obj):
    if not obj.momo_prt.fit_rps:
        raise MomoError(f"'{obj.name}' has no fit yet (MoMo-PRT > Fit)")
    return from_json(json.loads(obj.momo_prt.fit_rps))


def _transfer(context, model):
    path = bpy.path.abspath(context.scene.momo_prt.transfer_model_path)
    if not path:
        return None
    tm = read_transfer_model(path)
    try:
        tm.check_model(model)
    except MomoError:
        return None
    return tm


def vertex_shading(context, obj, params, mode):
    """Per-vertex RGB (N, 3) of an inspect mode, from the face's model and the fit."""
    model = faces.load_model(obj.momo_prt.model_path)
    if context.scene.momo_prt.fit_use_prt and context.scene.momo_prt.deluminated_model_path:
        delum = faces.load_model(bpy.path.abspath(context.scene.momo_prt.deluminated_model_path))
        if delum.n_vertices == model.n_vertices:
            model = delum
    points = model.shape_points(params.momo.shape or None)
    albedo = model.colors(params.momo.color or None)
    n_world = vertex_normals(points, model.triangles) @ pj.pose_rotation(params.pose).T
    L = params.environment_map.array
    local = sh.lambert_shading(n_world, np.ones_like(albedo), L)
    tm = _transfer(context, model)
    if tm is not None:
        shading = PRTRenderer(model, tm).vertex_radiance(params.with_momo(params.momo.copy_with(color=())))
        shading = shading / np.maximum(model.colors(), 1e-6)      # radiance of albedo 1
    else:
        shading = local
    if mode == "ALBEDO":
        return albedo
    if mode == "SHADING":
        return shading
    if mode == "SHADOWING":
        if tm is not None:
            return np.clip(shading / np.where(np.abs(local) > 1e-6, local, 1e-6), 0.0, 1.5)
        if "ambient_occlusion" in obj.data.color_attributes:
            data = obj.data.color_attributes["ambient_occlusion"].data
            buf = np.empty(len(data) * 4, np.float32)
            data.foreach_get("color", buf)
            return buf.reshape(-1, 4)[:, :3]
        raise MomoError("shadowing needs a transfer model (or a baked transfer) for this face")
    full = albedo * shading
    if mode == "FULL":
        return full
    # difference to the photo at visible vertices
    image = bpy.data.images.get("MoMo fit target")
    if image is None:
        raise MomoError("no target photo: fit the face first")
    target = read_image(bpy.path.abspath(image.filepath))
    win = pj.project(params, points)
    H, W = target.shape[:2]
    x, y = np.round(win[:, 0]).astype(int), np.round(win[:, 1]).astype(int)
    inside = (x >= 0) & (x < W) & (y >= 0) & (y < H) & (n_world[:, 2] > 0)
    out = np.zeros_like(full)
    out[inside] = np.abs(full[inside] - target[y[inside], x[inside], :3]) * 4
    return out


def _inspect_material():
    mat = bpy.data.materials.get(INSPECT_MATERIAL)
    if mat is not None:
        return mat
    mat = bpy.data.materials.new(INSPECT_MATERIAL)
    nodes, links = node_tree(mat, clear=True)
    out = nodes.new("ShaderNodeOutputMaterial")
    emit = nodes.new("ShaderNodeEmission")
    attr = nodes.new("ShaderNodeVertexColor")
    attr.layer_name = INSPECT_ATTRIBUTE
    links.new(attr.outputs["Color"], emit.inputs["Color"])
    links.new(emit.outputs["Emission"], out.inputs["Surface"])
    return mat


class MOMO_PRT_OT_inspect(bpy.types.Operator):
    """Show one aspect of the fitted face in its colours (Solid: Color › Attribute;
    Material Preview and Rendered use an unlit material; Albedo restores the lit one)"""

    bl_idname = "momo_prt.inspect"
    bl_label = "Inspect"
    bl_options = {"REGISTER", "UNDO"}

    mode: EnumProperty(name="Mode", items=MODES, default="ALBEDO")

    @classmethod
    def poll(cls, context):
        return faces.is_face(context.active_object) and not context.window_manager.momo_prt.is_running

    def execute(self, context):
        obj = context.active_object
        try:
            params = _fit_params(obj)
            rgb = vertex_shading(context, obj, params, self.mode)
        except MomoError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        me = obj.data
        if self.mode == "ALBEDO":
            me.color_attributes.active_color = me.color_attributes[faces.ALBEDO_ATTRIBUTE]
            me.materials[0] = bpy.data.materials.get(faces.MATERIAL_NAME) or me.materials[0]
        else:
            attr = me.color_attributes.get(INSPECT_ATTRIBUTE) or me.color_attributes.new(
                INSPECT_ATTRIBUTE, "FLOAT_COLOR", "POINT")
            rgba = np.ones((len(rgb), 4), np.float32)
            rgba[:, :3] = rgb
            attr.data.foreach_set("color", rgba.ravel())
            me.color_attributes.active_color = attr
            me.materials[0] = _inspect_material()
        me.update()
        context.scene.momo_prt.inspect_mode = self.mode
        return {"FINISHED"}


class MOMO_PRT_OT_show_landmarks(bpy.types.Operator):
    """Place target (red) and fitted (green) landmarks as empties: fitted ones on the face,
    target ones on the camera rays through their pixels at the same depth"""

    bl_idname = "momo_prt.show_landmarks"
    bl_label = "Show Landmarks"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(name="Landmarks", subtype="FILE_PATH", description="Target TLMS (default: the panel's)")

    @classmethod
    def poll(cls, context):
        return faces.is_face(context.active_object)

    def execute(self, context):
        from ..core.landmarks import read_tlms
        obj = context.active_object
        try:
            params = _fit_params(obj)
            path = bpy.path.abspath(self.filepath or context.scene.momo_prt.fit_landmarks)
            targets = {lm.name: lm.point for lm in read_tlms(path, 2) if lm.visible}
        except MomoError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        model = faces.load_model(obj.momo_prt.model_path)
        coll = bpy.data.collections.get(LANDMARK_COLLECTION)
        if coll is None:
            coll = bpy.data.collections.new(LANDMARK_COLLECTION)
            context.scene.collection.children.link(coll)
        for o in list(coll.objects):
            bpy.data.objects.remove(o)
        pts = model.shape_points(params.momo.shape or None)
        M = view.face_matrix(params.pose)
        cam = view.camera_matrix(params.view)
        n = 0
        for name, (x, y) in targets.items():
            if name not in model.landmarks:
                continue
            p_model = pts[model.landmarks[name].vertex]
            fitted_world = M[:3, :3] @ p_model + M[:3, 3]
            # target: the point on the pixel's ray at the fitted landmark's eye depth
            eye = pj.eye_points(params, p_model[None])[0]
            c = params.camera
            W, H = params.image_size.width, params.image_size.height
            xn = (x - W / 2 - W / 2 * c.principal_point[0]) / (c.focal_length / c.sensor_size[0] * W)
            yn = -(y - H / 2 + H / 2 * c.principal_point[1]) / (c.focal_length / c.sensor_size[1] * H)
            eye_t = np.array([xn * -eye[2], yn * -eye[2], eye[2]])
            target_world = cam[:3, :3] @ eye_t * faces.MM_TO_BLENDER_UNITS + cam[:3, 3]
            for kind, pos, colour in (("fitted", fitted_world, (0.1, 0.9, 0.2, 1)), ("target", target_world,
                                                                                    (0.95, 0.1, 0.1, 1))):
                e = bpy.data.objects.new(f"{kind}: {name}", None)
                e.empty_display_type = "SPHERE"
                e.empty_display_size = 0.0015
                e.location = [float(v) for v in pos]
                e.color = colour
                coll.objects.link(e)
            n += 1
        self.report({"INFO"}, f"{n} landmark pairs in collection '{LANDMARK_COLLECTION}'")
        return {"FINISHED"}


class _FitExport:
    """Exports of a fitted face (needs a fit result on the active face)."""

    @classmethod
    def poll(cls, context):
        return faces.is_face(context.active_object) and bool(context.active_object.momo_prt.fit_rps)


class MOMO_PRT_OT_export_rps(_FitExport, bpy.types.Operator, ExportHelper):
    """Write the fitted render parameters as a scalismo-faces .rps file (V4)"""

    bl_idname = "momo_prt.export_rps"
    bl_label = "Export Parameters (.rps)"
    filename_ext = ".rps"
    filter_glob: StringProperty(default="*.rps", options={"HIDDEN"})

    def execute(self, context):
        write_rps(bpy.path.abspath(self.filepath), _fit_params(context.active_object))
        self.report({"INFO"}, f"parameters written to {self.filepath}")
        return {"FINISHED"}


class MOMO_PRT_OT_export_albedo(_FitExport, bpy.types.Operator, ExportHelper):
    """Render the fitted albedo (ambient white light, the fit's camera) to a PNG"""

    bl_idname = "momo_prt.export_albedo"
    bl_label = "Export Albedo Image"
    filename_ext = ".png"
    filter_glob: StringProperty(default="*.png", options={"HIDDEN"})

    def execute(self, context):
        obj = context.active_object
        params = _fit_params(obj).with_environment_map(SphericalHarmonicsLight.ambient_white()).with_color_transform(
            ColorTransform.neutral())
        model = faces.load_model(obj.momo_prt.model_path)
        img = MoMoRenderer(model).render(params)
        write_png(bpy.path.abspath(self.filepath), img)
        self.report({"INFO"}, f"albedo image written to {self.filepath}")
        return {"FINISHED"}


classes = (MOMO_PRT_OT_inspect, MOMO_PRT_OT_show_landmarks, MOMO_PRT_OT_export_rps, MOMO_PRT_OT_export_albedo)
