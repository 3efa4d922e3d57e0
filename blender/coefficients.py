"""A face's stored coefficients and its mesh: setting them, and the mesh (and its parts and
expression keys) following every change of a coefficient slider."""
from __future__ import annotations

import numpy as np

from ..core.errors import MomoError
from . import faces, shape_keys


def set_coefficients(obj, shape=None, color=None, expression=None):
    """Set stored coefficients (without per-item mesh updates), then update the mesh once."""
    p = obj.momo_prt
    with faces.suspended_updates():
        for coll, values in ((p.shape, shape), (p.color, color), (p.expression, expression)):
            if values is None:
                continue
            values = np.asarray(values, np.float64)
            for i, item in enumerate(coll):
                item.value = float(values[i]) if i < len(values) else 0.0
    update_face(obj)


def update_face(obj):
    """Write the instance for the object's stored coefficients into its mesh (with expression
    shape keys: the identity into the mesh, the expression into the keys)."""
    p = obj.momo_prt
    model = faces.load_model(p.model_path)
    if model.n_vertices != len(obj.data.vertices):
        raise MomoError(f"{p.model_path}: the model has {model.n_vertices} vertices, "
                        f"the mesh of '{obj.name}' has {len(obj.data.vertices)}")
    shape, color, expr = faces.coefficients_of(obj)
    if shape_keys.has_expression_keys(obj) and model.has_expression:
        shape_keys.write_expression_keys(obj, model, shape, expr)
        faces.write_colors(obj.data, model.colors(color if color.size else None))
        obj.data.update()
        p.status = ""
        return
    points = model.shape_points(shape if shape.size else None, expr if expr.size else None)
    faces.write_points(obj.data, points)
    faces.write_colors(obj.data, model.colors(color if color.size else None))
    obj.data.update()
    faces.update_parts(obj, model, shape, expr)
    p.status = ""


def on_coefficient_changed(item, context):
    if faces.updates_suspended():
        return
    obj = item.id_data
    if not faces.is_face(obj):
        return
    try:
        update_face(obj)
    except MomoError as e:
        obj.momo_prt.status = str(e)
