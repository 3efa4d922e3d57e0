"""FLAME (flame.is.tue.mpg.de, behind a form): ``generic_model.pkl`` (2020) or ``flame2023*.pkl``.

Read through the allow-list unpickler (``safe_pickle.py``): a dict with ``v_template`` (5023 × 3,
metres), ``f`` (9976 × 3, 0-based), ``shapedirs`` (5023 × 3 × (S + E): S shape columns then E
expression columns; 300 + 100 in FLAME 2020 and 2023) — often chumpy arrays — and the skinning
data (joints, pose correctives), which a static face model does not use. The columns are one-σ
displacements (FLAME's coefficients are standardised), so each block becomes the same Gaussian
in PCA form by an SVD; the expression a PCA expression model. Units → mm (× 1000). FLAME has no
colour model (its albedo models are separate downloads): the smooth albedo prior. Landmarks:
FLAME's embedding (faces and barycentric coordinates) is not read yet; landmarks can be clicked.
"""
from __future__ import annotations

import os

import numpy as np

from ..errors import ModelFileError
from ..model.morphable import MorphableModel, PCAModel
from ..model.smooth_color import smooth_color_model
from . import safe_pickle
from .common import Conversion, provenance
from .mesh_checks import outward

LICENCE = ("FLAME: obtained from flame.is.tue.mpg.de under its licence (non-commercial scientific research "
           "only unless licensed otherwise); not redistributable. See the licence you accepted.")
N_SHAPE_COLUMNS = 300


def _array(path, d, key):
    if key not in d:
        raise ModelFileError(path, key, "missing field")
    v = d[key]
    a = v.array() if isinstance(v, safe_pickle.Stand) else np.asarray(v)
    if a.dtype.kind not in "fiu":
        raise ModelFileError(path, key, f"has type {a.dtype}, expected numbers")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise ModelFileError(path, key, "contains NaN or Inf")
    return a


def read_flame(path) -> dict:
    if not os.path.isfile(path):
        raise ModelFileError(path, "", "file not found")
    with open(path, "rb") as f:
        data = f.read()
    try:
        d = safe_pickle.load(data)
    except safe_pickle.UnsafePickle as e:
        raise ModelFileError(path, "", str(e)) from None
    except Exception as e:  # noqa: BLE001  (a broken pickle raises many kinds)
        raise ModelFileError(path, "", f"not a readable FLAME pickle ({type(e).__name__}: {e})") from None
    if not isinstance(d, dict):
        raise ModelFileError(path, "", f"holds a {type(d).__name__}, expected FLAME's dict")
    return d


def convert(source, n_shape=None, n_expression=None, n_color: int = 40) -> Conversion:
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
    color = smooth_color_model(points, tris, n_color)
    options = {"shape_components": shape.rank, "expressions": expression.rank if expression else 0,
               "color_components": color.rank}
    record = provenance("flame", path, [path], options, "m",
                        {"color_model": "smooth albedo prior (core/model/smooth_color.py); the source has none"})
    model = MorphableModel(points, tris, shape, color, expression, {},
                           versions={"shape": "0.9", "color": "0.9", "expression": "0.9"},
                           metadata={"licence": LICENCE, "provenance": record})
    return Conversion(model, ("FLAME's landmark embedding is not read: the model has no landmarks; click them "
                              "in Blender or give a landmark file",))
