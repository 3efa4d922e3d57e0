"""The sliding outline's landmark term: the detector's lower face oval (``mesh_names.CONTOUR``)
fitted to the model's silhouette (:mod:`core.render.outline`), not to fixed vertices.

At a state each target outline point's model vertex is the candidate the camera sees farthest out
along the target outline's normal (at the point, perpendicular to the chord between its neighbours
on the outline, away from the outline's centroid); the residual is the distance along that normal
only: along the outline a point is free to slide (its tangent says nothing of where on the outline
the detector put it). Each point is a 1D Gaussian of σ (pixels) on that distance; natural logs.
Window pixels (x right, y down).
"""
from __future__ import annotations

import math

import numpy as np

from ...render import projection
from ...render.outline import OutlineCandidates, ordered, outline_normals
from .landmark_model import LandmarkModel

LOG_2PI = math.log(2 * math.pi)


class ContourTerm:
    """The sliding outline's landmark term of one fitting image: target outline points ``names``
    at ``target_xy`` (k, 2) window pixels, σ ``sdev`` pixels, over ``model``'s candidates."""

    def __init__(self, model, names, target_xy, sdev: float):
        self.model = model
        self.names = list(names)
        self.target_xy = np.asarray(target_xy, np.float64).reshape(-1, 2)
        self.sdev = float(sdev)
        self.normals = np.zeros((len(self.names), 2))
        if len(self.names) >= 2:
            self.normals[ordered(self.names)] = outline_normals(self.target_xy[ordered(self.names)])
        self.candidates = OutlineCandidates(model, self.names)
        self._rows = LandmarkModel(model, [""] * len(self.candidates.flat), self.candidates.flat)

    def __len__(self):
        return len(self.names)

    def selected(self, q) -> tuple:
        """(each point's vertex (k,), its window position (k, 2)) at state ``q``: the candidate
        projected farthest out along the target outline's normal."""
        if not self.names:
            return np.zeros(0, np.int64), np.zeros((0, 2))
        pts = self._rows.points(q.momo.shape, q.momo.expression)
        win = projection.project(q, pts)[:, :2]
        i = self.candidates.select(win, self.normals)
        return self.candidates.flat[i], win[i]

    def residuals(self, q) -> np.ndarray:
        """Distances (k,) pixels of the model's silhouette from the target outline along its
        normals (positive: the model's outline lies outside the target's)."""
        _, win = self.selected(q)
        return ((win - self.target_xy) * self.normals).sum(1)

    def log_value(self, q) -> float:
        """Σ of the points' 1D Gaussian log densities (natural logs)."""
        if not self.names:
            return 0.0
        r = self.residuals(q)
        k = len(r)
        return float(k * (-0.5 * LOG_2PI - math.log(self.sdev)) - 0.5 * (r * r).sum() / (self.sdev * self.sdev))

    def landmark_model(self, q) -> LandmarkModel:
        """A :class:`.LandmarkModel` of the points' vertices at ``q`` (held while the mode finder
        linearises there)."""
        vertices, _ = self.selected(q)
        return LandmarkModel(self.model, self.names, vertices)


__all__ = ["ContourTerm"]
