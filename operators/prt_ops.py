"""Self-shadowing operators: bake the transfer of a face, build the linear transfer model,
build the deluminated colour model. Long ones run modally (ESC cancels)."""
from __future__ import annotations

import os

import bpy
import numpy as np
from bpy.props import StringProperty
from bpy_extras.io_utils import ExportHelper

from ..blender import faces
from ..core import transfer as tr
from ..core.delumination import deluminate
from ..core.errors import MomoError
from ..core.mesh import vertex_normals
from ..core.model_io import write_model
from ..core.transfer_model import build_steps, read_transfer_model, write_transfer_model
from .common import active_face, poll_active_face
from .jobs import JobOperator

TRANSFER_PREFIX = "prt_t"
AO_ATTRIBUTE = "ambient_occlusion"


def bake_steps(settings, points, triangles, normals):
    """The configured backend's bake as a step generator."""
    if settings.prt_backend == "CYCLES":
        from ..blender import cycles_bake
        return cycles_bake.bake_transfer_steps(points, triangles, normals, settings.prt_samples, settings.prt_bands,
                                               settings.prt_bounces, settings.prt_device)
    if settings.prt_bounces:
        raise MomoError("light bounces need the Cycles backend (the CPU ray caster is occlusion only)")
    from ..blender import raycast
    return raycast.bake_transfer_steps(points, triangles, normals, settings.prt_samples, settings.prt_bands,
                                       method=settings.prt_ray_method.lower())


def bake_function(settings):
    from ..blender.raycast import drain

    def bake(points, triangles, normals):
        return drain(bake_steps(settings, points, triangles, normals))
    return bake


class _FaceJob(JobOperator):
    @classmethod
    def poll(cls, context):
        return poll_active_face(cls, context)


class _FileJob(_FaceJob, ExportHelper):
    """A face job that writes a file: with a path it starts at once (modal in the UI);
    without one the file browser asks first, and the job then still runs modally."""

    filename_ext = ".h5"

    def default_path(self, context):  # pragma: no cover - overridden
        return ""

    def invoke(self, context, event):
        if self.filepath:
            return JobOperator.invoke(self, context, event)
        self.filepath = self.default_path(context)
        self._browsed = True
        return ExportHelper.invoke(self, context, event)

    def execute(self, context):
        if getattr(self, "_browsed", False) and not bpy.app.background and context.window is not None:
            self._browsed = False
            return JobOperator.invoke(self, context, None)
        return JobOperator.execute(self, context)


class MOMO_PRT_OT_bake_transfer(_FaceJob, bpy.types.Operator):
    """Bake the SH occlusion transfer of the active face's current shape into mesh attributes,
    and show its ambient occlusion as a colour attribute"""

    bl_idname = "momo_prt.bake_transfer"
    bl_label = "Bake Transfer"
    bl_options = {"REGISTER", "UNDO"}

    def job(self, context):
        obj = active_face(context)
        s = context.scene.momo_prt
        tr.check_bands(s.prt_bands)
        tr.check_samples(s.prt_samples)
        model = faces.load_model(obj.momo_prt.model_path)
        points = faces.read_points(obj.data).astype(np.float64)
        steps = bake_steps(s, points, model.triangles, vertex_normals(points, model.triangles))
        while True:
            try:
                done, total = next(steps)
            except StopIteration as stop:
                return obj.name, stop.value
            yield done, total, "baking transfer"

    def finish(self, context, result):
        name, t = result
        obj = bpy.data.objects[name]
        write_transfer_attributes(obj.data, t)
        ao = tr.ambient_occlusion(t)
        self.report({"INFO"}, f"baked {t.shape[1]} transfer coefficients for {len(ao)} vertices; ambient occlusion "
                              f"min {ao.min():.2f}, mean {ao.mean():.3f} (colour attribute '{AO_ATTRIBUTE}')")
        return {"FINISHED"}


def write_transfer_attributes(me, t):
    """Transfer coefficient i → FLOAT point attribute prt_tNN; ambient occlusion → colour attribute."""
    for a in [a for a in me.attributes if a.name.startswith(TRANSFER_PREFIX)]:
        me.attributes.remove(a)
    for i in range(t.shape[1]):
        a = me.attributes.new(f"{TRANSFER_PREFIX}{i:02d}", "FLOAT", "POINT")
        a.data.foreach_set("value", np.asarray(t[:, i], np.float32))
    ao = np.clip(tr.ambient_occlusion(t), 0.0, 1.0).astype(np.float32)
    if AO_ATTRIBUTE in me.color_attributes:
        me.color_attributes.remove(me.color_attributes[AO_ATTRIBUTE])
    ca = me.color_attributes.new(AO_ATTRIBUTE, "FLOAT_COLOR", "POINT")
    rgba = np.repeat(ao[:, None], 4, axis=1)
    rgba[:, 3] = 1.0
    ca.data.foreach_set("color", rgba.ravel())
    me.color_attributes.active_color = ca
    me.update()


def read_transfer_attributes(me) -> np.ndarray:
    names = sorted(a.name for a in me.attributes if a.name.startswith(TRANSFER_PREFIX))
    out = np.empty((len(me.vertices), len(names)), np.float32)
    for i, n in enumerate(names):
        me.attributes[n].data.foreach_get("value", out[:, i])
    return out


class MOMO_PRT_OT_build_transfer_model(_FileJob, bpy.types.Operator):
    """Learn the linear transfer model of the active face's model: bake M sampled shapes and fit
    t(α) = T₀ + Σ αₖ Tₖ per vertex (long; resumable from the cache; ESC cancels)"""

    bl_idname = "momo_prt.build_transfer_model"
    bl_label = "Build Transfer Model"
    bl_options = {"REGISTER"}

    filter_glob: StringProperty(default="*.h5", options={"HIDDEN"})
    filepath: StringProperty(name="File Path", subtype="FILE_PATH", description="Output transfer model (HDF5)")

    def default_path(self, context):
        return bpy.path.abspath(context.scene.momo_prt.transfer_model_path) or "transfer_model.h5"

    def job(self, context):
        s = context.scene.momo_prt
        obj = active_face(context)
        path = bpy.path.abspath(self.filepath)
        if not path:
            raise MomoError("no output file for the transfer model")
        model = faces.load_model(obj.momo_prt.model_path)
        K = min(s.prt_components, model.shape.rank)
        M = s.prt_shapes or 2 * K
        cache = bpy.path.abspath(s.prt_cache) if s.prt_cache else os.path.join(
            os.path.dirname(os.path.abspath(path)), ".transfer-cache")
        steps = build_steps(model, K, M, bake_function(s), s.prt_bands, s.prt_samples, s.prt_backend.lower(), 0,
                            0.0, None, cache, obj.momo_prt.model_path)
        while True:
            try:
                done, total = next(steps)
            except StopIteration as stop:
                return path, stop.value
            yield done, total, "baking shapes"

    def finish(self, context, result):
        path, tm = result
        write_transfer_model(tm, path)
        context.scene.momo_prt.transfer_model_path = path
        h = tm.held_out
        self.report({"INFO"}, f"transfer model K={tm.n_components}, M={tm.shape_samples} written to {path}; "
                              f"held-out relative RMS: transfer {h.get('transferRelRMS', float('nan')):.3f}, "
                              f"shading {h.get('shadingRelRMS', float('nan')):.3f}")
        return {"FINISHED"}


class MOMO_PRT_OT_deluminate_model(_FileJob, bpy.types.Operator):
    """Build the shadow-free colour model of the active face's model from its transfer model
    (divides sampled colours by their shapes' ambient occlusion and re-learns the PCA)"""

    bl_idname = "momo_prt.deluminate_model"
    bl_label = "Deluminate Model"
    bl_options = {"REGISTER"}

    filter_glob: StringProperty(default="*.h5", options={"HIDDEN"})
    filepath: StringProperty(name="File Path", subtype="FILE_PATH", description="Output deluminated model (HDF5)")

    def default_path(self, context):
        return os.path.splitext(active_face(context).momo_prt.model_path)[0] + "_deluminated.h5"

    def job(self, context):
        s = context.scene.momo_prt
        if not s.transfer_model_path:
            raise MomoError("no transfer model: build or choose one first (Self-shadowing panel)")
        model = faces.load_model(active_face(context).momo_prt.model_path)
        tm = read_transfer_model(bpy.path.abspath(s.transfer_model_path))
        yield 0, 1, "deluminating"
        out = deluminate(model, tm)
        path = bpy.path.abspath(self.filepath)
        write_model(out, path)
        yield 1, 1, "deluminating"
        return path

    def finish(self, context, path):
        self.report({"INFO"}, f"deluminated model written to {path}")
        return {"FINISHED"}


classes = (MOMO_PRT_OT_bake_transfer, MOMO_PRT_OT_build_transfer_model, MOMO_PRT_OT_deluminate_model)
