"""The Surrey Face Model in eos's binary format (github.com/patrikhuber/eos, ``share/``).

Format (a cereal binary archive, little-endian; model class version 1, as the public
``sfm_shape_3448.bin``): ``uint32 version``; the shape PCA model — ``mean``, the orthonormal
``basis`` and the ``eigenvalues`` as Eigen float matrices (``uint32 rows, uint32 cols``, then
rows × cols float32 in column order), then the ``triangle list`` (``uint64 n``, n × 3 int32); the
colour PCA model in the same layout (empty in the shape-only model: 0 rows); the per-vertex
texture coordinates (``uint64 n``, n × 2 float64). A blendshapes file
(``expression_blendshapes_3448.bin``) is ``uint64 count`` × (``uint64 length``, the name's bytes,
an Eigen float matrix of the deformation). Both are checked against ``eos-py`` in the tests.

Units mm, the Basel frame (+y up, +z out of the face). The eigenvalues are the variances; the
6 expression blendshapes (anger, disgust, fear, happiness, sadness, surprise) become a named
blendshape model. Landmarks: eos's TOML mapping ``ibug_to_sfm.txt`` (iBUG points 1-based) when
it lies beside the model (or is given).
"""
from __future__ import annotations

import os
import re
import struct

import numpy as np

from ..errors import ModelFileError
from ..files.limits import check_magnitude
from ..model.morphable import MorphableModel, PCAModel
from ..model.smooth_color import prior_record, smooth_color_model
from .common import Conversion, landmarks_at, provenance
from .ibug68 import named_vertices_in

LICENCE = ("The Surrey Face Model (share/sfm_shape_3448.bin of github.com/patrikhuber/eos) is free for use "
           "for non-commercial purposes. For commercial purposes and to obtain other model resolutions, see "
           "cvssp.org/facemodel. (eos README)")
SUPPORTED_VERSIONS = (1,)


class _Cursor:
    def __init__(self, path, data):
        self.path, self.data, self.at = path, data, 0

    def take(self, n, what):
        if self.at + n > len(self.data):
            raise ModelFileError(self.path, what, f"the file ends early (needs {self.at + n} bytes, has {len(self.data)})")
        b = self.data[self.at:self.at + n]
        self.at += n
        return b

    def u32(self, what):
        return struct.unpack("<I", self.take(4, what))[0]

    def u64(self, what):
        return struct.unpack("<Q", self.take(8, what))[0]

    def matrix(self, what, limit=1 << 28):
        rows, cols = self.u32(what), self.u32(what)
        if rows * cols > limit:
            raise ModelFileError(self.path, what, f"implausible size {rows} × {cols}")
        a = np.frombuffer(self.take(4 * rows * cols, what), "<f4").reshape(cols, rows).T
        if not np.isfinite(a).all():
            raise ModelFileError(self.path, what, "contains NaN or Inf")
        check_magnitude(self.path, what, a)
        return np.array(a, np.float64)

    def vector(self, what, dtype, width, limit=1 << 26):
        n = self.u64(what)
        if n > limit:
            raise ModelFileError(self.path, what, f"implausible length {n}")
        size = np.dtype(dtype).itemsize * width
        a = np.frombuffer(self.take(size * n, what), dtype).reshape(n, width).copy()
        if a.dtype.kind == "f":
            if not np.isfinite(a).all():
                raise ModelFileError(self.path, what, "contains NaN or Inf")
            check_magnitude(self.path, what, a)
        return a


def _read(path):
    if not os.path.isfile(path):
        raise ModelFileError(path, "", "file not found")
    with open(path, "rb") as f:
        return _Cursor(path, f.read())


def _pca(c: _Cursor, name):
    mean = c.matrix(f"{name} model mean").reshape(-1)
    basis = c.matrix(f"{name} model basis")
    ev = c.matrix(f"{name} model eigenvalues").reshape(-1)
    tris = c.vector(f"{name} model triangle list", "<i4", 3).astype(np.int64)
    return mean, basis, ev, tris


def read_eos_model(path):
    """(mean (3N,), basis (3N, K), eigenvalues (K,), triangles (M, 3), texture coordinates (N, 2))."""
    c = _read(path)
    version = c.u32("version")
    if version not in SUPPORTED_VERSIONS:
        raise ModelFileError(path, "version", f"eos model version {version} is not supported (only {SUPPORTED_VERSIONS})")
    mean, basis, ev, tris = _pca(c, "shape")
    if basis.shape != (mean.size, ev.size) or mean.size % 3:
        raise ModelFileError(path, "shape model basis", f"has shape {basis.shape}, the mean {mean.size} and "
                                                        f"eigenvalues {ev.size}")
    if tris.size == 0:
        raise ModelFileError(path, "shape model triangle list", "holds no triangles")
    if tris.min() < 0 or tris.max() >= mean.size // 3:
        raise ModelFileError(path, "shape model triangle list", "vertex index out of range")
    points = mean.reshape(-1, 3)
    if not (np.linalg.norm(np.cross(points[tris[:, 1]] - points[tris[:, 0]], points[tris[:, 2]] - points[tris[:, 0]]),
                           axis=1) > 0).any():
        raise ModelFileError(path, "shape model triangle list", "every triangle is degenerate (zero area)")
    if (ev < 0).any():
        raise ModelFileError(path, "shape model eigenvalues", "contain negative variances")
    _pca(c, "colour")
    uv = c.vector("texture coordinates", "<f8", 2)
    return mean, basis, ev, tris, uv


def read_blendshapes(path):
    """[(name, deformation (3N,))] of an eos blendshapes file."""
    c = _read(path)
    n = c.u64("blendshape count")
    if n > 10000:
        raise ModelFileError(path, "blendshape count", f"implausible count {n}")
    if n == 0:
        raise ModelFileError(path, "blendshape count", "the file holds no blendshapes")
    out = []
    for k in range(n):
        length = c.u64(f"blendshape {k} name")
        if length > 1000:
            raise ModelFileError(path, f"blendshape {k} name", "implausible length")
        name = c.take(length, f"blendshape {k} name").decode("utf-8", "replace")
        out.append((name, c.matrix(f"blendshape '{name}' deformation").reshape(-1)))
    return out


def read_ibug_mapping(path) -> dict:
    """eos's TOML mapping (``N = vertex`` lines under ``[landmark_mappings]``, N 1-based) →
    {0-based iBUG point: vertex}."""
    out = {}
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as e:
        raise ModelFileError(path, "", f"not a readable landmark mapping ({e})") from None
    for line in text.splitlines():
        m = re.match(r"\s*(\d+)\s*=\s*(\d+)", line.split("#", 1)[0])
        if m:
            out[int(m.group(1)) - 1] = int(m.group(2))
    return out


def convert(source, blendshapes=None, mapping=None, n_shape=None, n_color: int = 40) -> Conversion:
    path = os.fspath(source)
    mean, basis, ev, tris, uv = read_eos_model(path)
    n = mean.size // 3
    folder = os.path.dirname(os.path.abspath(path))
    blendshapes = blendshapes if blendshapes is not None else _beside(folder, "expression_blendshapes_%d.bin" % n)
    mapping = mapping if mapping is not None else _beside(folder, "ibug_to_sfm.txt")
    notes = []
    if n_shape is not None:
        if not 1 <= n_shape <= ev.size:
            raise ValueError(f"--shape-components must be in 1…{ev.size}, got {n_shape}")
        basis, ev = basis[:, :n_shape], ev[:n_shape]
    shape = PCAModel(mean, basis, ev, 0.0)
    expression = None
    files = [path]
    if blendshapes:
        shapes = read_blendshapes(blendshapes)
        for name, d in shapes:
            if d.size != mean.size:
                raise ModelFileError(blendshapes, f"blendshape '{name}' deformation",
                                     f"has {d.size} values, the model has {mean.size}")
        D = np.stack([d for _, d in shapes], axis=1)
        norms = np.linalg.norm(D, axis=0)
        expression = PCAModel(np.zeros(mean.size), D / norms, norms ** 2, 0.0, "blendshapes",
                              tuple(name for name, _ in shapes))
        files.append(blendshapes)
    points = mean.reshape(-1, 3)
    named = {}
    if mapping:
        lm = read_ibug_mapping(mapping)
        named = named_vertices_in(lm, n, mapping, notes)
        files.append(mapping)
    else:
        notes.append("no ibug_to_sfm.txt beside the model: it has no landmarks (give --landmark-mapping)")
    color = smooth_color_model(points, tris, n_color, source=path)
    options = {"shape_components": int(ev.size), "expressions": expression.rank if expression else 0,
               "color_components": color.rank}
    record = provenance("sfm", path, files, options, "mm",
                        {**prior_record(),
                         "licence_name": "non-commercial (Surrey Face Model)"})
    if len(uv) and len(uv) != n:
        notes.append(f"{path}: texture coordinates: {len(uv)} for {n} vertices — the UV layout is left out")
    model = MorphableModel(points, tris, shape, color, expression, landmarks_at(points, named),
                           versions={"shape": "0.9", "color": "0.9", "expression": "0.9"},
                           metadata={"licence": LICENCE, "provenance": record}, uv=(uv, tris) if len(uv) == n else None)
    return Conversion(model, tuple(notes))


def _beside(folder, name):
    p = os.path.join(folder, name)
    return p if os.path.isfile(p) else None
