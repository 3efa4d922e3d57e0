"""Landmarks of a face in a photo, named as the Basel models name them, fully offline.

``detect(image)`` runs MediaPipe's face detector, then its face mesh on the face (twice: the
second time on the region the first mesh gives, as MediaPipe's tracking does), then the
iris model for the pupils, and returns every face with its named landmarks in TLMS pixels
(x right, y down, pixel i at coordinate i).

Per landmark: ``confidence`` = the mesh model's face-presence score × how squarely the
surface faces the camera there (the cosine between the mesh's normal and the view
direction, from the mesh's own 3D shape), and ``visible`` = that cosine > ``VISIBLE_COSINE``:
points on the far side of a turned head are marked not visible, as a user would mark them.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import MomoError
from ..files.landmarks import TLMSLandmark
from . import blazeface, crops, face_mesh, models
from .bfm_names import MESH_TO_BFM, PUPIL
from ..model.mesh_names import CONTOUR, FACE_OVAL, mesh_name

MIN_PRESENCE = 0.5          # the face mesh's own face/no-face score, as MediaPipe uses it
VISIBLE_COSINE = 0.15       # ≈ 81° between surface normal and view direction


class NoFaceFound(MomoError):
    pass


@dataclass(frozen=True)
class DetectedLandmark:
    name: str
    x: float
    y: float
    visible: bool
    confidence: float


@dataclass(frozen=True)
class DetectedFace:
    """One face: detector box (continuous pixels) and score, mesh presence score, the 468 mesh
    points (continuous pixels, z relative depth in pixels), the named landmarks."""
    box: tuple
    score: float
    presence: float
    mesh: np.ndarray = field(repr=False)
    landmarks: tuple = ()

    @property
    def size(self) -> float:
        return float(max(self.box[2] - self.box[0], self.box[3] - self.box[1]))

    def tlms(self) -> list:
        return [TLMSLandmark(l.name, (l.x, l.y), l.visible) for l in self.landmarks]

    def landmark(self, name):
        for l in self.landmarks:
            if l.name == name:
                return l
        raise KeyError(name)


_MODELS = None


def _models():
    global _MODELS
    if _MODELS is None:
        _MODELS = models.load()
    return _MODELS


def available() -> bool:
    return models.unavailable_reason() is None


def _candidates(detector, rgb):
    faces = blazeface.detect_faces(detector, rgb)
    if faces:
        return faces
    # small faces in a large photo: the short-range model wants the face to fill a good part of
    # its input, so look again in overlapping half-size tiles
    h, w = rgb.shape[:2]
    side = min(h, w) // 2
    if side < 64:
        return []
    found = []
    for y0 in np.linspace(0, h - side, 3).astype(int):
        for x0 in np.linspace(0, w - side, 3).astype(int):
            for f in blazeface.detect_faces(detector, rgb[y0:y0 + side, x0:x0 + side]):
                found.append(blazeface.FaceBox(f.score, (f.box[0] + x0, f.box[1] + y0, f.box[2] + x0, f.box[3] + y0),
                                               f.keypoints + (x0, y0)))
    if not found:
        return []
    found.sort(key=lambda f: -f.score)
    kept = []
    for f in found:       # the same face seen from two tiles: keep the better one
        if all(blazeface.iou(np.array(f.box), np.array([k.box]))[0] < 0.3 for k in kept):
            kept.append(f)
    return kept


def _named(mesh, pupils, normals, presence, names):
    out = []
    for name, index in MESH_TO_BFM.items():
        if names is not None and name not in names:
            continue
        if index == PUPIL:
            side = "right" if name.startswith("right.") else "left"
            x, y = pupils[side]
            a, b = face_mesh.RIGHT_EYE_CORNERS if side == "right" else face_mesh.LEFT_EYE_CORNERS
            facing = float(-(normals[a, 2] + normals[b, 2]) / 2)
        else:
            x, y = mesh[index, :2]
            facing = float(-normals[index, 2])
        out.append(DetectedLandmark(name, float(x) - 0.5, float(y) - 0.5, facing > VISIBLE_COSINE,
                                    float(presence * np.clip(facing, 0.0, 1.0))))
    fixed = set(range(len(mesh))) - set(FACE_OVAL)
    contour = set(CONTOUR)
    for index in range(len(mesh)):          # the whole mesh, for models with its correspondence
        name = mesh_name(index)
        if index not in fixed | contour or names is None or name not in names:      # asked for by name (a model's)
            continue
        if index in contour:       # the outline is seen from every side: the silhouette, wherever it lies
            visible, confidence = True, float(presence)
        else:
            facing = float(-normals[index, 2])
            visible, confidence = facing > VISIBLE_COSINE, float(presence * np.clip(facing, 0.0, 1.0))
        out.append(DetectedLandmark(name, float(mesh[index, 0]) - 0.5, float(mesh[index, 1]) - 0.5,
                                    visible, confidence))
    return tuple(out)


def detect_all(image, names=None, source: str = "image") -> list:
    """Every face in ``image`` (any array ``crops.as_rgb`` takes), largest first.
    ``names``: keep only these landmark names (e.g. the model's); the face mesh's points
    (``mediapipe.NNN``: all but the outline's, and the outline's lower part, ``CONTOUR``, always
    visible) only when named there — None: the named landmarks."""
    rgb = crops.as_rgb(image, source)
    detector, mesh_model, iris_model, edges = _models()
    faces = []
    for box in _candidates(detector, rgb):
        mesh, presence = face_mesh.run_mesh(mesh_model, rgb, face_mesh.roi_from_box(box))
        if presence < MIN_PRESENCE:
            continue
        mesh, presence = face_mesh.run_mesh(mesh_model, rgb, face_mesh.roi_from_mesh(mesh))
        if presence < MIN_PRESENCE:
            continue
        pupils = face_mesh.run_iris(iris_model, rgb, mesh)
        normals = face_mesh.vertex_normals(mesh, edges)
        faces.append(DetectedFace(box.box, box.score, presence, mesh, _named(mesh, pupils, normals, presence, names)))
    faces.sort(key=lambda f: -f.size)
    return faces


def mesh_and_facing(image, source: str = "image"):
    """The largest face's 468 mesh points (continuous pixels, z relative depth) and per point the
    cosine between the mesh's normal and the view direction; ``NoFaceFound`` when there is none."""
    f = detect(image, names=(), source=source)
    normals = face_mesh.vertex_normals(f.mesh, _models()[3])
    return f.mesh, -normals[:, 2]


def detect(image, names=None, face: int | None = None, source: str = "image") -> DetectedFace:
    """The largest face (or the ``face``-th, 0 = largest); ``NoFaceFound`` when there is none."""
    faces = detect_all(image, names, source)
    if not faces:
        raise NoFaceFound(f"{source}: no face found")
    if face is None:
        return faces[0]
    if not 0 <= face < len(faces):
        raise NoFaceFound(f"{source}: face {face} asked for, but {len(faces)} found (0 = the largest)")
    return faces[face]


__all__ = ["detect", "detect_all", "mesh_and_facing", "available", "NoFaceFound", "DetectedFace", "DetectedLandmark",
           "VISIBLE_COSINE"]
