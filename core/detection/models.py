"""Where the detector's model files are, and whether detection is available.

The files (MediaPipe 0.10.21's models, Apache-2.0) live in the package's ``face_models/``
folder: the extension zips carry them, and a git checkout gets them with
``tools/fetch_face_models.py`` (``./run test``, ``./run build`` and ``./run demo`` run it).
``MOMO_PRT_FACE_MODELS`` names another folder.
"""
from __future__ import annotations

import hashlib
import os

import numpy as np

from ..errors import MomoError
from .tflite import TFLiteModel

PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DETECTOR = "face_detection_short_range.tflite"
MESH = "face_landmark.tflite"
IRIS = "iris_landmark.tflite"
EDGES = "face_mesh_edges.txt"
SHA256 = {
    DETECTOR: "bbff11cebd1eb27a1e004cae0b0e63ec8c551cbf34a4451148b4908b8db3eca8",
    MESH: "1055cb9d4a9ca8b8c688902a3a5194311138ba256bcc94e336d8373a5f30c814",
    IRIS: "d1744d2a09c25f501d39eba4faff47e53ecca8852c5ce19bce8eeac39357521f",
}


class DetectorUnavailable(MomoError):
    """Landmark detection cannot run here; the message says why and what to do."""


def models_dir() -> str:
    return os.environ.get("MOMO_PRT_FACE_MODELS") or os.path.join(PACKAGE_ROOT, "face_models")


def missing_files(folder=None) -> list:
    folder = folder or models_dir()
    return [n for n in (DETECTOR, MESH, IRIS, EDGES) if not os.path.isfile(os.path.join(folder, n))]


def unavailable_reason():
    """None when detection can run, else one line saying why not."""
    missing = missing_files()
    if missing:
        return (f"landmark detection unavailable: {models_dir()} lacks {', '.join(missing)} "
                f"(a git checkout gets them with tools/fetch_face_models.py)")
    return None


def load():
    """(detector, mesh, iris TFLiteModels, mesh edges (E, 2)); raises DetectorUnavailable."""
    reason = unavailable_reason()
    if reason:
        raise DetectorUnavailable(reason)
    folder = models_dir()
    models = []
    for name in (DETECTOR, MESH, IRIS):
        path = os.path.join(folder, name)
        with open(path, "rb") as f:
            data = f.read()
        if hashlib.sha256(data).hexdigest() != SHA256[name]:
            raise DetectorUnavailable(f"{path}: not the expected model file (SHA-256 differs); fetch it again")
        models.append(TFLiteModel(data, path))
    edges = np.loadtxt(os.path.join(folder, EDGES), dtype=np.int64, ndmin=2)
    return (*models, edges)


__all__ = ["DetectorUnavailable", "models_dir", "missing_files", "unavailable_reason", "load", "SHA256", "EDGES"]
