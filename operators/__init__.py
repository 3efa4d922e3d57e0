"""Thin operators: read properties, call core / blender helpers, report."""
from . import model_ops, view_ops

classes = model_ops.classes + view_ops.classes
menu_import = model_ops.menu_import
