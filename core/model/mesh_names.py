"""Names of the points of MediaPipe's 468-point face mesh as landmarks: ``mediapipe.NNN`` (the
mesh index, three digits), and the mesh's outline (``FACE_OVAL``), whose points lie on the
silhouette rather than on fixed points of the skin. Its lower part (``CONTOUR``: from the temple
down the jaw, over the chin and up to the other temple) is fitted as sliding points on the model's
silhouette (:mod:`core.fitting.problem.contour`); the forehead's part, along the hairline the
detector guesses under hair, is not used."""
from __future__ import annotations

PREFIX = "mediapipe."
MESH_POINTS = 468
#: MediaPipe's face outline (FACE_OVAL), from the forehead's top clockwise in the image
FACE_OVAL = (10, 338, 297, 332, 284, 251, 389, 356, 454, 323, 361, 288, 397, 365, 379, 378, 400, 377, 152,
             148, 176, 149, 150, 136, 172, 58, 132, 93, 234, 127, 162, 21, 54, 103, 67, 109)

#: the outline's points fitted to the silhouette: FACE_OVAL from the right temple (356) over the
#: chin (152) to the left temple (127), in that order
CONTOUR = FACE_OVAL[FACE_OVAL.index(356):FACE_OVAL.index(127) + 1]


def mesh_name(index: int) -> str:
    return f"{PREFIX}{index:03d}"


def mesh_index(name: str):
    """The mesh index of a ``mediapipe.NNN`` name, else None."""
    if name.startswith(PREFIX) and name[len(PREFIX):].isdigit():
        return int(name[len(PREFIX):])
    return None


def is_dense(name: str) -> bool:
    return mesh_index(name) is not None


_CONTOUR = frozenset(CONTOUR)


def is_contour(name: str) -> bool:
    """Whether ``name`` is one of the outline's sliding points (``CONTOUR``)."""
    return mesh_index(name) in _CONTOUR


__all__ = ["PREFIX", "MESH_POINTS", "FACE_OVAL", "CONTOUR", "mesh_name", "mesh_index", "is_dense", "is_contour"]
