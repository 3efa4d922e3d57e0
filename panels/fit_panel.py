"""The Fit sub-tab: target, options, Fit/Cancel, progress and the result."""
from __future__ import annotations

import json

import bpy

from ..blender import faces, photo_landmarks, textures
from ..blender.props import option_key
from ..core.detection import models
from ..core.model.mesh_names import is_dense
from ..core.fitting.problem.options import OPTION_SPECS
from ..core.render.shading_modes import INSPECT_MODES, UNCERTAINTY_MODES, uncertainty_scale
from ..operators.common import SEGMENTATION_IMAGE, active_face
from ..operators.landmark_ops import model_names
from .common import SidebarPanel, draw_job


class MOMO_PRT_PT_fit(SidebarPanel, bpy.types.Panel):
    bl_idname = "MOMO_PRT_PT_fit"
    bl_label = "Fit"

    def draw(self, context):
        layout = self.layout
        s = context.scene.momo_prt
        obj = active_face(context)
        col = layout.column(align=True)
        col.prop(s, "fit_image", text="Image")
        placed = photo_landmarks.read(context.scene)
        if placed:
            col.label(text=f"Landmarks: {len(placed)} on the photo (Landmarks below)", icon="EMPTY_DATA")
        else:
            col.prop(s, "fit_landmarks", text="Landmarks")
        _draw_more_photos(layout, s)
        layout.prop(s, "fit_use_prt")
        if s.fit_use_prt:
            box = layout.box()
            box.prop(s, "deluminated_model_path", text="Deluminated")
            box.prop(s, "transfer_model_path", text="Transfer")
            if not (s.deluminated_model_path and s.transfer_model_path):
                box.label(text="Bake or load a transfer model first", icon="INFO")
        if draw_job(layout, context, "momo_prt.fit_cancel"):
            return
        row = layout.row()
        has_landmarks = bool(placed or s.fit_landmarks)
        ready = faces.is_face(obj) and bool(s.fit_image and has_landmarks) and (
            not s.fit_use_prt or bool(s.deluminated_model_path and s.transfer_model_path))
        row.enabled = ready
        row.scale_y = 1.4
        row.operator("momo_prt.fit", icon="PLAY")
        if not faces.is_face(obj):
            layout.label(text="Select a MoMo face first", icon="INFO")
        elif not (s.fit_image and has_landmarks):
            layout.label(text="Choose a photo, then detect or load its landmarks", icon="INFO")
        if faces.is_face(obj) and obj.momo_prt.fit_rps:
            p = obj.momo_prt
            box = layout.box()
            box.label(text="Last fit", icon="CHECKMARK")
            box.label(text=f"{p.fit_iterations} iterations · log-likelihood {p.fit_log_likelihood:.0f}")
            box.label(text=f"image error {p.fit_image_error:.4f} · landmarks {p.fit_landmark_error:.2f} px")
            if p.fit_image_temperature > 0:
                box.label(text=f"image temperature {p.fit_image_temperature:,.0f}"
                               + (" · every pixel counted" if p.fit_image_temperature == 1 else ""))
            if p.fit_photos:
                row = box.row(align=True)
                row.label(text="View")
                for k in range(1, len(s.fit_photos) + 2):
                    op = row.operator("momo_prt.show_photo", text=str(k), depress=k == s.fit_show_photo)
                    op.photo = k


def _draw_more_photos(layout, s):
    """More photos of the same person (a joint fit): each with its landmarks, removable."""
    if len(s.fit_photos):
        box = layout.box()
        box.label(text=f"{len(s.fit_photos) + 1} photos · one face", icon="IMAGE_DATA")
        for k, ph in enumerate(s.fit_photos):
            col = box.column(align=True)
            row = col.row(align=True)
            row.prop(ph, "image", text=f"{k + 2}")
            row.operator("momo_prt.photo_edit", text="", icon="GREASEPENCIL").index = k
            row.operator("momo_prt.photo_remove", text="", icon="X").index = k
            if ph.points:
                col.label(text=f"{len(json.loads(ph.points))} landmarks placed on the photo", icon="EMPTY_AXIS")
            col.prop(ph, "landmarks", text="TLMS")
        box.prop(s, "fit_show_photo", text="Live view")
    layout.operator("momo_prt.photo_add", icon="ADD")


class MOMO_PRT_PT_landmarks(SidebarPanel, bpy.types.Panel):
    """The photo's landmarks: detect, load, write, add, mark not visible; G moves, X deletes."""
    bl_idname = "MOMO_PRT_PT_landmarks"
    bl_label = "Landmarks"
    bl_parent_id = "MOMO_PRT_PT_fit"

    def draw(self, context):
        layout = self.layout
        reason = models.unavailable_reason()
        row = layout.row()
        row.enabled = reason is None and bool(context.scene.momo_prt.fit_image)
        row.operator("momo_prt.detect_landmarks", icon="VIEWZOOM")
        if reason:
            layout.label(text="Detection unavailable: model files missing", icon="ERROR")
        row = layout.row(align=True)
        row.operator("momo_prt.load_landmarks", icon="IMPORT")
        row.operator("momo_prt.write_landmarks", icon="EXPORT")
        placed = photo_landmarks.read(context.scene)
        row = layout.row(align=True)
        row.operator("momo_prt.add_landmark", icon="ADD")
        row.operator("momo_prt.toggle_landmark_visibility", icon="HIDE_OFF")
        if not placed:
            return
        dense = sum(is_dense(lm.name) for lm in placed)
        hidden = sum(not lm.visible for lm in placed if not is_dense(lm.name))
        row = layout.row()
        row.label(text=f"{len(placed) - dense} points" + (f", {hidden} not visible" if hidden else "")
                  + " · G moves, X deletes", icon="INFO")
        row.prop(context.scene.momo_prt, "landmark_names")
        if dense:
            row = layout.row()
            row.label(text=f"{dense} face-mesh points", icon="MESH_DATA")
            row.prop(context.scene.momo_prt, "show_mesh_points")
        known = model_names(context)
        unknown = sorted({lm.name for lm in placed} - known) if known is not None else []
        if unknown:
            box = layout.box()
            box.label(text=f"Not in the model (the fit ignores them): {len(unknown)}", icon="ERROR")
            for name in unknown[:8]:
                box.label(text=name)
            if len(unknown) > 8:
                box.label(text=f"… and {len(unknown) - 8} more")
        obj = context.active_object
        if obj is not None and obj.type == "EMPTY" and obj.momo_prt.landmark:
            box = layout.box()
            box.label(text=obj.momo_prt.landmark, icon="EMPTY_DATA")
            x, y = photo_landmarks.pixel_of_world(context.scene, obj.location)
            box.label(text=f"x {x:.1f} px · y {y:.1f} px")
            box.prop(obj.momo_prt, "landmark_visible")


class MOMO_PRT_PT_fit_options(SidebarPanel, bpy.types.Panel):
    bl_idname = "MOMO_PRT_PT_fit_options"
    bl_label = "Options"
    bl_parent_id = "MOMO_PRT_PT_fit"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.momo_prt
        # every fit option (the same set as `cli.py fit`), numbers first, then switches
        specs = sorted(OPTION_SPECS, key=lambda spec: spec.type is bool)
        col = self.layout.column(align=True)
        for spec in specs:
            if spec.type is bool and specs[specs.index(spec) - 1].type is not bool:
                col = self.layout.column(align=True)
            col.prop(s, "fit_" + option_key(spec))
        self.layout.prop(s, "fit_display")
        self.layout.prop(s, "fit_fast_view")


class MOMO_PRT_PT_inspect(SidebarPanel, bpy.types.Panel):
    bl_idname = "MOMO_PRT_PT_inspect"
    bl_label = "Inspect"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        obj = context.active_object
        if not (faces.is_face(obj) and obj.momo_prt.fit_rps):
            layout.label(text="Fit a face first", icon="INFO")
            return
        current = context.scene.momo_prt.inspect_mode
        grid = layout.grid_flow(columns=2, align=True)
        for mode, label, _ in INSPECT_MODES:
            grid.operator("momo_prt.inspect", text=label, depress=current == mode).mode = mode
        if current in UNCERTAINTY_MODES:
            values = faces.read_uncertainty(obj.data).get(UNCERTAINTY_MODES[current])
            if values is not None:
                unit = " mm" if current == "SHAPE_UNCERTAINTY" else ""
                layout.label(text=f"dark blue 0 → teal {uncertainty_scale(values) / 2:g} → yellow "
                                  f"{uncertainty_scale(values):g}{unit} (posterior std)", icon="COLOR")
        if obj.momo_prt.fit_occluded >= 0 and bpy.data.images.get(SEGMENTATION_IMAGE) is not None:
            row = layout.row(align=True)
            shown = context.scene.momo_prt.show_segmentation
            row.operator("momo_prt.show_segmentation", text="Segmentation", icon="MOD_MASK", depress=shown).show = not shown
            row.label(text=f"{100 * obj.momo_prt.fit_occluded:.0f} % not face")
        if obj.momo_prt.fit_samples:
            layout.operator("momo_prt.sample_faces", icon="SHAPEKEY_DATA")
        layout.operator("momo_prt.show_landmarks", icon="EMPTY_SINGLE_ARROW")
        box = layout.box()
        row = box.row(align=True)
        row.operator("momo_prt.bake_photo_texture", icon="TEXTURE").size = context.scene.momo_prt.texture_size
        row.prop(context.scene.momo_prt, "texture_size", text="")
        if bpy.data.images.get(textures.TEXTURES[0][1]) is not None:
            grid = box.grid_flow(columns=2, align=True)
            current = context.scene.momo_prt.texture_mode
            for kind, name, label, _, _ in textures.TEXTURES:
                if bpy.data.images.get(name) is not None:
                    grid.operator("momo_prt.show_texture", text=label, depress=current == kind).kind = kind
            box.operator("momo_prt.export_textured_face", icon="EXPORT")
        col = layout.column(align=True)
        col.operator("momo_prt.export_rps", icon="EXPORT")
        col.operator("momo_prt.export_albedo", icon="IMAGE_DATA")
        col.operator("momo_prt.export_fit", icon="FILE_FOLDER")
        layout.label(text="Mesh: File > Export (PLY/OBJ/glTF keep the albedo)", icon="INFO")


class MOMO_PRT_PT_experiments(SidebarPanel, bpy.types.Panel):
    bl_idname = "MOMO_PRT_PT_experiments"
    bl_label = "Experiments"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        s = context.scene.momo_prt
        col = layout.column(align=True)
        col.prop(s, "experiment_targets")
        col.prop(s, "experiment_candidates")
        col.prop(s, "experiment_iterations")
        col.prop(s, "experiment_expression_components")
        layout.prop(s, "experiment_folder")
        layout.prop(s, "experiment_scheduler")
        if draw_job(layout, context):
            return
        if not (s.deluminated_model_path and s.transfer_model_path):
            layout.label(text="Needs the deluminated and the transfer model", icon="INFO")
        row = layout.row(align=True)
        row.operator("momo_prt.run_experiment", text="Quantitative").kind = "QUANTITATIVE"
        row.operator("momo_prt.run_experiment", text="Qualitative").kind = "QUALITATIVE"
        if s.experiment_report:
            layout.prop(s, "experiment_report", text="")
            layout.operator("momo_prt.open_report", icon="IMAGE_DATA")


classes = (MOMO_PRT_PT_fit, MOMO_PRT_PT_landmarks, MOMO_PRT_PT_fit_options, MOMO_PRT_PT_inspect, MOMO_PRT_PT_experiments)
