"""MATLAB files of the Basel Face Model 2009 and of Deep3DFaceRecon's cut of it.

* **BFM 2009** ``01_MorphableModel.mat`` (faces.dmi.unibas.ch, behind a form): ``shapeMU``
  (3N × 1, µm), ``shapePC`` (3N × K, orthonormal), ``shapeEV`` (K × 1, *standard deviations*,
  µm), ``texMU`` (3N × 1, 0–255), ``texPC``, ``texEV`` (standard deviations, 0–255),
  ``tl`` (M × 3, 1-based). → mm (÷ 1000), colour ÷ 255, variances EV², triangles 0-based.
  Landmarks: eos's ``ibug_to_bfm2009.txt`` when given (``--landmark-mapping``).
* **Deep3DFaceRecon** ``BFM_model_front.mat``: ``meanshape`` (1 × 3N), ``idBase`` (3N × 80),
  ``exBase`` (3N × 64) — bases scaled by their standard deviations, in BFM 2009's µm ÷ 10⁵ (the
  repository's ``transferBFM09`` writes them so: decimetres) — ``meantex`` (1 × 3N, 0–255),
  ``texBase`` (3N × 80, scaled, 0–255), ``tri`` (M × 3, 1-based), ``keypoints`` (1 × 68, the
  iBUG vertices, 1-based). → mm (× 100); each scaled basis B becomes the same Gaussian in PCA
  form (B = U S Vᵀ: basis U, variances S²), the expression a PCA expression model.

Both MATLAB layouts are read: v5/v7 files with the bounded reader of ``mat5.py``, v7.3 (HDF5) with h5py (transposed).
Triangles are made counter-clockwise seen from outside (``mesh_checks.outward``).
"""
from __future__ import annotations

import os
from collections.abc import Mapping

import h5py
import numpy as np

from ..errors import ModelFileError
from ..files.limits import check_array, check_magnitude
from ..model.morphable import MorphableModel, PCAModel
from .common import Conversion, landmarks_at, provenance
from .ibug68 import named_vertices, named_vertices_in
from .mat5 import Mat5
from .mesh_checks import outward
from .sfm import read_ibug_mapping

BFM2009_FIELDS = ("shapeMU", "shapePC", "shapeEV", "texMU", "texPC", "texEV", "tl")
DEEP3D_FIELDS = ("meanshape", "idBase", "exBase", "meantex", "texBase", "tri")
BASEL_LICENCE = ("Basel Face Model: obtained from the University of Basel under its licence agreement "
                 "(faces.dmi.unibas.ch); not redistributable. See the licence you accepted.")


class MatFile(Mapping):
    """A MATLAB file's variables, read when asked for (v5/v7 with the bounded reader of
    :mod:`.mat5`, v7.3 via h5py, transposed to show as MATLAB shows them): a variable is read
    only when used, and only after its declared size is checked
    (:func:`core.files.limits.check_array`, as float64: what the converter makes of it)."""

    def __init__(self, path):
        self.path = path
        self._cache = {}
        if h5py.is_hdf5(path):
            try:
                with h5py.File(path, "r") as f:
                    self._shapes = {k: f[k].shape for k in f if isinstance(f[k], h5py.Dataset)}
            except (OSError, KeyError, ValueError, RuntimeError) as e:      # h5py's kinds for a broken file
                raise ModelFileError(path, "", f"not a readable MATLAB v7.3 (HDF5) file ({_h5_reason(e)})") from None
            self._h5 = True
        else:
            self._mat5 = Mat5(path)
            self._shapes = {name: v[0] for name, v in self._mat5.variables.items()}
            self._h5 = False

    def __contains__(self, name):           # without reading it
        return name in self._shapes

    def __iter__(self):
        return iter(self._shapes)

    def __len__(self):
        return len(self._shapes)

    def __getitem__(self, name):
        if name not in self._cache:
            check_array(self.path, name, self._shapes[name], np.float64)
            self._cache[name] = self._read(name)
        return self._cache[name]

    def _read(self, name):
        if self._h5:
            try:
                with h5py.File(self.path, "r") as f:
                    return np.asarray(f[name][()]).T
            except (OSError, KeyError, ValueError, RuntimeError, TypeError) as e:
                raise ModelFileError(self.path, name, f"cannot be read ({_h5_reason(e)})") from None
        return self._mat5.read(name)


def _h5_reason(e) -> str:
    """h5py's message without its call stack (the first line, without quotes)."""
    return (str(e).strip().strip("'\"").splitlines() or [type(e).__name__])[0]


def read_mat(path) -> MatFile:
    """The variables of a MATLAB file, each read when used (:class:`MatFile`)."""
    if not os.path.isfile(path):
        raise ModelFileError(path, "", "file not found")
    return MatFile(path)


def detect(data: dict) -> str | None:
    if all(k in data for k in ("shapeMU", "shapePC")):
        return "bfm2009"
    if all(k in data for k in ("meanshape", "idBase")):
        return "deep3d"
    return None


def _field(path, data, name, ndim=2):
    if name not in data:
        raise ModelFileError(path, name, "missing field")
    a = np.asarray(data[name])
    if a.dtype.kind not in "fiu" or a.ndim != ndim:
        raise ModelFileError(path, name, f"has type {a.dtype} and shape {a.shape}, expected a {ndim}-D numeric array")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise ModelFileError(path, name, "contains NaN or Inf")
    check_magnitude(path, name, a)
    return a


def _vector(path, data, name, size=None):
    a = _field(path, data, name).reshape(-1)
    if size is not None and a.size != size:
        raise ModelFileError(path, name, f"has {a.size} values, expected {size}")
    return a


def _triangles(path, data, name, n):
    t = _field(path, data, name)
    if t.size == 0:
        raise ModelFileError(path, name, "holds no triangles")
    if t.shape[1] != 3 and t.shape[0] == 3:
        t = t.T
    if t.shape[1] != 3:
        raise ModelFileError(path, name, f"has shape {t.shape}, expected (M, 3)")
    t = t.astype(np.int64) - 1
    if t.min() < 0 or t.max() >= n:
        raise ModelFileError(path, name, f"1-based vertex indices out of range 1…{n}")
    return t


def _scaled_to_pca(path, name, mean, B, scale, noise=0.0):
    if B.shape[0] != mean.size:
        raise ModelFileError(path, name, f"has {B.shape[0]} rows, the mean has {mean.size}")
    U, s, _ = np.linalg.svd(B * scale, full_matrices=False)
    return PCAModel(mean, U, s ** 2, noise)


def convert(source, mapping=None, n_shape=None, n_color=None, n_expression=None) -> Conversion:
    path = os.fspath(source)
    data = read_mat(path)
    kind = detect(data)
    if kind is None:
        raise ModelFileError(path, "shapeMU", "missing field (neither BFM 2009 nor Deep3DFaceRecon's BFM_model_front)")
    notes = []
    expression = None
    if kind == "bfm2009":
        mean = _vector(path, data, "shapeMU") / 1000.0
        n3 = mean.size
        pc, ev = _field(path, data, "shapePC"), _vector(path, data, "shapeEV") / 1000.0
        if pc.shape != (n3, ev.size):
            raise ModelFileError(path, "shapePC", f"has shape {pc.shape}, expected ({n3}, {ev.size})")
        tmu = _vector(path, data, "texMU", n3) / 255.0
        tpc, tev = _field(path, data, "texPC"), _vector(path, data, "texEV") / 255.0
        if tpc.shape != (n3, tev.size):
            raise ModelFileError(path, "texPC", f"has shape {tpc.shape}, expected ({n3}, {tev.size})")
        shape = PCAModel(mean, pc, ev ** 2)
        color = PCAModel(tmu, tpc, tev ** 2)
        tris = _triangles(path, data, "tl", n3 // 3)
        named = named_vertices_in(read_ibug_mapping(mapping), n3 // 3, mapping, notes) if mapping else {}
        if not mapping:
            notes.append("no landmark mapping given (--landmark-mapping ibug_to_bfm2009.txt): the model has no landmarks")
        units = "µm"
    else:
        mean = _vector(path, data, "meanshape") * 100.0
        n3 = mean.size
        shape = _scaled_to_pca(path, "idBase", mean, _field(path, data, "idBase"), 100.0)
        if "exBase" in data:
            expression = _scaled_to_pca(path, "exBase", np.zeros(n3), _field(path, data, "exBase"), 100.0)
        color = _scaled_to_pca(path, "texBase", _vector(path, data, "meantex", n3) / 255.0,
                               _field(path, data, "texBase"), 1.0 / 255.0)
        tris = _triangles(path, data, "tri", n3 // 3)
        named = {}
        if "keypoints" in data:
            kp = _vector(path, data, "keypoints").astype(np.int64) - 1
            if kp.size != 68 or kp.min() < 0 or kp.max() >= n3 // 3:
                raise ModelFileError(path, "keypoints", "expected 68 1-based vertex indices of the mesh")
            named = named_vertices(kp)
        units = "dm (BFM 2009 µm / 1e5)"
    if n3 % 3:
        raise ModelFileError(path, "shapeMU" if kind == "bfm2009" else "meanshape", "length is not a multiple of 3")
    if n_shape is not None:
        shape = shape.truncate(min(n_shape, shape.rank))
    if n_color is not None:
        color = color.truncate(min(n_color, color.rank))
    if expression is not None and n_expression is not None:
        expression = expression.truncate(min(n_expression, expression.rank))
    points = shape.mean.reshape(-1, 3)
    tris = outward(points, tris)
    files = [path] + ([mapping] if mapping else [])
    options = {"shape_components": shape.rank, "color_components": color.rank,
               "expressions": expression.rank if expression is not None else 0}
    record = provenance(kind, path, files, options, units, {"licence_name": "Basel Face Model licence"})
    model = MorphableModel(points, tris, shape, color, expression, landmarks_at(points, named),
                           versions={"shape": "0.9", "color": "0.9", "expression": "0.9"},
                           metadata={"licence": BASEL_LICENCE, "provenance": record})
    return Conversion(model, tuple(notes))
