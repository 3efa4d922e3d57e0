"""Inspect a fitted face (albedo, shading, shadowing, full, difference to the photo),
show target vs fitted landmarks, and export the fit (.rps, albedo image)."""
from __future__ import annotations

import json

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from ..blender import faces, shape_keys, view
from ..blender.images import read_image, write_png
from ..blender.compat import node_tree
from ..core.render import projection, shading_modes
from ..core.errors import MomoError
from ..core.render.shading_modes import INSPECT_MODES
from ..core.files.landmarks import read_tlms
from ..core.files.params_io import from_json, write_rps
from ..core.fitting.problem.inputs import FitInputs
from ..core.fitting.running.outputs import estimated_bytes, write_fit_outputs
from ..core.files.output_set import OutputSet
from ..core.fitting.problem.options import as_dict
from ..core.render.renderer import MoMoRenderer
from ..core.files.transfer_model_io import read_transfer_model
from .fit_ops import fit_landmarks, fit_setup
from .common import (BACKGROUND_IMAGE, INSPECT_ATTRIBUTE, INSPECT_MATERIAL, LANDMARK_COLLECTION, SEGMENTATION_IMAGE,
                     active_face, poll_active_face)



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
    """Per-vertex RGB (N, 3) of an inspect mode: the face's model (the deluminated one for a PRT
    fit), its transfer model, baked occlusion and the fit's photo, handed to core.render.shading_modes."""
    model = faces.load_model(obj.momo_prt.model_path)
    if context.scene.momo_prt.fit_use_prt and context.scene.momo_prt.deluminated_model_path:
        delum = faces.load_model(bpy.path.abspath(context.scene.momo_prt.deluminated_model_path))
        if delum.n_vertices == model.n_vertices:
            model = delum
    ao = None
    if faces.AO_ATTRIBUTE in obj.data.color_attributes:
        ao = faces.read_colors(obj.data, faces.AO_ATTRIBUTE)
    image = bpy.data.images.get(BACKGROUND_IMAGE) if mode == "DIFFERENCE" else None
    target = read_image(bpy.path.abspath(image.filepath)) if image is not None else None
    return shading_modes.vertex_shading(model, params, mode, _transfer(context, model), ao, target,
                                        faces.read_uncertainty(obj.data))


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

    mode: EnumProperty(name="Mode", items=INSPECT_MODES, default="ALBEDO")

    @classmethod
    def poll(cls, context):
        return poll_active_face(cls, context)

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


class MOMO_PRT_OT_sample_faces(bpy.types.Operator):
    """Put posterior samples of the last fit on the face as shape keys "sample 01" … (value 0 … 1),
    each as it lies over the photo (turned by its own pose relative to the fit's), to scrub
    through the spread of the reconstruction"""

    bl_idname = "momo_prt.sample_faces"
    bl_label = "Sample Faces"
    bl_options = {"REGISTER", "UNDO"}

    count: IntProperty(name="Samples", default=5, min=1, max=50,
                       description="How many posterior samples become shape keys (evenly spread over the kept ones)")

    @classmethod
    def poll(cls, context):
        return poll_active_face(cls, context, needs_fit=True)

    def execute(self, context):
        obj = active_face(context)
        samples = json.loads(obj.momo_prt.fit_samples or "[]")
        if not samples:
            self.report({"ERROR"}, "no posterior samples: fit with Posterior samples > 0 (Fit > Options)")
            return {"CANCELLED"}
        pick = np.unique(np.linspace(0, len(samples) - 1, min(self.count, len(samples))).round().astype(int))
        model = faces.load_model(obj.momo_prt.model_path)
        names = shape_keys.write_sample_keys(obj, model, [samples[i] for i in pick], _fit_params(obj))
        obj.data.update()
        self.report({"INFO"}, f"{len(names)} posterior samples as shape keys ({names[0]} … {names[-1]})")
        return {"FINISHED"}


class MOMO_PRT_OT_show_segmentation(bpy.types.Operator):
    """Over the camera view: the last fit's occlusion segmentation on the photo (what it left out
    of the face tinted magenta, half transparent over the face), or the photo behind it again"""

    bl_idname = "momo_prt.show_segmentation"
    bl_label = "Show Segmentation"
    bl_options = {"REGISTER", "UNDO"}

    show: BoolProperty(name="Show", default=True, description="On: the segmentation; off: the photo")

    @classmethod
    def poll(cls, context):
        return bpy.data.images.get(SEGMENTATION_IMAGE) is not None and bpy.data.images.get(BACKGROUND_IMAGE) is not None

    def execute(self, context):
        img = bpy.data.images[SEGMENTATION_IMAGE if self.show else BACKGROUND_IMAGE]
        view.show_background_image(context, img, over=self.show)
        context.scene.momo_prt.show_segmentation = self.show
        return {"FINISHED"}


class MOMO_PRT_OT_show_landmarks(bpy.types.Operator):
    """Place target (red) and fitted (green) landmarks as empties: fitted ones on the face,
    target ones on the camera rays through their pixels at the same depth"""

    bl_idname = "momo_prt.show_landmarks"
    bl_label = "Show Landmarks"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(name="Landmarks", subtype="FILE_PATH",
                             description="Target TLMS (default: the photo's landmarks, else the panel's file)")

    @classmethod
    def poll(cls, context):
        return poll_active_face(cls, context, idle=False)

    def execute(self, context):
        obj = context.active_object
        try:
            params = _fit_params(obj)
            src = fit_landmarks(context, self.filepath)
            if not src:
                raise MomoError("no target landmarks (Detect Landmarks, Load TLMS or a TLMS file)")
            targets = ({lm.name: lm.point for lm in read_tlms(src, 2) if lm.visible} if isinstance(src, str)
                       else {n: tuple(p) for n, p, v in src if v})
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
        pts = model.shape_points(params.momo.shape or None, (params.momo.expression or None) if model.has_expression else None)
        M = view.face_matrix(params.pose)
        cam = view.camera_matrix(params.view)
        n = 0
        for name, (x, y) in targets.items():
            if name not in model.landmarks:
                continue
            p_model = pts[model.landmarks[name].vertex]
            fitted_world = M[:3, :3] @ p_model + M[:3, 3]
            # target: the point on the pixel's ray at the fitted landmark's eye depth
            eye_t = projection.window_to_eye(params, (x, y), projection.eye_points(params, p_model[None])[0, 2])[0]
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
        return poll_active_face(cls, context, idle=False, needs_fit=True)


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
        params = _fit_params(obj).albedo_view()
        model = faces.load_model(obj.momo_prt.model_path)
        img = MoMoRenderer(model).render(params)
        write_png(bpy.path.abspath(self.filepath), img)
        self.report({"INFO"}, f"albedo image written to {self.filepath}")
        return {"FINISHED"}


class MOMO_PRT_OT_export_fit(_FitExport, bpy.types.Operator):
    """Write the last fit's files into a folder: fit.rps, fit.png, albedo.png, compare.png and
    summary.json (the same files as `cli.py fit`)"""

    bl_idname = "momo_prt.export_fit"
    bl_label = "Export Fit Results"
    directory: StringProperty(name="Folder", subtype="DIR_PATH", description="Folder the files are written to")

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        obj = context.active_object
        if not self.directory:
            raise MomoError("choose a folder for the fit results")
        if not obj.momo_prt.fit_inputs:
            raise MomoError(f"'{obj.name}' has a fit without its inputs (fit again to export its results)")
        inputs = FitInputs.from_json(obj.momo_prt.fit_inputs)
        folder = bpy.path.abspath(self.directory)
        setup = fit_setup(inputs)           # the fit's result is stored for the whole photo
        with OutputSet(folder, "export fit", as_dict(setup.options), model=setup.model,
                       inputs={"model": inputs.model, "image": inputs.image},
                       need_bytes=estimated_bytes(setup)) as outputs:
            write_fit_outputs(outputs.folder, setup, setup.to_fitting_image(_fit_params(obj)), write_png,
                              model_uri=inputs.model,
                              extra={"image": inputs.image, "iterations_done": obj.momo_prt.fit_iterations,
                                     "best_log_image": obj.momo_prt.fit_log_likelihood})
            where, note = outputs.commit()
        if note:
            self.report({"INFO"}, note)
        self.report({"INFO"}, f"fit results written to {where}")
        return {"FINISHED"}


classes = (MOMO_PRT_OT_inspect, MOMO_PRT_OT_sample_faces, MOMO_PRT_OT_show_segmentation, MOMO_PRT_OT_show_landmarks, MOMO_PRT_OT_export_rps, MOMO_PRT_OT_export_albedo,
           MOMO_PRT_OT_export_fit)
