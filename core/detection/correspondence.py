"""Which vertex of a face model each point of MediaPipe's 468-point face mesh stands for.

The detector's mesh is a face of its own topology. To fit a model to all of it, each mesh point
needs a point of the model's surface. It is made once per model, by the detector itself: the
model's mean face is rendered (its mean colour under a soft frontal light, 512², the face about
half the image high) frontally and turned ±0.35 rad; the detector runs on each rendering; each
mesh point is taken to the nearest vertex the rendering shows (window position, TLMS pixels),
weighted by how squarely the detector's mesh faces the camera there; the weighted mean of those
vertices' 3D points (those within 2 % of the face's height of the most squarely seen one) is
snapped to the nearest vertex. A point whose nearest visible vertex is
farther than 2 % of the face's height from it in every view (off the model's region) is left
out, and so are the 36 points of the face's outline (MediaPipe's ``FACE_OVAL``): they lie on
the silhouette, not on fixed points of the surface. The outline's lower part (``CONTOUR``, 23
points from temple to temple over the chin) gets instead the vertex nearest to it in the frontal
view alone — where the outline lies on the mean face seen from the front — from which the fit lets
it slide over the model's silhouette (:mod:`core.fitting.problem.contour`).

The correspondences are stored as the model's landmarks named ``mediapipe.NNN`` (the mesh index,
three digits): ``convert`` and ``synth`` write them into the model file; the detector names the
same points of a photo so (:func:`.detector.detect_all`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..errors import MomoError
from ..render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from ..render import projection
from ..render.renderer import MoMoRenderer
from ..model.mesh_names import CONTOUR, FACE_OVAL, MESH_POINTS, PREFIX, is_dense, mesh_index, mesh_name

VIEW_YAWS = (0.0, -0.35, 0.35)
SIZE = 512
FACE_FRACTION = 0.5          # the face's height in the rendering, of the image's
MAX_DISTANCE = 0.02          # of the face's height: a farther nearest vertex is off the model
AGREE = 0.02                 # of the face's height: the views' vertices of one point agree within this


@dataclass(frozen=True)
class Correspondence:
    """Mesh index → model vertex, and how well each was found: ``spread`` (mm) the RMS distance
    of the views' vertices from their mean, ``views`` how many views saw the point. ``contour``:
    outline index (``CONTOUR``) → the vertex where the frontal view's outline lies (the outline's
    points are among ``left_out``: they are not fixed points)."""
    vertices: dict
    spread: dict
    views: dict
    left_out: tuple
    contour: dict = None

    def landmark_points(self, points) -> dict:
        """name → 3D point (the model's mean) of every correspondence."""
        P = np.asarray(points, np.float64)
        return {mesh_name(i): P[v] for i, v in sorted(self.vertices.items())}


def with_dense_landmarks(model, correspondence: Correspondence):
    """``model`` with the correspondence's landmarks added (``mediapipe.NNN`` on their vertices;
    earlier ones of that name replaced)."""
    from dataclasses import replace
    from ..model.morphable import Landmark
    P = np.asarray(model.points, np.float64)
    kept = {k: v for k, v in model.landmarks.items() if not is_dense(k)}
    for i, v in sorted(correspondence.vertices.items()):
        kept[mesh_name(i)] = Landmark(mesh_name(i), tuple(float(x) for x in P[v]), int(v),
                                      f"MediaPipe face mesh point {i}")
    for i, v in sorted((correspondence.contour or {}).items()):
        kept[mesh_name(i)] = Landmark(mesh_name(i), tuple(float(x) for x in P[v]), int(v),
                                      f"MediaPipe face outline point {i} (frontal; slides on the silhouette)")
    return replace(model, landmarks=kept)


def view(model, yaw: float) -> RenderParameter:
    """The rendering the correspondence is made from: the mean face at ``yaw``, its height
    ``FACE_FRACTION`` of the image."""
    L = np.zeros((9, 3))
    L[0], L[2] = 1.0, 0.25            # ambient and a little from the camera's side (z)
    P = np.asarray(model.points, np.float64)
    height = float(np.ptp(P[:, 1]))
    p = RenderParameter.default_square().with_image_size(ImageSize(SIZE, SIZE)).with_environment_map(
        SphericalHarmonicsLight(L)).with_momo(MoMoInstance((), ()))
    centre = P.mean(0)
    distance = 10.0 * height
    for _ in range(2):        # the projected height is about ∝ 1/distance: rescale once, then check
        q = p.with_pose(Pose(1.0, tuple(-centre[:2]) + (-distance - centre[2],), yaw=yaw))
        shown = float(np.ptp(projection.project(q, P)[:, 1]))
        distance *= shown / (FACE_FRACTION * SIZE)
    return p.with_pose(Pose(1.0, tuple(-centre[:2]) + (-distance - centre[2],), yaw=yaw))


def build(model, detect) -> Correspondence:
    """The correspondence of ``model`` (neutral, its mean) from ``detect(rgb (H, W, 3)) ->
    (mesh (468, 3) continuous pixels, facing (468,) cosines)``."""
    neutral = model.neutral() if model.expression is not None else model
    r = MoMoRenderer(neutral)
    P = np.asarray(neutral.points, np.float64)
    height = float(np.ptp(P[:, 1]))
    votes = [[] for _ in range(MESH_POINTS)]
    contour = {}
    seen_any = False
    for yaw in VIEW_YAWS:
        p = view(neutral, yaw)
        img = r.render(p)
        rgb = np.where(img[..., 3:] > 0, img[..., :3], 0.5)
        try:
            mesh, facing = detect(rgb)
        except MomoError:
            continue
        seen_any = True
        visible = np.flatnonzero(r.vertex_visibility(p))
        win = projection.project(p, P[visible])[:, :2]
        dist, nearest = cKDTree(win).query(np.asarray(mesh, np.float64)[:, :2] - 0.5)
        px_per_unit = float(np.ptp(projection.project(p, P)[:, 1])) / height
        for i in range(MESH_POINTS):
            if dist[i] / px_per_unit <= MAX_DISTANCE * height and facing[i] > 0.2:
                votes[i].append((visible[nearest[i]], float(facing[i])))
        if yaw == 0.0:
            for i in CONTOUR:
                if dist[i] / px_per_unit <= MAX_DISTANCE * height:
                    contour[i] = int(visible[nearest[i]])
    if not seen_any:
        raise MomoError("the detector found no face in the renderings of the model's mean face")
    tree = cKDTree(P)
    vertices, spread, views, left = {}, {}, {}, []
    oval = set(FACE_OVAL)
    for i in range(MESH_POINTS):
        if i in oval or not votes[i]:
            left.append(i)
            continue
        v = np.array([a for a, _ in votes[i]])
        w = np.array([b for _, b in votes[i]])
        anchor = P[v[np.argmax(w)]]         # the view that sees it most squarely; views that disagree
        keep = np.linalg.norm(P[v] - anchor, axis=1) <= AGREE * height    # (through an eye opening) drop out
        v, w = v[keep], w[keep]
        mean = (P[v] * w[:, None]).sum(0) / w.sum()
        vertices[i] = int(tree.query(mean)[1])
        spread[i] = float(np.sqrt(((P[v] - mean) ** 2).sum(1).mean()))
        views[i] = len(v)
    return Correspondence(vertices, spread, views, tuple(left), contour)


__all__ = ["PREFIX", "MESH_POINTS", "FACE_OVAL", "Correspondence", "build", "view", "with_dense_landmarks",
           "with_dense_landmarks_if_possible", "mesh_name", "mesh_index",
           "is_dense"]


def with_dense_landmarks_if_possible(model):
    """(model with its dense correspondence, note) — the model as it is and a note saying why
    when the detector cannot run here or finds no face in the renderings."""
    from . import detector
    from .models import unavailable_reason
    reason = unavailable_reason()
    if reason is not None:
        return model, f"dense landmarks left out: {reason}"
    try:
        c = build(model, detector.mesh_and_facing)
    except MomoError as e:
        return model, f"dense landmarks left out: {e}"
    return with_dense_landmarks(model, c), (f"dense landmarks: {len(c.vertices)} of MediaPipe's {MESH_POINTS} mesh "
                                            f"points on the model ({len(FACE_OVAL)} outline points and "
                                            f"{len(c.left_out) - len(FACE_OVAL)} off the model left out), "
                                            f"{len(c.contour)} of the outline's {len(CONTOUR)} sliding on its silhouette")
