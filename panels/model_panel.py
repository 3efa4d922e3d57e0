"""The "MoMo-PRT" sidebar tab: model import and coefficient sliders."""
from __future__ import annotations

import os

import bpy

from ..blender import faces, shape_keys
from .common import SidebarPanel

class MOMO_PRT_PT_model(SidebarPanel, bpy.types.Panel):
    bl_idname = "MOMO_PRT_PT_model"
    bl_label = "Model"

    def draw(self, context):
        layout = self.layout
        settings = context.scene.momo_prt
        layout.operator("momo_prt.import_model", icon="IMPORT")
        obj = context.active_object
        if not faces.is_face(obj):
            layout.label(text="No MoMo face selected", icon="INFO")
            return
        p = obj.momo_prt
        box = layout.box()
        box.label(text=obj.name, icon="MESH_DATA")
        box.label(text=os.path.basename(p.model_path), icon="FILE")
        box.label(text=f"{len(obj.data.vertices):,} vertices")
        box.label(text=f"Shape: {len(p.shape)} · Colour: {len(p.color)}"
                       + (f" · Expr.: {len(p.expression)}" if len(p.expression) else ""))
        if p.status:
            col = box.column()
            col.alert = True
            col.label(text=p.status, icon="ERROR")
            col.prop(p, "model_path", text="")
        col = layout.column(align=True)
        col.operator("momo_prt.random_face", icon="MOD_NOISE")
        col.prop(settings, "seed", text="Seed")
        layout.operator("momo_prt.reset_face", icon="LOOP_BACK")
        layout.prop(settings, "n_sliders")


class _CoefficientPanel(SidebarPanel):
    bl_parent_id = "MOMO_PRT_PT_model"
    collection = ""

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return faces.is_face(obj) and len(getattr(obj.momo_prt, cls.collection)) > 0

    def draw(self, context):
        obj = context.active_object
        n = context.scene.momo_prt.n_sliders
        col = self.layout.column(align=True)
        items = getattr(obj.momo_prt, self.collection)
        named = len(items) > 0 and bool(items[0].name)      # blendshapes (ARKit names): all of them
        for i, item in enumerate(items if named else items[:n]):
            col.prop(item, "weight" if named else "value", text=item.name or f"{self.short} {i + 1}", slider=True)


class MOMO_PRT_PT_shape(_CoefficientPanel, bpy.types.Panel):
    bl_idname = "MOMO_PRT_PT_shape"
    bl_label = "Shape"
    collection = "shape"
    short = "Shape"


class MOMO_PRT_PT_color(_CoefficientPanel, bpy.types.Panel):
    bl_idname = "MOMO_PRT_PT_color"
    bl_label = "Colour"
    collection = "color"
    short = "Colour"


class MOMO_PRT_PT_expression(_CoefficientPanel, bpy.types.Panel):
    bl_idname = "MOMO_PRT_PT_expression"
    bl_label = "Expression"
    bl_options = {"DEFAULT_CLOSED"}
    collection = "expression"
    short = "Expr."

    def draw(self, context):
        _CoefficientPanel.draw(self, context)
        obj = context.active_object
        self.layout.operator("momo_prt.neutralise_expression", icon="LOOP_BACK")
        if shape_keys.has_expression_keys(obj):
            self.layout.label(text="Also as shape keys (Object Data > Shape Keys)", icon="SHAPEKEY_DATA")


class MOMO_PRT_PT_view(SidebarPanel, bpy.types.Panel):
    bl_idname = "MOMO_PRT_PT_view"
    bl_label = "View & Light"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        layout.operator("momo_prt.setup_view", icon="CAMERA_DATA", text="Set Up View from .rps")
        if not faces.is_face(context.active_object):
            layout.label(text="Select a face to pose it too", icon="INFO")


classes = (MOMO_PRT_PT_model, MOMO_PRT_PT_shape, MOMO_PRT_PT_color, MOMO_PRT_PT_expression, MOMO_PRT_PT_view)
