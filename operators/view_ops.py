"""Camera, world and face pose from render parameters (.rps)."""
from __future__ import annotations

import os

import bpy
from bpy.props import StringProperty
from bpy_extras.io_utils import ImportHelper

from ..blender import faces, view
from ..core.errors import MomoError
from ..core.files.output_set import check_fit_model
from ..core.files.params_io import read_rps
from .common import active_face


class MOMO_PRT_OT_setup_view(bpy.types.Operator, ImportHelper):
    """Create or update the camera and the SH-light world from render parameters (.rps),
    and pose the active face with them"""

    bl_idname = "momo_prt.setup_view"
    bl_label = "Set Up View from Parameters"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".rps"
    filter_glob: StringProperty(default="*.rps;*.json", options={"HIDDEN"})
    filepath: StringProperty(name="File Path", subtype="FILE_PATH",
                             description="Render parameters (scalismo-faces .rps JSON, V1–V4)")

    def execute(self, context):
        path = bpy.path.abspath(self.filepath)
        try:
            params = read_rps(path)
        except MomoError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        face = active_face(context)
        if face is not None:
            try:        # a fit of another model would pose this one with meaningless coefficients
                check_fit_model(path, faces.load_model(face.momo_prt.model_path), face.momo_prt.model_path)
            except MomoError as e:
                self.report({"ERROR"}, str(e))
                return {"CANCELLED"}
            p = face.momo_prt
            for name, values, n in (("shape", params.momo.shape, len(p.shape)),
                                    ("colour", params.momo.color, len(p.color))):
                if len(values) > n:
                    self.report({"WARNING"}, f"{len(values)} {name} coefficients in the file, the model has {n}: "
                                             "the extra ones are ignored")
        try:
            view.setup_view(context, params, face)
        except MomoError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        w, h = params.image_size.width, params.image_size.height
        self.report({"INFO"}, f"view from {os.path.basename(path)}: {w}×{h}, f = {params.camera.focal_length:g} mm"
                              + (f", posed '{face.name}'" if face else ""))
        return {"FINISHED"}


classes = (MOMO_PRT_OT_setup_view,)
