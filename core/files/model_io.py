"""Read and write Morphable Models in the scalismo-faces / BFM HDF5 layout.

Layout (paths relative to the model root, default ``/``; ``file.h5#/root`` picks
another root):

* ``{shape,color,expression}/model/{mean, pcaBasis, pcaVariance, noiseVariance}``
  — mean (3N,), basis (3N, K) vertex-interleaved, orthonormal columns for
  version 0.9 / 1.x; version 0.8 (or missing) stores U·sqrt(λ) and the columns are
  re-normalised on reading.
* ``M/representer/{points (3, N), cells (3, M)}`` (int32, uint32 accepted), or the
  legacy ``M/representer/reference-mesh/{vertex-coordinates (N,3), triangle-list (M,3)}``.
* ``M/version/{majorVersion, minorVersion}`` scalar ints.
* ``metadata/landmarks/json`` (scalismo landmark JSON) or ``metadata/landmarks/text``
  (TLMS 3D); each landmark is mapped to the nearest vertex within a tolerance.
* This project's additions, which other readers ignore (scalismo-faces reads only the above):
  ``metadata/expression/{kind, names}`` — ``kind`` "blendshapes" marks a named blendshape
  expression model (see core/model/morphable.py; the PCA datasets then hold the unit deltas and
  their squared norms), ``names`` a JSON list; ``metadata/source/{licence, provenance}`` — the
  converted source's licence text and a JSON record of where the file came from;
  ``metadata/uv/{coordinates (T, 2), triangles (M, 3)}`` — the source's own per-corner UV layout;
  ``metadata/parts/<name>/{points (3, n), cells (3, m), shape (3n, K), expression (3n, J)}`` —
  separate parts (eyeballs, teeth, …) with their displacement per shape / expression coefficient.

The writer produces what the current scalismo-faces reader accepts: float32 data,
int32 cells, scalar int32 versions (0.9), 1-element noiseVariance, JSON landmarks
as a scalar string. Writes are atomic.
"""
from __future__ import annotations

import datetime
import json
import os

import h5py
import numpy as np

from .atomic import atomic_path
from ..errors import LandmarkFileError, ModelFileError
from .landmarks import format_landmark_json, match_to_vertices, parse_landmark_json, parse_tlms
from ..model.morphable import Landmark, ModelPart, MorphableModel, PCAModel

SUBMODELS = ("shape", "color", "expression")
REPRESENTER_NAMES = {
    "shape": "gravis::MeshShapeRepresenter",
    "color": "gravis::MeshColorRepresenter",
    "expression": "gravis::MeshExpressionRepresenter",
}
_LEGACY_NAMES = {"gravis::Mesh Shape Representer", "gravis::Mesh Color Representer",
                 "gravis::Mesh Expression Representer"}
# Landmark matching tolerance, relative to the diagonal of the mesh bounding box.
LANDMARK_TOLERANCE = 1e-3


def split_uri(uri) -> tuple[str, str]:
    """``file.h5#/path`` → (file.h5, /path); a ``file:`` scheme prefix is accepted. A file whose
    name holds a ``#`` (``we#ird.h5``) is that file: the name is split only where the part
    before the ``#`` is a file and the whole is not."""
    s = os.fspath(uri)
    if s.startswith("file:"):
        s = s[5:]
        if s.startswith("//"):
            s = s[2:]
    if "#" not in s or os.path.exists(s):
        return s, "/"
    path, _, root = s.rpartition("#")
    if not os.path.exists(path):
        first, _, rest = s.partition("#")
        path, root = (first, rest) if os.path.exists(first) else (s, "")
    return path, root or "/"


def _to_str(value) -> str:
    if isinstance(value, np.ndarray):
        if value.size != 1:
            raise ValueError(f"expected a single string, got an array of {value.size}")
        value = value.reshape(-1)[0]
    if isinstance(value, bytes):
        value = value.decode("utf-8", errors="replace")
    return str(value).rstrip("\x00")


def _attr_str(obj, key):
    if key not in obj.attrs:
        return None
    try:
        return _to_str(obj.attrs[key]).strip()
    except (ValueError, TypeError, OSError):
        return None


class _Reader:
    def __init__(self, path, f, root):
        self.path, self.f, self.root = path, f, root

    def full(self, rel):
        return (self.root.rstrip("/") + "/" + rel).lstrip("/") if self.root != "/" else rel

    def has(self, rel):
        return self.full(rel) in self.f

    def err(self, rel, msg):
        return ModelFileError(self.path, self.full(rel), msg)

    def array(self, rel, ndim, dtype_kind="f"):
        key = self.full(rel)
        if key not in self.f:
            raise self.err(rel, "missing dataset")
        ds = self.f[key]
        if not isinstance(ds, h5py.Dataset):
            raise self.err(rel, "is a group, expected a dataset")
        try:
            a = ds[()]
        except (OSError, ValueError, TypeError) as e:
            raise self.err(rel, f"cannot read data ({e})") from None
        a = np.asarray(a)
        if a.dtype.kind not in dtype_kind:
            raise self.err(rel, f"has type {a.dtype}, expected {'float' if dtype_kind == 'f' else 'integer'} data")
        if ndim == 1 and a.ndim == 0:
            a = a.reshape(1)
        if a.ndim != ndim:
            raise self.err(rel, f"has shape {a.shape}, expected {ndim}-D data")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise self.err(rel, "contains NaN or Inf")
        return a

    def int_scalar(self, rel):
        key = self.full(rel)
        if key not in self.f:
            return None
        try:
            a = np.asarray(self.f[key][()])
            return int(a.reshape(-1)[0])
        except (OSError, ValueError, TypeError, IndexError):
            return None

    def string(self, rel):
        key = self.full(rel)
        if key not in self.f:
            return None
        try:
            return _to_str(self.f[key][()])
        except (OSError, ValueError, TypeError) as e:
            raise self.err(rel, f"cannot read string ({e})") from None


def _read_representer(r: _Reader, sub):
    rep = f"{sub}/representer"
    if not r.has(rep):
        raise r.err(rep, "missing representer group")
    grp = r.f[r.full(rep)]
    name = _attr_str(grp, "name") or ""
    dtype = _attr_str(grp, "datasetType") or ""
    legacy = name in _LEGACY_NAMES or (not name.startswith("gravis::Mesh") and r.has(rep + "/reference-mesh")
                                        and not r.has(rep + "/points"))
    if not legacy and name not in REPRESENTER_NAMES.values() and dtype not in ("POLYGON_MESH", "POLYGON_MESH_DATA"):
        if not r.has(rep + "/points"):
            raise r.err(rep, f"unknown representer (name '{name}', datasetType '{dtype}')")
    if legacy:
        pts = r.array(rep + "/reference-mesh/vertex-coordinates", 2)
        tri_rel = rep + "/reference-mesh/triangle-list"
        cells = r.array(tri_rel, 2, "iu")
        if pts.shape[1] != 3:
            raise r.err(rep + "/reference-mesh/vertex-coordinates", f"has shape {pts.shape}, expected (N, 3)")
        if cells.shape[1] != 3:
            raise r.err(tri_rel, f"has shape {cells.shape}, expected (M, 3)")
        points, tris = pts.astype(np.float64), cells
    else:
        pts = r.array(rep + "/points", 2)
        tri_rel = rep + "/cells"
        cells = r.array(tri_rel, 2, "iu")
        if pts.shape[0] != 3:
            raise r.err(rep + "/points", f"has shape {pts.shape}, expected (3, N)")
        if cells.shape[0] != 3:
            raise r.err(tri_rel, f"has shape {cells.shape}, expected (3, M)")
        points, tris = pts.T.astype(np.float64), cells.T
    n = points.shape[0]
    tris = tris.astype(np.int64)
    if tris.size and (tris.min() < 0 or tris.max() >= n):
        raise r.err(tri_rel, f"cell indices out of range [0, {n - 1}] (min {tris.min()}, max {tris.max()})")
    return points, np.ascontiguousarray(tris), pts.dtype


def _read_pca(r: _Reader, sub, n_points) -> PCAModel:
    base = f"{sub}/model"
    mean = r.array(base + "/mean", 1)
    basis = r.array(base + "/pcaBasis", 2)
    var = r.array(base + "/pcaVariance", 1)
    noise = r.array(base + "/noiseVariance", 1) if r.has(base + "/noiseVariance") else np.zeros(1)
    n3 = 3 * n_points
    if mean.size != n3:
        raise r.err(base + "/mean", f"has {mean.size} values, expected 3 × {n_points} points = {n3}")
    if basis.shape[0] != n3:
        raise r.err(base + "/pcaBasis", f"has {basis.shape[0]} rows, expected 3 × {n_points} points = {n3}")
    if basis.shape[1] != var.size:
        raise r.err(base + "/pcaVariance", f"has {var.size} values, pcaBasis has {basis.shape[1]} columns")
    if (var < 0).any():
        raise r.err(base + "/pcaVariance", "contains negative variances")
    major = r.int_scalar(f"{sub}/version/majorVersion")
    minor = r.int_scalar(f"{sub}/version/minorVersion")
    if major is None or minor is None:
        major, minor = 0, 8
    if major == 1 or (major, minor) == (0, 9):
        pass
    elif (major, minor) == (0, 8):
        norms = np.linalg.norm(basis, axis=0)
        norms[norms == 0] = 1.0
        basis = basis / norms.astype(basis.dtype)
    else:
        raise r.err(f"{sub}/version", f"unsupported model version {major}.{minor}")
    if basis.dtype not in (np.float32, np.float64):
        basis = basis.astype(np.float64)
    return PCAModel(mean, basis, var, float(noise.reshape(-1)[0])), f"{major}.{minor}"


def _read_landmarks(r: _Reader, points):
    json_rel, text_rel = "metadata/landmarks/json", "metadata/landmarks/text"
    try:
        if r.has(json_rel):
            raw = parse_landmark_json(r.string(json_rel), f"{r.path}: {r.full(json_rel)}")
        elif r.has(text_rel):
            raw = parse_tlms(r.string(text_rel), 3, f"{r.path}: {r.full(text_rel)}")
        else:
            return {}, ()
    except LandmarkFileError as e:
        raise ModelFileError(r.path, "", str(e).split(": ", 1)[-1]) from None
    if not raw:
        return {}, ()
    diag = float(np.linalg.norm(points.max(0) - points.min(0))) or 1.0
    tol = LANDMARK_TOLERANCE * diag
    idx, ok, dist = match_to_vertices(points, np.array([lm.point for lm in raw]), tol)
    out, warnings = {}, []
    for lm, i, good, d in zip(raw, idx, ok, dist):
        if good:
            out[lm.name] = Landmark(lm.name, tuple(lm.point), int(i))
        else:
            warnings.append(f"landmark '{lm.name}' is {d:.3g} from the nearest vertex (tolerance {tol:.3g}); ignored")
    return out, tuple(warnings)


def read_model(uri) -> MorphableModel:
    """Read a Morphable Model; raises :class:`ModelFileError` naming file and dataset."""
    path, root = split_uri(uri)
    if not os.path.exists(path):
        raise ModelFileError(path, "", "file not found")
    if os.path.isdir(path):
        raise ModelFileError(path, "", "is a folder, expected an HDF5 file")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        msg = "not an HDF5 file" if "signature" in str(e) else f"cannot open as HDF5 ({e})"
        raise ModelFileError(path, "", msg) from None
    with f:
        r = _Reader(path, f, root)
        if root != "/" and root.strip("/") not in f:
            raise ModelFileError(path, root, "model root not found")
        for sub in ("shape", "color"):
            if not r.has(sub):
                raise r.err(sub, "missing sub-model group (is this a Morphable Model file?)")
        try:
            points, tris, _ = _read_representer(r, "shape")
            shape, v_shape = _read_pca(r, "shape", len(points))
            versions = {"shape": v_shape}
            cpoints, ctris, _ = _read_representer(r, "color")
            _check_same_mesh(r, "color", points, tris, cpoints, ctris)
            color, versions["color"] = _read_pca(r, "color", len(points))
            expression = None
            if r.has("expression"):
                epoints, etris, _ = _read_representer(r, "expression")
                _check_same_mesh(r, "expression", points, tris, epoints, etris)
                expression, versions["expression"] = _read_pca(r, "expression", len(points))
                expression = _read_expression_kind(r, expression)
            landmarks, warnings = _read_landmarks(r, points)
            metadata = {key: r.string(f"metadata/source/{key}") for key in SOURCE_RECORDS
                        if r.has(f"metadata/source/{key}")}
            uv = _read_uv(r, len(tris))
            parts = _read_parts(r, shape.rank, expression.rank if expression is not None else 0)
        except (OSError, KeyError, RuntimeError) as e:
            # h5py raises these for corrupted or truncated files
            raise ModelFileError(path, "", f"corrupted or truncated file ({e})") from None
    return MorphableModel(points, tris, shape, color, expression, landmarks,
                          source=os.path.abspath(path), warnings=warnings, versions=versions,
                          metadata=metadata, uv=uv, parts=parts)


def _read_parts(r: _Reader, n_shape, n_expression):
    if not r.has("metadata/parts"):
        return ()
    out = []
    for name in sorted(r.f[r.full("metadata/parts")]):
        base = f"metadata/parts/{name}"
        pts = r.array(base + "/points", 2)
        cells = r.array(base + "/cells", 2, "iu").astype(np.int64)
        shape = r.array(base + "/shape", 2)
        expression = r.array(base + "/expression", 2)
        n = pts.shape[1] if pts.shape[0] == 3 else -1
        if n < 0:
            raise r.err(base + "/points", f"has shape {pts.shape}, expected (3, n)")
        if cells.shape[0] != 3 or (cells.size and (cells.min() < 0 or cells.max() >= n)):
            raise r.err(base + "/cells", f"expected (3, m) indices in 0…{n - 1}")
        if shape.shape != (3 * n, n_shape):
            raise r.err(base + "/shape", f"has shape {shape.shape}, expected ({3 * n}, {n_shape})")
        if expression.shape != (3 * n, n_expression):
            raise r.err(base + "/expression", f"has shape {expression.shape}, expected ({3 * n}, {n_expression})")
        out.append(ModelPart(name, pts.T, cells.T, shape, expression))
    return tuple(out)


SOURCE_RECORDS = ("licence", "provenance")


def _read_expression_kind(r: _Reader, expression: PCAModel) -> PCAModel:
    kind = r.string("metadata/expression/kind") if r.has("metadata/expression/kind") else "pca"
    names = ()
    if r.has("metadata/expression/names"):
        try:
            names = json.loads(r.string("metadata/expression/names"))
            if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
                raise ValueError
        except ValueError:
            raise r.err("metadata/expression/names", "is not a JSON list of names") from None
        if len(names) != expression.rank:
            raise r.err("metadata/expression/names", f"has {len(names)} names for {expression.rank} components")
    if kind not in ("pca", "blendshapes"):
        raise r.err("metadata/expression/kind", f"unknown kind '{kind}' (expected pca or blendshapes)")
    return PCAModel(expression.mean, expression.basis, expression.variance, expression.noise_variance,
                    kind, tuple(names))


def _read_uv(r: _Reader, n_triangles):
    if not r.has("metadata/uv/coordinates"):
        return None
    uvs = r.array("metadata/uv/coordinates", 2)
    corners = r.array("metadata/uv/triangles", 2, "iu").astype(np.int64)
    if uvs.shape[1] != 2:
        raise r.err("metadata/uv/coordinates", f"has shape {uvs.shape}, expected (T, 2)")
    if corners.shape != (n_triangles, 3):
        raise r.err("metadata/uv/triangles", f"has shape {corners.shape}, expected ({n_triangles}, 3)")
    if corners.size and (corners.min() < 0 or corners.max() >= len(uvs)):
        raise r.err("metadata/uv/triangles", f"indices out of range [0, {len(uvs) - 1}]")
    return uvs.astype(np.float64), corners


def _check_same_mesh(r, sub, points, tris, other_points, other_tris):
    if other_points.shape != points.shape:
        raise r.err(f"{sub}/representer", f"has {len(other_points)} points, the shape model has {len(points)}: "
                                          "the sub-models are defined on different meshes")
    scale = max(1.0, float(np.abs(points).max()))
    if not np.allclose(other_points, points, rtol=0, atol=1e-5 * scale):
        raise r.err(f"{sub}/representer/points", "differ from the shape model's points: "
                                                 "the sub-models are defined on different meshes")
    if other_tris.shape != tris.shape or not np.array_equal(other_tris, tris):
        raise r.err(f"{sub}/representer", "triangles differ from the shape model's triangles")


def _write_string(g, name, s):
    g.create_dataset(name, data=np.bytes_(s.encode("utf-8")))


def _write_sub(f, sub, model: PCAModel, points32, cells32, build_time):
    g = f.create_group(sub)
    v = g.create_group("version")
    v.create_dataset("majorVersion", data=np.int32(0))
    v.create_dataset("minorVersion", data=np.int32(9))
    m = g.create_group("model")
    m.create_dataset("mean", data=np.asarray(model.mean, np.float32))
    m.create_dataset("noiseVariance", data=np.array([model.noise_variance], np.float32))
    m.create_dataset("pcaBasis", data=np.asarray(model.basis, np.float32))
    m.create_dataset("pcaVariance", data=np.asarray(model.variance, np.float32))
    info = g.create_group("modelinfo")
    _write_string(info, "build-time", build_time)
    info.create_dataset("scores", data=np.zeros((1, 1), np.float32))
    rep = g.create_group("representer")
    rep.attrs["name"] = np.bytes_(REPRESENTER_NAMES[sub])
    rep.attrs["datasetType"] = np.bytes_("POLYGON_MESH")
    rep.create_dataset("points", data=points32)
    rep.create_dataset("cells", data=cells32)
    if sub == "color":
        rep.create_dataset("colorspace", data=np.array(b"RGB\x00", dtype="S4"))


def write_model(model: MorphableModel, path) -> None:
    """Write ``model`` to ``path`` atomically in the scalismo-faces writer layout; refused
    (nothing written, an earlier ``path`` left as it was) if the mesh or a mean, basis or variance
    holds NaN or Inf as the float32 the file stores, or if the file written does not read back
    (:func:`read_model`: every check a reader makes) — the check runs on the temporary file,
    before it replaces ``path``."""
    for name, a in [("shape/representer/points", model.points)] + [
            (f"{sub}/model/{dataset}", getattr(getattr(model, sub), part))
            for sub in ("shape", "color", "expression") if getattr(model, sub) is not None
            for part, dataset in (("mean", "mean"), ("basis", "pcaBasis"), ("variance", "pcaVariance"))] + [
            (f"metadata/parts/{p.name}/{k}", getattr(p, k))
            for p in model.parts for k in ("points", "shape", "expression")] + (
            [("metadata/uv/coordinates", model.uv[0])] if model.uv is not None else []):
        with np.errstate(over="ignore", invalid="ignore"):
            stored = np.asarray(a, np.float32)
        if not np.isfinite(stored).all():
            raise ModelFileError(path, name, "NaN or Inf in the model to be written, as float32 (not written)")
    points32 = np.ascontiguousarray(model.points.T, np.float32)
    cells = model.triangles
    if cells.size and cells.max() > np.iinfo(np.int32).max:
        raise ModelFileError(path, "shape/representer/cells", "too many vertices for int32 cells")
    cells32 = np.ascontiguousarray(cells.T, np.int32)
    build_time = datetime.datetime.now(datetime.timezone.utc).strftime("%a %b %d %H:%M:%S UTC %Y")
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            v = f.create_group("version")
            v.create_dataset("majorVersion", data=np.int32(0))
            v.create_dataset("minorVersion", data=np.int32(9))
            cat = f.create_group("catalog")
            entries = [("MorphableModel", "CUSTOM_MODEL", "/"),
                       ("MorphableModel.shape", "POLYGON_MESH_MODEL", "/shape"),
                       ("MorphableModel.color", "POLYGON_MESH_DATA_MODEL", "/color")]
            if model.expression is not None:
                entries.append(("MorphableModel.expression", "POLYGON_MESH_DATA_MODEL", "/expression"))
            for name, mtype, mpath in entries:
                g = cat.create_group(name)
                _write_string(g, "modelType", mtype)
                _write_string(g, "modelPath", mpath)
            _write_sub(f, "shape", model.shape, points32, cells32, build_time)
            _write_sub(f, "color", model.color, points32, cells32, build_time)
            if model.expression is not None:
                _write_sub(f, "expression", model.expression, points32, cells32, build_time)
            meta = f.create_group("metadata")
            lm = meta.create_group("landmarks")
            text = format_landmark_json((l.name, l.point) for l in model.landmarks.values())
            _write_string(lm, "json", text)
            e = model.expression
            if e is not None and (e.kind != "pca" or e.names):
                g = meta.create_group("expression")
                _write_string(g, "kind", e.kind)
                _write_string(g, "names", json.dumps(list(e.names)))
            records = {k: v for k, v in model.metadata.items() if k in SOURCE_RECORDS}
            if records:
                g = meta.create_group("source")
                for key, value in records.items():
                    _write_string(g, key, value)
            if model.parts:
                g = meta.create_group("parts")
                for part in model.parts:
                    pg = g.create_group(part.name)
                    pg.create_dataset("points", data=np.ascontiguousarray(part.points.T, np.float32))
                    pg.create_dataset("cells", data=np.ascontiguousarray(part.triangles.T, np.int32))
                    pg.create_dataset("shape", data=np.asarray(part.shape, np.float32))
                    pg.create_dataset("expression", data=np.asarray(part.expression, np.float32))
            if model.uv is not None:
                g = meta.create_group("uv")
                g.create_dataset("coordinates", data=np.asarray(model.uv[0], np.float32))
                g.create_dataset("triangles", data=np.asarray(model.uv[1], np.int32))
        try:
            read_model(tmp)
        except ModelFileError as e:      # named as the file it was to become; that file is untouched
            raise ModelFileError(path, e.dataset, f"{e.message} (in the model to be written: not written)") from None


def model_info(model: MorphableModel) -> dict:
    """Summary used by ``cli.py info``."""
    return {
        "file": model.source,
        "vertices": model.n_vertices,
        "triangles": model.n_triangles,
        "components": model.ranks(),
        "noise_variance": {"shape": model.shape.noise_variance, "color": model.color.noise_variance,
                           **({"expression": model.expression.noise_variance} if model.expression else {})},
        "landmarks": sorted(model.landmarks),
        "expression_kind": model.expression.kind if model.expression else None,
        **({"parts": {p.name: len(p.points) for p in model.parts}} if model.parts else {}),
        **({"expression_names": list(model.expression.names)} if model.expression and model.expression.names else {}),
        **({"provenance": json.loads(model.metadata["provenance"])} if "provenance" in model.metadata else {}),
        "version": dict(model.versions),
        "warnings": list(model.warnings),
    }
