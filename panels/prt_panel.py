"""The Self-shadowing sub-tab: bake, transfer model, delumination and their settings."""
from __future__ import annotations

import bpy

from ..blender import faces
from .common import SidebarPanel, draw_job


class MOMO_PRT_PT_shadowing(SidebarPanel, bpy.types.Panel):
    bl_idname = "MOMO_PRT_PT_shadowing"
    bl_label = "Self-shadowing"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        s = context.scene.momo_prt
        col = layout.column(align=True)
        col.prop(s, "prt_backend")
        if s.prt_backend == "BVH":
            col.prop(s, "prt_ray_method")
        col.prop(s, "prt_samples")
        col.prop(s, "prt_bands")
        sub = col.column(align=True)
        sub.enabled = s.prt_backend == "CYCLES"
        sub.prop(s, "prt_bounces")
        sub.prop(s, "prt_device")
        col = layout.column(align=True)
        col.prop(s, "prt_components")
        col.prop(s, "prt_expression_components")
        col.prop(s, "prt_shapes")
        col.prop(s, "prt_cache", text="Cache")
        face = faces.is_face(context.active_object)
        if not face:
            layout.label(text="Select a MoMo face first", icon="INFO")
        if draw_job(layout, context):
            return
        col = layout.column(align=True)
        col.enabled = face
        col.operator("momo_prt.bake_transfer", icon="SHADING_RENDERED")
        col.operator("momo_prt.build_transfer_model", icon="MOD_LATTICE")
        layout.prop(s, "transfer_model_path", text="Model")
        row = layout.row()
        row.enabled = face and bool(s.transfer_model_path)
        row.operator("momo_prt.deluminate_model", icon="LIGHT_SUN")
        if face and not s.transfer_model_path:
            layout.label(text="Deluminate: build or load a transfer model first", icon="INFO")


classes = (MOMO_PRT_PT_shadowing,)
