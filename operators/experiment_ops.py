"""Run the tutorial's experiments from Blender (modal, cancellable) and open their reports."""
from __future__ import annotations

import os
from dataclasses import asdict

import bpy
from bpy.props import EnumProperty

from ..blender import faces
from ..blender.images import read_image
from ..core.errors import MomoError
from ..core.experiments import experiment_jobs, quantitative
from ..core.files.landmarks import TLMSLandmark, read_tlms
from ..core.files.transfer_model_io import read_transfer_model
from .common import poll_active_face
from .fit_ops import fit_landmarks
from .jobs import JobOperator, RemoteJob


class MOMO_PRT_OT_run_experiment(JobOperator, bpy.types.Operator):
    """Run the quantitative (synthetic targets, PRT vs local, Wilcoxon tests) or the qualitative
    (the panel's photo) experiment of the tutorial; finished targets are cached"""

    bl_idname = "momo_prt.run_experiment"
    bl_label = "Run Experiment"

    kind: EnumProperty(name="Experiment", default="QUANTITATIVE",
                       items=[("QUANTITATIVE", "Quantitative", "PRT vs local on synthetic targets"),
                              ("QUALITATIVE", "Qualitative", "PRT vs local on the Fit panel's photo")])

    @classmethod
    def poll(cls, context):
        s = context.scene.momo_prt
        return poll_active_face(cls, context) and bool(s.deluminated_model_path and s.transfer_model_path)

    def job(self, context):
        s = context.scene.momo_prt
        paths = {"model": bpy.path.abspath(context.active_object.momo_prt.model_path),
                 "deluminated": bpy.path.abspath(s.deluminated_model_path),
                 "transfer_model": bpy.path.abspath(s.transfer_model_path)}
        model = faces.load_model(paths["model"])
        delum = faces.load_model(paths["deluminated"])
        tm = read_transfer_model(paths["transfer_model"])
        tm.check_model(delum)
        out = bpy.path.abspath(s.experiment_folder) or os.path.join(os.path.dirname(model.source), "experiments")
        if self.kind == "QUANTITATIVE":
            out = os.path.join(out, "quantitative")
            settings = quantitative.QuantitativeSettings(targets=s.experiment_targets,
                                                         candidates=s.experiment_candidates,
                                                         iterations=s.experiment_iterations, seed=s.fit_seed,
                                                         n_expression=s.experiment_expression_components)
            scheduler = s.experiment_scheduler.strip()
            return RemoteJob("quantitative", {**paths, "settings": asdict(settings), "out": out, "scheduler": scheduler},
                             lambda: experiment_jobs.quantitative_steps(model, delum, tm, settings, out, scheduler, paths))
        src = fit_landmarks(context)
        if not (s.fit_image and src):
            raise MomoError("the qualitative experiment fits the Fit panel's photo: choose it and detect or "
                            "load its landmarks")
        out = os.path.join(out, "qualitative")
        target = read_image(bpy.path.abspath(s.fit_image))
        landmarks = (read_tlms(src, 2) if isinstance(src, str)
                     else [TLMSLandmark(n, tuple(p), bool(v)) for n, p, v in src])
        args = {**paths, "target": target, "out": out, "iterations": s.experiment_iterations, "seed": s.fit_seed,
                "landmarks": [(lm.name, tuple(lm.point), lm.visible) for lm in landmarks]}
        return RemoteJob("qualitative", args, lambda: experiment_jobs.qualitative_steps(
            model, delum, tm, target, landmarks, out, s.experiment_iterations, s.fit_seed))

    def finish(self, context, report):
        context.scene.momo_prt.experiment_report = report
        bpy.ops.momo_prt.open_report()
        self.report({"INFO"}, f"report: {report}")
        return {"FINISHED"}


class MOMO_PRT_OT_open_report(bpy.types.Operator):
    """Load the last report's main image into an Image Editor (if one is open) and show the path"""

    bl_idname = "momo_prt.open_report"
    bl_label = "Open Report"

    @classmethod
    def poll(cls, context):
        return bool(context.scene.momo_prt.experiment_report)

    def execute(self, context):
        report = context.scene.momo_prt.experiment_report
        folder = os.path.dirname(report)
        for name in ("images/boxplots.png", "images/comparison.png"):
            path = os.path.join(folder, name)
            if os.path.exists(path):
                img = bpy.data.images.load(path, check_existing=True)
                img.reload()
                for area in (context.screen.areas if context.screen else ()):
                    if area.type == "IMAGE_EDITOR":
                        area.spaces.active.image = img
                break
        self.report({"INFO"}, f"report: {report}")
        return {"FINISHED"}


classes = (MOMO_PRT_OT_run_experiment, MOMO_PRT_OT_open_report)
