"""Import a Morphable Model and explore its coefficients."""
from __future__ import annotations

import os
import time

import bpy
import numpy as np
from bpy.props import EnumProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from ..blender import coefficients, faces, shape_keys
from ..core import convert
from ..core.errors import MomoError
from .common import active_face, poll_active_face


class MOMO_PRT_OT_import_model(bpy.types.Operator, ImportHelper):
    """Import a Morphable Model (scalismo-faces / BFM HDF5) as a face mesh of its mean; other face
    models (ICT-FaceKit, Surrey/eos, BFM 2009, Deep3DFaceRecon, FLAME) are converted first, into
    an HDF5 file beside the source (reused while the source is unchanged)"""

    bl_idname = "momo_prt.import_model"
    bl_label = "Import Morphable Model"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".h5"
    filter_glob: StringProperty(default="*.h5;*.hdf5;*.bin;*.mat;*.pkl;generic_neutral_mesh.obj;vertex_indices.json",
                                options={"HIDDEN"})
    filepath: StringProperty(name="File Path", subtype="FILE_PATH",
                             description="Morphable Model HDF5 file (shape, color[, expression] groups), or a "
                                         "source to convert: an ICT-FaceKit FaceXModel folder (or its "
                                         "generic_neutral_mesh.obj), eos .bin, BFM 2009 / Deep3D .mat, FLAME .pkl")
    region: EnumProperty(name="Region", default="face",
                         items=[("face", "Face", "ICT-FaceKit: the skin of the face (no eyes, teeth, mouth socket)"),
                                ("narrow", "Narrow face", "ICT-FaceKit: the inner face"),
                                ("head", "Head and neck", "ICT-FaceKit: face, head and neck")],
                         description="The part of an ICT-FaceKit head to convert (other sources: ignored)")

    def invoke(self, context, event):
        if not self.filepath and context.scene.momo_prt.model_path:
            self.filepath = bpy.path.abspath(context.scene.momo_prt.model_path)
        return ImportHelper.invoke(self, context, event)

    def execute(self, context):
        path = bpy.path.abspath(self.filepath) or context.scene.momo_prt.model_path
        if not path:
            self.report({"ERROR"}, "no model file given")
            return {"CANCELLED"}
        t0 = time.perf_counter()
        try:
            source = path
            path, notes, reused = convert.ensure_converted(path, self.region)
            if path != source:
                for note in notes:
                    self.report({"WARNING"}, note)
                self.report({"INFO"}, f"{'reused' if reused else 'converted'} {os.path.basename(source.rstrip(os.sep))}"
                                      f" → {path}")
            model = faces.load_model(path)
            obj = faces.create_face_object(context, model, path)
        except MomoError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        except OSError as e:         # the converted model cannot be written beside its source
            self.report({"ERROR"}, f"{e.filename or path}: cannot write the converted model ({e.strerror or e})")
            return {"CANCELLED"}
        for w in model.warnings:
            self.report({"WARNING"}, w)
        self.report({"INFO"}, f"imported {os.path.basename(path)}: {model.n_vertices} vertices, "
                              f"{model.shape.rank} shape / {model.color.rank} colour components, "
                              f"{len(model.landmarks)} landmarks in {time.perf_counter() - t0:.2f} s "
                              f"as '{obj.name}'")
        return {"FINISHED"}


class FaceEditOperator:
    """Mix-in: an operator on the active face (also while a job runs)."""

    @classmethod
    def poll(cls, context):
        return poll_active_face(cls, context, idle=False)


class MOMO_PRT_OT_random_face(FaceEditOperator, bpy.types.Operator):
    """Draw random coefficients from the model prior N(0, 1) (seeded; the scene seed advances)"""

    bl_idname = "momo_prt.random_face"
    bl_label = "Random Face"
    bl_options = {"REGISTER", "UNDO"}

    seed: IntProperty(name="Seed", default=-1, min=-1,
                      description="Random seed; -1 uses the scene's seed and advances it")

    def execute(self, context):
        obj = active_face(context)
        settings = context.scene.momo_prt
        seed = settings.seed if self.seed < 0 else self.seed
        if self.seed < 0:
            settings.seed += 1
        try:
            model = faces.load_model(obj.momo_prt.model_path)
            coeffs = model.sample(np.random.default_rng(seed))
            coefficients.set_coefficients(obj, coeffs.shape, coeffs.color, coeffs.expression)
        except MomoError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"random face, seed {seed}")
        return {"FINISHED"}


class MOMO_PRT_OT_reset_face(FaceEditOperator, bpy.types.Operator):
    """Set all coefficients to 0 (the model mean)"""

    bl_idname = "momo_prt.reset_face"
    bl_label = "Reset Face"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        obj = active_face(context)
        p = obj.momo_prt
        try:
            coefficients.set_coefficients(obj, np.zeros(len(p.shape)), np.zeros(len(p.color)),
                                   np.zeros(len(p.expression)))
        except MomoError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        return {"FINISHED"}


class MOMO_PRT_OT_neutralise_expression(FaceEditOperator, bpy.types.Operator):
    """Show the identity alone: expression coefficients (and their shape keys) to 0; the fitted
    expression stays in the shape key "expression (fitted)"."""

    bl_idname = "momo_prt.neutralise_expression"
    bl_label = "Neutralise Expression"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        obj = active_face(context)
        p = obj.momo_prt
        if not len(p.expression):
            self.report({"ERROR"}, f"'{obj.name}': its model has no expression model")
            return {"CANCELLED"}
        shape, color, _ = faces.coefficients_of(obj)
        try:
            coefficients.set_coefficients(obj, shape, color, np.zeros(len(p.expression)))
        except MomoError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        if shape_keys.has_expression_keys(obj):
            obj.data.shape_keys.key_blocks[shape_keys.EXPRESSION_MIX_KEY].value = 0.0
        return {"FINISHED"}


def menu_import(self, context):
    self.layout.operator(MOMO_PRT_OT_import_model.bl_idname, text="Morphable Model (.h5, ICT, eos, BFM, FLAME)")


classes = (MOMO_PRT_OT_import_model, MOMO_PRT_OT_random_face, MOMO_PRT_OT_reset_face,
           MOMO_PRT_OT_neutralise_expression)
