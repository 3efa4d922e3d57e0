"""MediaPipe's 468-point face mesh and its iris model, on a region of interest of the photo.

As in MediaPipe's ``face_landmark`` graphs: the region is a square around the face, rotated
so that the eyes are level (the rotation of the line right eye → left eye, in the subject's
terms), 1.5 × the face box; it is resampled to 192×192 with values in [0, 1]. The model returns
468 points (x, y in crop pixels, z relative depth in the same units, smaller = nearer the
camera) and a face-presence logit. The iris model sees a 64×64 square of 2.3 × the eye-corner
distance around each eye (the subject's right eye mirrored, since the model is trained on the
left); output 0 of its 5 iris points is the pupil centre.
"""
from __future__ import annotations

import numpy as np

from . import crops

MESH_INPUT = 192
IRIS_INPUT = 64
ROI_SCALE = 1.5
IRIS_SCALE = 2.3
# the eye corners (subject's right eye: outer, inner; left eye: inner, outer) in the 468 mesh
RIGHT_EYE_CORNERS = (33, 133)
LEFT_EYE_CORNERS = (362, 263)


def _rotation(p_start, p_end) -> float:
    """The angle that brings the line start → end to horizontal (image coordinates, y down)."""
    d = np.asarray(p_end, np.float64) - np.asarray(p_start, np.float64)
    return float(np.arctan2(d[1], d[0]))


def roi_from_box(face) -> crops.Rect:
    """The mesh input region for a detector box (``blazeface.FaceBox``)."""
    x0, y0, x1, y1 = face.box
    r = _rotation(face.keypoints[0], face.keypoints[1])
    return crops.Rect((x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0, r).scaled(ROI_SCALE)


def roi_from_mesh(points: np.ndarray) -> crops.Rect:
    """The region MediaPipe tracks with from one mesh to the next: the mesh's bounding box in
    the frame rotated by the eye line (outer corners 33 → 263), 1.5 × its long side."""
    P = np.asarray(points, np.float64)[:, :2]
    r = _rotation(P[33], P[263])
    c, s = np.cos(r), np.sin(r)
    local = P @ np.array([[c, -s], [s, c]])          # coordinates along the rotated axes
    lo, hi = local.min(0), local.max(0)
    centre = np.array([[c, -s], [s, c]]) @ ((lo + hi) / 2)
    return crops.Rect(centre[0], centre[1], hi[0] - lo[0], hi[1] - lo[1], r).scaled(ROI_SCALE)


def run_mesh(model, rgb: np.ndarray, roi: crops.Rect):
    """(points (468, 3) in continuous photo pixels — z scaled like x —, face-presence score)."""
    A = roi.crop_to_image(MESH_INPUT, MESH_INPUT)
    x = crops.warp(rgb, A, MESH_INPUT, MESH_INPUT, border="replicate")
    out = model.run(x[None])
    raw = out["conv2d_21"].reshape(468, 3).astype(np.float64)
    score = 1.0 / (1.0 + np.exp(-float(out["conv2d_31"].reshape(-1)[0])))
    xy = crops.apply(A, raw[:, :2])
    z = raw[:, 2] * roi.width / MESH_INPUT
    return np.column_stack([xy, z]), score


def run_iris(model, rgb: np.ndarray, points: np.ndarray) -> dict:
    """Pupil centres {"right": (x, y), "left": (x, y)} (continuous photo pixels) from the mesh's
    eye corners."""
    P = np.asarray(points, np.float64)[:, :2]
    out = {}
    for side, (a, b) in (("right", RIGHT_EYE_CORNERS), ("left", LEFT_EYE_CORNERS)):
        centre = (P[a] + P[b]) / 2
        width = float(np.linalg.norm(P[b] - P[a]))
        roi = crops.Rect(centre[0], centre[1], width, width, _rotation(P[a], P[b])).scaled(IRIS_SCALE)
        A = roi.crop_to_image(IRIS_INPUT, IRIS_INPUT)
        if side == "right":   # mirror the crop: u → 64 − u
            A = A @ np.array([[-1.0, 0.0, IRIS_INPUT], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        x = crops.warp(rgb, A, IRIS_INPUT, IRIS_INPUT, border="replicate")
        iris = model.run(x[None])["output_iris"].reshape(5, 3)
        out[side] = tuple(crops.apply(A, iris[:1, :2])[0])
    return out


def vertex_normals(points: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Unit normals (468, 3) of the mesh surface at each point, from its edge neighbours: the
    least-variance direction of the 1-ring (a local plane fit), oriented towards the camera side
    of the face (the face's own least-variance direction, pointing to −z)."""
    P = np.asarray(points, np.float64)
    n = len(P)
    E = np.asarray(edges, np.int64)
    E = np.concatenate([E, E[:, ::-1]])
    order = np.argsort(E[:, 0], kind="stable")
    E = E[order]
    starts = np.searchsorted(E[:, 0], np.arange(n + 1))
    # the face's forward direction
    w, V = np.linalg.eigh(np.cov((P - P.mean(0)).T))
    forward = V[:, 0] * (-1.0 if V[2, 0] > 0 else 1.0)
    normals = np.zeros((n, 3))
    degree = np.diff(starts)
    for d in np.unique(degree):            # vectorised per neighbourhood size (a handful of sizes)
        if d < 2:
            continue
        idx = np.flatnonzero(degree == d)
        nb = E[starts[idx][:, None] + np.arange(d)[None, :], 1]          # (k, d)
        ring = np.concatenate([P[idx][:, None, :], P[nb]], axis=1)        # (k, d+1, 3)
        ring = ring - ring.mean(1, keepdims=True)
        cov = np.einsum("kni,knj->kij", ring, ring)
        _, vecs = np.linalg.eigh(cov)
        normals[idx] = vecs[:, :, 0]
    flip = normals @ forward < 0
    normals[flip] *= -1
    return normals


__all__ = ["roi_from_box", "roi_from_mesh", "run_mesh", "run_iris", "vertex_normals",
           "MESH_INPUT", "IRIS_INPUT"]
