"""Self-shadowing operators: bake the transfer of a face, build the linear transfer model,
build the deluminated colour model. Long ones run modally (ESC cancels)."""
from __future__ import annotations

import os

import bpy
import numpy as np
from bpy.props import StringProperty
from bpy_extras.io_utils import ExportHelper

from ..blender import baking, faces, raycast
from ..core.errors import MomoError
from ..core.files.model_io import write_model
from ..core.files.output_set import OutputFile
from ..core.model.mesh import vertex_normals
from ..core.prt import transfer
from ..core.prt.delumination import deluminate
from ..core.files.transfer_model_io import read_transfer_model
from ..core.prt.transfer_model import build_file_steps, default_expression_components
from .common import active_face, poll_active_face
from .jobs import JobOperator, RemoteJob
from ..core.steps import with_text



def bake_steps(settings, points, triangles, normals):
    """The scene's configured bake (Self-shadowing panel) as a step generator."""
    return baking.bake_steps(settings.prt_backend.lower(), points, triangles, normals, settings.prt_samples,
                             settings.prt_bands, settings.prt_bounces, settings.prt_device,
                             settings.prt_ray_method.lower())


def bake_function(settings):
    return baking.bake_function(settings.prt_backend.lower(), settings.prt_samples, settings.prt_bands,
                                settings.prt_bounces, settings.prt_device, settings.prt_ray_method.lower())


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
        transfer.check_bands(s.prt_bands)
        transfer.check_samples(s.prt_samples)
        model = faces.load_model(obj.momo_prt.model_path)
        points = faces.read_points(obj.data).astype(np.float64)
        steps = bake_steps(s, points, model.triangles, vertex_normals(points, model.triangles))
        return obj.name, (yield from with_text(steps, "baking transfer"))

    def finish(self, context, result):
        name, t = result
        obj = bpy.data.objects[name]
        faces.write_transfer_attributes(obj.data, t)
        ao = transfer.ambient_occlusion(t)
        self.report({"INFO"}, f"baked {t.shape[1]} transfer coefficients for {len(ao)} vertices; ambient occlusion "
                              f"min {ao.min():.2f}, mean {ao.mean():.3f} (colour attribute '{faces.AO_ATTRIBUTE}')")
        return {"FINISHED"}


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
        J = (default_expression_components(model) if s.prt_expression_components < 0 else
             min(s.prt_expression_components, model.expression.rank)) if model.has_expression else 0
        M = s.prt_shapes or 2 * (K + J)
        cache = bpy.path.abspath(s.prt_cache) if s.prt_cache else os.path.join(
            os.path.dirname(os.path.abspath(path)), ".transfer-cache")
        backend = s.prt_backend.lower()
        baking.check(backend, s.prt_bounces)
        transfer.check_bands(s.prt_bands)
        transfer.check_samples(s.prt_samples)

        def local():
            return build_file_steps(model, K, M, bake_function(s), path, s.prt_bands, s.prt_samples, backend, cache,
                                    obj.momo_prt.model_path, J)
        if backend == "bvh" and _ray_method(s) == "embree":     # Embree needs no Blender: a worker can bake
            args = {"model": bpy.path.abspath(obj.momo_prt.model_path), "n_components": K, "n_shapes": M,
                    "bands": s.prt_bands, "samples": s.prt_samples, "backend": backend, "cache_dir": cache,
                    "model_file": obj.momo_prt.model_path, "path": path, "n_expression": J}
            return RemoteJob("transfer_model", args, local)
        return local()

    def finish(self, context, result):
        context.scene.momo_prt.transfer_model_path = result["path"]
        h = result["held_out"]
        self.report({"INFO"}, f"transfer model K={result['n_components']}, J={result.get('n_expression', 0)}, "
                              f"M={result['shape_samples']} written to "
                              f"{result['path']}; held-out relative RMS: transfer "
                              f"{h.get('transferRelRMS', float('nan')):.3f}, "
                              f"shading {h.get('shadingRelRMS', float('nan')):.3f}")
        return {"FINISHED"}


def _ray_method(settings):
    return raycast.resolve_method(settings.prt_ray_method.lower())


class MOMO_PRT_OT_deluminate_model(_FileJob, bpy.types.Operator):
    """Build the shadow-free colour model of the active face's model from its transfer model
    (divides the colour model by the expected shape's ambient occlusion: exact, no sampling)"""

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
        path = bpy.path.abspath(self.filepath)
        with OutputFile(path):
            yield 0, 1, "deluminating"
            out = deluminate(model, tm)
            write_model(out, path)
        yield 1, 1, "deluminating"
        return path

    def finish(self, context, path):
        self.report({"INFO"}, f"deluminated model written to {path}")
        return {"FINISHED"}


classes = (MOMO_PRT_OT_bake_transfer, MOMO_PRT_OT_build_transfer_model, MOMO_PRT_OT_deluminate_model)
