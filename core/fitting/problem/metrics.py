"""How good a fit is: the ground-truth error measures of the tutorial (its quantitative experiment),
and the image and landmark errors every fit reports.

* avgImageError: mean RGB distance (Euclidean norm) between the rendering and the target
  over the rendering's face pixels (alpha = 1);
* avgShapeError: mean vertex distance between the instances (model units, mm);
* avgTextureError: mean per-vertex RGB distance between the instances' colours;
* IlluminationError: L2 distance of the SH coefficient vectors (r, g, b per coefficient),
  zero-padded to equal length;
* PositionError: distance of the pose translations (mm).
"""
from __future__ import annotations

import numpy as np

from ...model.mesh_names import is_contour


def avg_image_error(rendering: np.ndarray, target: np.ndarray) -> float:
    m = rendering[..., 3] == 1.0
    if not m.any():
        return float("nan")
    return float(np.linalg.norm(rendering[m, :3] - target[m, :3], axis=1).mean())


def illumination_error(a, b) -> float:
    A, B = np.asarray(a, np.float64).reshape(-1), np.asarray(b, np.float64).reshape(-1)
    n = max(A.size, B.size)
    return float(np.linalg.norm(np.pad(A, (0, n - A.size)) - np.pad(B, (0, n - B.size))))


def ground_truth_errors(renderer, params, truth_params, target, truth_model=None) -> dict:
    """The tutorial's metrics of ``params`` against the ground truth (``truth_model``
    renders the truth instance; by default the renderer's own model)."""
    model = renderer.model
    tm = truth_model or model
    inst = model.instance(params.momo.shape or None, params.momo.color or None)     # the identity (no expression)
    gt = tm.instance(truth_params.momo.shape or None, truth_params.momo.color or None)
    n = min(len(inst.points), len(gt.points))
    out = {}
    if model.has_expression and tm.has_expression and (len(params.momo.expression) or len(truth_params.momo.expression)):
        # the expression part alone: mean vertex distance (model units, mm) of E·β fitted vs true
        def part(m, beta):
            z = np.zeros(m.expression.rank)
            b = np.zeros(m.expression.rank)
            b[:min(len(beta), b.size)] = np.asarray(beta, np.float64)[:b.size]
            return (m.expression.instance_vector(b) - m.expression.instance_vector(z)).reshape(-1, 3)
        out["avgExpressionError"] = float(np.linalg.norm(part(model, params.momo.expression)
                                                         - part(tm, truth_params.momo.expression), axis=1).mean())
    return {
        **out,
        "avgImageError": avg_image_error(renderer.render(params), np.asarray(target, np.float64)),
        # over the vertices both have: a rendering model's eyes and mouth come after the face's
        "avgShapeError": float(np.linalg.norm(inst.points[:n] - gt.points[:n], axis=1).mean()),
        "avgTextureError": float(np.linalg.norm(inst.colors[:n] - gt.colors[:n], axis=1).mean()),
        "IlluminationError": illumination_error(truth_params.environment_map.array, params.environment_map.array),
        "PositionError": float(np.linalg.norm(np.subtract(truth_params.pose.translation, params.pose.translation))),
    }


def landmark_error(renderer, params, target_landmarks):
    """Mean distance in pixels between the fitted landmarks (``renderer.render_landmarks``)
    and the visible target landmarks the model knows, on fixed vertices (the outline's sliding
    points, whose place along the outline is free, are :func:`outline_error`'s); None when there
    are none."""
    fitted = {lm.name: lm.point for lm in renderer.render_landmarks(params)}
    used = [lm for lm in target_landmarks if lm.visible and lm.name in fitted and not is_contour(lm.name)]
    if not used:
        return None
    return float(np.mean([np.hypot(*np.subtract(fitted[lm.name], lm.point)[:2]) for lm in used]))


def outline_error(model, params, target_landmarks):
    """Mean distance in pixels of the target's outline points (``mesh_names.CONTOUR``, visible,
    the model has them) from the fitted face's silhouette along the target outline's normals
    (:class:`.contour.ContourTerm`); None when fewer than 3."""
    from .contour import ContourTerm
    used = [lm for lm in target_landmarks if lm.visible and is_contour(lm.name) and lm.name in model.landmarks]
    if len(used) < 3:
        return None
    term = ContourTerm(model, [lm.name for lm in used], [lm.point[:2] for lm in used], 1.0)
    return float(np.abs(term.residuals(params)).mean())
