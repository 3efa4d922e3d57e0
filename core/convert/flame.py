"""FLAME (flame.is.tue.mpg.de, behind a form): ``generic_model.pkl`` (2020) or ``flame2023*.pkl``.

Read through the allow-list unpickler (``safe_pickle.py``): a dict with ``v_template`` (5023 × 3,
metres), ``f`` (9976 × 3, 0-based), ``shapedirs`` (5023 × 3 × (S + E): S shape columns then E
expression columns; 300 + 100 in FLAME 2020 and 2023) — often chumpy arrays — and the skinning
data (joints, pose correctives), which a static face model does not use. The columns are one-σ
displacements (FLAME's coefficients are standardised), so each block becomes the same Gaussian
in PCA form by an SVD; the expression a PCA expression model. Units → mm (× 1000). FLAME has no
colour model (its albedo models are separate downloads): the smooth albedo prior.

Landmarks: FLAME embeds them as points on triangles (a face index and barycentric coordinates
each), in a separate file given as ``landmark_mapping``: FLAME's ``flame_static_embedding.pkl``
(``lmk_face_idx`` (51,), ``lmk_b_coords`` (51, 3): iBUG points 17–67, the jaw contour left out)
or DECA's ``landmark_embedding.npy`` (a pickled dict: ``full_lmk_faces_idx`` (1, 68),
``full_lmk_bary_coords`` (1, 68, 3), all 68 points). Both are read through the allow-list
unpickler. This project's landmarks sit on vertices: each point becomes the corner with the
largest barycentric weight (documented offset: at most half an edge, about 2 mm on FLAME).
"""
from __future__ import annotations

import os

import numpy as np

from ..errors import ModelFileError
from ..files.limits import check_magnitude
from ..model.morphable import MorphableModel, PCAModel
from ..model.smooth_color import prior_record, smooth_color_model
from . import safe_pickle
from .common import Conversion, landmarks_at, provenance
from .ibug68 import named_vertices_in
from .mesh_checks import outward

LICENCE = ("FLAME: obtained from flame.is.tue.mpg.de under its licence (non-commercial scientific research "
           "only unless licensed otherwise); not redistributable. See the licence you accepted.")
N_SHAPE_COLUMNS = 300


def _array(path, d, key):
    if key not in d:
        raise ModelFileError(path, key, "missing field")
    v = d[key]
    try:
        a = v.array() if isinstance(v, safe_pickle.Stand) else np.asarray(v)
    except safe_pickle.UnsafePickle as e:
        raise ModelFileError(path, key, str(e)) from None
    except (ValueError, TypeError, RecursionError) as e:         # ragged or deeply nested lists
        raise ModelFileError(path, key, f"not an array of numbers ({type(e).__name__})") from None
    if a.dtype.kind not in "fiu":
        raise ModelFileError(path, key, f"has type {a.dtype}, expected numbers")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise ModelFileError(path, key, "contains NaN or Inf")
    check_magnitude(path, key, a)
    return a


def _file_bytes(path) -> bytes:
    if not os.path.isfile(path):
        raise ModelFileError(path, "", "file not found")
    with open(path, "rb") as f:
        return f.read()


def _unpickled(path, data, what):
    """The object of a pickle through the allow-list unpickler; one line naming the file otherwise."""
    try:
        return safe_pickle.load(data)
    except safe_pickle.UnsafePickle as e:
        raise ModelFileError(path, "", str(e)) from None
    except Exception as e:  # noqa: BLE001  (a broken pickle raises many kinds)
        reason = " ".join(str(e).split())
        raise ModelFileError(path, "", f"not a readable {what} ({type(e).__name__}: {reason})") from None


def read_flame(path) -> dict:
    d = _unpickled(path, _file_bytes(path), "FLAME pickle")
    if not isinstance(d, dict):
        raise ModelFileError(path, "", f"holds a {type(d).__name__}, expected FLAME's dict")
    return d


def read_embedding(path) -> tuple:
    """(iBUG points (k,), triangle indices (k,), barycentrics (k, 3)) of a FLAME landmark embedding."""
    data = _file_bytes(path)
    if data[:6] == b"\x93NUMPY":                     # np.save of a dict: the pickle after the header
        major = data[6]
        header_len = int.from_bytes(data[8:10], "little") if major == 1 else int.from_bytes(data[8:12], "little")
        data = data[(10 if major == 1 else 12) + header_len:]
    d = _unpickled(path, data, "landmark embedding")
    if isinstance(d, np.ndarray) and d.dtype == object and d.shape == ():
        d = d.item()
    if not isinstance(d, dict):
        raise ModelFileError(path, "", "expected a dict (FLAME's or DECA's landmark embedding)")
    if "full_lmk_faces_idx" in d:
        faces = _array(path, d, "full_lmk_faces_idx").reshape(-1).astype(np.int64)
        bary = _array(path, d, "full_lmk_bary_coords").reshape(-1, 3)
        points = np.arange(68)
    elif "lmk_face_idx" in d:
        faces = _array(path, d, "lmk_face_idx").reshape(-1).astype(np.int64)
        bary = _array(path, d, "lmk_b_coords").reshape(-1, 3)
        points = np.arange(17, 68)
    else:
        raise ModelFileError(path, "lmk_face_idx", "missing field (neither FLAME's nor DECA's embedding)")
    if len(faces) != len(points) or len(bary) != len(points):
        raise ModelFileError(path, "", f"{len(faces)} faces and {len(bary)} barycentrics for {len(points)} iBUG points")
    return points, faces, bary


def convert(source, n_shape=None, n_expression=None, n_color: int = 40, landmark_mapping=None) -> Conversion:
    path = os.fspath(source)
    d = read_flame(path)
    v = _array(path, d, "v_template")
    if v.ndim != 2 or v.shape[1] != 3:
        raise ModelFileError(path, "v_template", f"has shape {v.shape}, expected (N, 3)")
    n = len(v)
    f = _array(path, d, "f").astype(np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or f.min() < 0 or f.max() >= n:
        raise ModelFileError(path, "f", f"expected (M, 3) vertex indices in 0…{n - 1}")
    dirs = _array(path, d, "shapedirs")
    if dirs.ndim != 3 or dirs.shape[:2] != (n, 3):
        raise ModelFileError(path, "shapedirs", f"has shape {dirs.shape}, expected ({n}, 3, K)")
    k = dirs.shape[2]
    s_cols = min(N_SHAPE_COLUMNS, k)
    B = dirs.reshape(3 * n, k) * 1000.0
    mean = v.reshape(-1) * 1000.0
    Bs = B[:, :min(s_cols, n_shape or s_cols)]
    U, s, _ = np.linalg.svd(Bs, full_matrices=False)
    shape = PCAModel(mean, U, s ** 2)
    expression = None
    if k > s_cols:
        Be = B[:, s_cols:s_cols + (n_expression or k - s_cols)]
        Ue, se, _ = np.linalg.svd(Be, full_matrices=False)
        expression = PCAModel(np.zeros(3 * n), Ue, se ** 2)
    points = mean.reshape(-1, 3)
    tris = outward(points, f)
    color = smooth_color_model(points, tris, n_color, source=path)
    options = {"shape_components": shape.rank, "expressions": expression.rank if expression else 0,
               "color_components": color.rank}
    record = provenance("flame", path, [path] + ([landmark_mapping] if landmark_mapping else []), options, "m",
                        {**prior_record()})
    named, notes = {}, []
    if landmark_mapping:
        ibug, faces, bary = read_embedding(landmark_mapping)
        if faces.min() < 0 or faces.max() >= len(f):
            raise ModelFileError(landmark_mapping, "", f"triangle index out of range 0…{len(f) - 1}")
        corner = f[faces, np.argmax(bary, axis=1)]          # the source's f: the orientation does not matter
        named = named_vertices_in(dict(zip(ibug.tolist(), corner.tolist())), len(points), landmark_mapping, notes)
    else:
        notes.append("no landmark embedding given (--landmark-mapping flame_static_embedding.pkl or DECA's "
                     "landmark_embedding.npy): the model has no landmarks")
    model = MorphableModel(points, tris, shape, color, expression, landmarks_at(points, named),
                           versions={"shape": "0.9", "color": "0.9", "expression": "0.9"},
                           metadata={"licence": LICENCE, "provenance": record})
    return Conversion(model, tuple(notes))
