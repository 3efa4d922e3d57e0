"""Thin operators: read properties, call core / blender helpers, report."""
from . import experiment_ops, fit_ops, inspect_ops, jobs, landmark_ops, model_ops, prt_ops, texture_ops, view_ops

classes = (model_ops.classes + view_ops.classes + prt_ops.classes + fit_ops.classes + inspect_ops.classes + texture_ops.classes
           + landmark_ops.classes + experiment_ops.classes + jobs.classes)
menu_import = model_ops.menu_import
