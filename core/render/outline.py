"""The face's outline on the model: where MediaPipe's lower face oval (``mesh_names.CONTOUR``)
lies on the model's surface at a state — the silhouette, not fixed vertices.

The outline's points lie where the face's surface turns away from the camera; turn the head and
the cheek's outline is another line on the skin. So each point has a set of candidate vertices —
made once from the model's mean, seen from the front — and at a state its vertex is the candidate
the camera sees farthest out along the outline's normal: where that strip of skin leaves the
silhouette.

Candidates of outline point i, whose frontal vertex is p (the model's landmark ``mediapipe.NNN``,
:mod:`core.detection.correspondence`), in model coordinates (x, y the frontal image's axes,
z towards the camera) with the model's frontal outline's outward normal n and tangent t in x, y:

* across the outline within ``STRIP`` × the face's width W of p: |t · (v − p)| ≤ STRIP·W;
* not outward of p seen frontally: n · (v − p) ≤ ``INWARD`` · W — seen from the front the outline
  lies at p (where the detector put it on the mean face: below it may lie skin the detector takes
  for under the chin, or the neck), and turned, the silhouette moves onto skin that lay inward of
  it, behind or in front;
* within ``REACH`` × W of p (3D): the skin the outline slides over for the yaws and pitches a
  photo shows, not the back of the head;
* turned away from the front: |n_z| ≤ ``GRAZING`` at the mean (the face's front and the neck's
  front, which can lie outward of the jaw line in the image, are never its silhouette);
* p itself always.

The outline's normal at a point: perpendicular to the chord between its neighbours on the outline
(the point and its one neighbour at the ends), pointing away from the outline's centroid. Window
pixels (x right, y down), as :func:`.projection.project` gives them.
"""
from __future__ import annotations

import numpy as np

from ..model.mesh_names import CONTOUR, is_contour, mesh_index
from ..model.mesh import vertex_normals
from . import projection

STRIP = 0.025      # × the face's width: the candidates' half-width across the outline
REACH = 0.3        # × the face's width: how far from the frontal vertex the outline may slide
INWARD = 0.005     # × the face's width: how far outward of the frontal vertex (seen frontally) a candidate may lie
GRAZING = 0.8      # |n_z| of a candidate's mean normal at most (a normal 37° off the image plane)


def outline_normals(xy: np.ndarray) -> np.ndarray:
    """Unit outward normals (k, 2) of an ordered open polyline ``xy`` (k ≥ 2, k, 2): perpendicular to
    the chord between each point's neighbours, away from the points' centroid."""
    xy = np.asarray(xy, np.float64)
    nxt = np.vstack([xy[1:], xy[-1:]])
    prv = np.vstack([xy[:1], xy[:-1]])
    chord = nxt - prv
    n = np.stack([chord[:, 1], -chord[:, 0]], 1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    outward = xy - xy.mean(0)
    return n * np.where((n * outward).sum(1) < 0, -1.0, 1.0)[:, None]


def candidate_vertices(model, contour_names) -> list:
    """Per outline point (``contour_names``, the model has them), the indices of its candidate
    vertices (the module's rules) — the frontal vertex first."""
    P = np.asarray(model.points, np.float64)
    frontal = np.array([model.landmarks[n].vertex for n in contour_names])
    if len(frontal) < 2:
        return [np.array([v]) for v in frontal]
    order = ordered(contour_names)
    normal = np.empty((len(frontal), 2))
    normal[order] = outline_normals(P[frontal[order], :2])
    tangent = np.stack([-normal[:, 1], normal[:, 0]], 1)
    every = [lm.vertex for n, lm in model.landmarks.items() if is_contour(n)]      # the whole outline's
    width = float(np.ptp(P[every, 0]))
    nz = np.abs(vertex_normals(P, model.triangles)[:, 2])
    grazing = np.flatnonzero(nz <= GRAZING)
    out = []
    for v0, t, n in zip(frontal, tangent, normal):
        d = P[grazing] - P[v0]
        keep = ((np.abs(d[:, :2] @ t) <= STRIP * width) & (d[:, :2] @ n <= INWARD * width)
                & (d[:, 2] >= -INWARD * width) & (np.linalg.norm(d, axis=1) <= REACH * width))
        out.append(np.concatenate([[v0], grazing[keep][grazing[keep] != v0]]))
    return out


class OutlineCandidates:
    """The candidates of outline points ``names`` of ``model`` (:func:`candidate_vertices`), flat:
    ``flat`` (M,) vertex indices, ``owner`` (M,) the point each belongs to, ``starts`` (k,) where each
    point's run begins (the frontal vertex)."""

    def __init__(self, model, names):
        self.names = list(names)
        runs = candidate_vertices(model, self.names) if self.names else []
        self.flat = np.concatenate(runs).astype(np.int64) if runs else np.zeros(0, np.int64)
        self.owner = (np.concatenate([np.full(len(c), i) for i, c in enumerate(runs)]).astype(np.int64)
                      if runs else np.zeros(0, np.int64))
        self.starts = np.concatenate([[0], np.cumsum([len(c) for c in runs])[:-1]]).astype(np.int64) if runs \
            else np.zeros(0, np.int64)

    def select(self, window: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Indices into ``flat`` (k,): per point, the candidate whose window position (``window``
        (M, 2), the candidates') lies farthest along its normal (``normals`` (k, 2)); the first of ties."""
        out = (window * normals[self.owner]).sum(1)
        best = np.maximum.reduceat(out, self.starts)
        hit = np.flatnonzero(out >= best[self.owner])
        return hit[np.unique(self.owner[hit], return_index=True)[1]]


def ordered(names) -> np.ndarray:
    """The order (argsort) of outline point names along the outline (``CONTOUR``'s order)."""
    return np.argsort([CONTOUR.index(mesh_index(n)) for n in names])


def silhouette_window(model, params, points, names) -> np.ndarray:
    """Window positions (k, 3) of outline points ``names`` on the instance ``points`` (N, 3) at
    ``params``: each the silhouette along the outline's normal, the normals those of the frontal
    vertices' projections (a rendered target's outline). Fewer than 2 points: the frontal vertices."""
    names = list(names)
    frontal = np.array([model.landmarks[n].vertex for n in names], np.int64)
    if len(names) < 2:
        return projection.project(params, points[frontal])
    c = OutlineCandidates(model, names)
    order = ordered(names)
    normals = np.empty((len(names), 2))
    normals[order] = outline_normals(projection.project(params, points[frontal[order]])[:, :2])
    win = projection.project(params, points[c.flat])
    return win[c.select(win[:, :2], normals)]


__all__ = ["GRAZING", "INWARD", "REACH", "STRIP", "OutlineCandidates", "candidate_vertices", "ordered", "outline_normals",
           "silhouette_window"]
