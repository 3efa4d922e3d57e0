"""Linear transfer model: per-vertex affine map from shape (and expression) coefficients to
PRT transfer.

    t(α, β) = T₀ + Σ_{k<K} α_k T_k + Σ_{j<J} β_j E_j      (per vertex, per SH coefficient)

fitted by least squares (optional ridge) over M sampled faces α ~ N(0, I) of the first K
shape components and β ~ N(0, I) of the first J expression components (blendshape weights:
uniform in [0, 1]; J = 0: identity only, as before), each baked by a ray caster. One shared design matrix [1, α, β] serves every
vertex, so the fit is a single (K+J+1)-column solve.

HDF5 schema (written atomically; see README):

    /transfer/T0                 float32 (N, n)      n = bands²
    /transfer/T                  float32 (K, N, n)
    /transfer/E                  float32 (J, N, n)   (absent in version-1 files: J = 0)
    /transfer/version            int32 scalar (2; version-1 files still read)
    /metadata  attributes: modelFingerprint (mesh, shape mean, K modes), expressionFingerprint
               (expression mean and J modes; "" for J = 0), modelFile, components (K), expressionComponents (J),
               bands, bounces, raySamples, backend, shapeSamples (M), seed, ridge, vertices (N)
    /metadata/heldOut attributes: samples, transferRelRMS, shadingRelRMS
"""
from __future__ import annotations

import contextlib
import hashlib
import math
import os
import warnings
from dataclasses import dataclass, field

import h5py
import numpy as np

from . import transfer
from ..errors import MomoError
from ..files.atomic import atomic_path, remove_orphans
from ..files.model_io import read_model
from ..files.output_set import OutputFile
from ..model.mesh import vertex_normals
from ..steps import drive, run_steps, with_text
from ..worker import cluster
from ..worker.cluster import local_copy
from .rays import embree_transfer

SCHEMA_VERSION = 2
EXPRESSION_SEED_OFFSET = 1_000_003     # the expression draws' own stream (the shape draws stay as in version 1)


class TransferModelError(MomoError):
    pass


def model_fingerprint(model, n_components: int) -> str:
    """SHA-256 over the mesh, the shape mean and the first K shape modes (float32 bytes).

    Truncating a model to more components keeps the fingerprint; another model, mesh or
    component set changes it.
    """
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(model.triangles, np.int32).tobytes())
    h.update(np.ascontiguousarray(model.shape.mean, np.float32).tobytes())
    h.update(np.ascontiguousarray(np.asarray(model.shape.basis)[:, :n_components], np.float32).tobytes())
    h.update(np.ascontiguousarray(model.shape.variance[:n_components], np.float32).tobytes())
    return h.hexdigest()


def expression_fingerprint(model, n_expression: int) -> str:
    """SHA-256 over the expression mean and the first J expression modes ("" for J = 0)."""
    if not n_expression:
        return ""
    e = model.expression
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(e.mean, np.float32).tobytes())
    h.update(np.ascontiguousarray(np.asarray(e.basis)[:, :n_expression], np.float32).tobytes())
    h.update(np.ascontiguousarray(e.variance[:n_expression], np.float32).tobytes())
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class LinearTransferModel:
    T0: np.ndarray                     # (N, n)
    T: np.ndarray                      # (K, N, n)
    bands: int
    fingerprint: str = ""
    bounces: int = 0
    ray_samples: int = transfer.DEFAULT_SAMPLES
    backend: str = ""
    shape_samples: int = 0
    seed: int = 0
    ridge: float = 0.0
    model_file: str = ""
    held_out: dict = field(default_factory=dict)
    source: str = ""                   # the transfer-model file it was read from
    E: np.ndarray | None = None        # (J, N, n) expression slopes; None: J = 0
    expression_fingerprint: str = ""

    def __post_init__(self):
        if self.E is None:
            object.__setattr__(self, "E", np.zeros((0,) + tuple(self.T0.shape), np.float32))

    @property
    def n_expression_components(self) -> int:
        return int(self.E.shape[0])

    @property
    def n_components(self) -> int:
        return int(self.T.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.T0.shape[0])

    @property
    def n_coefficients(self) -> int:
        return int(self.T0.shape[1])

    def predict(self, shape_coefficients, expression_coefficients=()) -> np.ndarray:
        """Transfer (N, n) for standardised shape (and expression) coefficients (only the first
        K and J are used)."""
        out = np.asarray(self.T0, np.float64)
        for slopes, coefficients in ((self.T, shape_coefficients), (self.E, expression_coefficients)):
            a = np.zeros(slopes.shape[0])
            c = np.asarray(coefficients, np.float64).reshape(-1)[:a.size]
            a[:c.size] = c
            nz = np.flatnonzero(a)
            if nz.size:
                k = int(nz[-1]) + 1
                flat = slopes[:k].reshape(k, -1)
                out = out + (a[:k].astype(flat.dtype) @ flat).reshape(self.T0.shape)
        return out

    def check_model(self, model) -> None:
        """Raise if this transfer model was not built for ``model`` (mesh and shape modes)."""
        if model.n_vertices != self.n_vertices:
            raise TransferModelError(f"transfer model ({self.source or 'in memory'}) has {self.n_vertices} "
                                     f"vertices, the model has {model.n_vertices}")
        if model.shape.rank < self.n_components:
            raise TransferModelError(f"transfer model uses {self.n_components} shape components, the model has "
                                     f"{model.shape.rank}")
        J = self.n_expression_components
        # a model without expressions (the neutral face) uses the transfer at β = 0; one truncated
        # below J only uses its first coefficients: the expression modes are checked when all are there
        if J and model.expression is not None and model.expression.rank >= J and self.expression_fingerprint \
                and self.expression_fingerprint != expression_fingerprint(model, J):
            raise TransferModelError(f"transfer model ({self.source or 'in memory'}) was built for other "
                                     "expression modes: expression fingerprint mismatch")
        if self.fingerprint and self.fingerprint != model_fingerprint(model, self.n_components):
            raise TransferModelError(f"transfer model ({self.source or 'in memory'}) was built for another "
                                     "model: fingerprint mismatch (mesh or shape modes differ)")


def fit_linear(alphas: np.ndarray, transfers: np.ndarray, ridge: float = 0.0):
    """Least squares of transfers (M, N, n) on [1, α] (M, K) → (T₀ (N, n), T (K, N, n)).

    The ridge penalises the slopes only (not the offset)."""
    A = np.asarray(alphas, np.float64)
    M, K = A.shape
    Y = np.asarray(transfers, np.float64).reshape(M, -1)
    X = np.hstack([np.ones((M, 1)), A])
    if ridge > 0:
        reg = np.sqrt(ridge) * np.eye(K + 1)[1:]
        X = np.vstack([X, reg])
        Y = np.vstack([Y, np.zeros((K, Y.shape[1]))])
    W, *_ = np.linalg.lstsq(X, Y, rcond=None)
    shape = transfers.shape[1:]
    return W[0].reshape(shape), W[1:].reshape((K,) + shape)


def held_out_errors(tm: LinearTransferModel, alphas, transfers, normals_list=None, rng=None, n_lights=8,
                    betas=None):
    """Relative RMS of predicted vs baked transfer, and of shading under random SH lights."""
    rng = rng or np.random.default_rng(0)
    num_t = den_t = num_s = den_s = 0.0
    n = tm.n_coefficients
    betas = [()] * len(alphas) if betas is None else betas
    for a, b, t in zip(alphas, betas, transfers):
        pred = tm.predict(a, b)
        num_t += float(((pred - t) ** 2).sum())
        den_t += float((t ** 2).sum())
        for _ in range(n_lights):
            L = rng.standard_normal((n, 1))
            L[0] = abs(L[0]) + 1.0          # mostly positive light, like real environments
            num_s += float(((pred @ L - t @ L) ** 2).sum())
            den_s += float(((t @ L) ** 2).sum())
    return {"samples": len(alphas), "transferRelRMS": math.sqrt(num_t / den_t) if den_t else 0.0,
            "shadingRelRMS": math.sqrt(num_s / den_s) if den_s else 0.0}


def sample_alphas(n_components: int, count: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((count, n_components))


def sample_betas(n_expression: int, count: int, seed: int, blendshapes: bool = False) -> np.ndarray:
    """The expression coefficients of the sampled faces (their own random stream): N(0, 1), or
    for a blendshape model weights uniform in [0, 1] (the whole range a fit can reach, so the
    linear model is fitted where it is used)."""
    rng = np.random.default_rng(seed + EXPRESSION_SEED_OFFSET)
    if blendshapes:
        return rng.uniform(0.0, 1.0, (count, n_expression))
    return rng.standard_normal((count, n_expression))


def estimated_bytes(model, n_components: int, n_shapes: int | None, bands: int) -> int:
    """A generous bound on a build's bytes on disk: the model file (float32 T₀, T, E) and the
    bake cache beside it (one float32 transfer per sampled face, held-out ones included), every
    expression component counted."""
    J = model.expression.rank if model.has_expression else 0
    per_face = 4 * model.n_vertices * bands * bands
    M = n_shapes if n_shapes is not None else 2 * (n_components + J)
    return int(per_face * ((n_components + J + 1) + 1.2 * M + 4) + (1 << 20))


def default_expression_components(model) -> int:
    """J when none is given: 5 of a PCA expression model, every blendshape of a blendshape model
    (they are not ordered by importance), 0 without an expression model."""
    e = model.expression
    if e is None:
        return 0
    return e.rank if e.is_blendshapes else min(5, e.rank)


def _blendshapes(model) -> bool:
    return model.expression is not None and model.expression.is_blendshapes


def _cache_key(fp, efp, K, J, bands, samples, backend, seed):
    return (f"{fp[:16]}-K{K}" + (f"-J{J}-{efp[:8]}" if J else "")
            + f"-b{bands}-s{samples}-{backend or 'custom'}-seed{seed}")


def build(model, n_components: int, n_shapes: int, bake, bands: int = transfer.DEFAULT_BANDS,
          samples: int = transfer.DEFAULT_SAMPLES, backend: str = "", seed: int = 0, ridge: float = 0.0,
          n_held_out: int | None = None, cache_dir=None, progress=None, cancel=None, jobs: int = 1,
          model_file: str = "", n_expression: int = 0) -> LinearTransferModel:
    """Bake ``n_shapes`` + held-out shapes and fit the linear transfer model (of the first
    ``n_components`` shape and ``n_expression`` expression components).

    ``bake(points, triangles, normals) -> (N, bands²)`` is the ray caster. Per-shape bakes
    are cached in ``cache_dir`` (one .npy each, written atomically) so an interrupted build
    resumes. ``jobs`` > 1 bakes in that many forked processes.
    """
    n_held = max(2, n_shapes // 10) if n_held_out is None else n_held_out
    if jobs > 1:
        _validate(model, n_components, n_shapes, bands, samples, n_expression)
        total = n_shapes + n_held
        alphas = sample_alphas(n_components, total, seed)
        betas = sample_betas(n_expression, total, seed, _blendshapes(model))
        fp = model_fingerprint(model, n_components)
        efp = expression_fingerprint(model, n_expression)
        one = _shape_baker(model, alphas, betas, bake, cache_dir,
                           _cache_key(fp, efp, n_components, n_expression, bands, samples, backend, seed))
        # imported only here: in Debian's Blender 3.4 merely importing concurrent.futures' process
        # pool makes Blender crash at exit (addon_utils.disable_all)
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor
        global _JOB
        _JOB = one
        transfers = []
        with ProcessPoolExecutor(jobs, mp_context=mp.get_context("fork")) as pool:
            for done, t in enumerate(pool.map(_run_job, range(total))):
                transfers.append(t)
                if cancel is not None and cancel():
                    pool.shutdown(cancel_futures=True)
                    raise TransferModelError("transfer model build cancelled (finished bakes are cached)")
                if progress:
                    progress(done + 1, total)
        return _fit_and_report(transfers, alphas, betas, n_shapes, ridge, bands, fp, samples, backend, seed,
                               model_file, efp)
    steps = build_steps(model, n_components, n_shapes, bake, bands, samples, backend, seed, ridge, n_held_out,
                        cache_dir, model_file, n_expression)
    def check():
        if cancel is not None and cancel():
            raise TransferModelError("transfer model build cancelled (finished bakes are cached)")
    return drive(steps, lambda step: progress(*step[:2]) if progress else None, check)


def build_steps(model, n_components, n_shapes, bake, bands=transfer.DEFAULT_BANDS, samples=transfer.DEFAULT_SAMPLES,
                backend="", seed=0, ridge=0.0, n_held_out=None, cache_dir=None, model_file="", n_expression=0):
    """Generator form of :func:`build`: bakes one shape per step, yielding (done, total);
    its return value (``StopIteration.value``) is the fitted model. Closing it stops
    cleanly; finished bakes stay cached."""
    _validate(model, n_components, n_shapes, bands, samples, n_expression)
    n_held_out = max(2, n_shapes // 10) if n_held_out is None else n_held_out
    total = n_shapes + n_held_out
    alphas = sample_alphas(n_components, total, seed)
    betas = sample_betas(n_expression, total, seed, _blendshapes(model))
    fp = model_fingerprint(model, n_components)
    efp = expression_fingerprint(model, n_expression)
    one = _shape_baker(model, alphas, betas, bake, cache_dir,
                       _cache_key(fp, efp, n_components, n_expression, bands, samples, backend, seed))
    transfers = []
    for i in range(total):
        transfers.append(one(i))
        yield i + 1, total
    return _fit_and_report(transfers, alphas, betas, n_shapes, ridge, bands, fp, samples, backend, seed, model_file,
                           efp)


def _validate(model, n_components, n_shapes, bands, samples, n_expression=0):
    transfer.check_bands(bands)
    transfer.check_samples(samples)
    if not 0 < n_components <= model.shape.rank:
        raise TransferModelError(f"components must be in 1…{model.shape.rank}, got {n_components}")
    if n_expression:
        rank = 0 if model.expression is None else model.expression.rank
        if not 0 <= n_expression <= rank:
            raise TransferModelError(f"expression components must be in 0…{rank} (the model's), got {n_expression}")
    if n_shapes < n_components + n_expression + 1:
        raise TransferModelError(f"need at least K+J+1 = {n_components + n_expression + 1} shape samples for "
                                 f"K = {n_components}, J = {n_expression} components, got {n_shapes} "
                                 f"(default 2(K+J))")


def _shape_baker(model, alphas, betas, bake, cache_dir, key):
    if cache_dir:
        os.makedirs(cache_dir, exist_ok=True)
        remove_orphans(cache_dir)               # half-written bakes of killed builds

    def one(i):
        path = os.path.join(cache_dir, f"{key}-{i:05d}.npy") if cache_dir else None
        cached = read_cached_bake(path, model.n_vertices) if path else None
        if cached is not None:
            return cached
        pts = model.shape_points(alphas[i], betas[i] if betas.shape[1] else None)
        t = check_bake(bake(pts, model.triangles, vertex_normals(pts, model.triangles)), i)
        if path:
            with atomic_path(path) as tmp:
                with open(tmp, "wb") as f:
                    np.save(f, t)
        return t
    return one


# no vertex receives more than the whole sphere's light: |t| ≤ 4π bounds every SH coefficient of
# visibility × cosine (and of a few bounces of albedo < 1 on top); a larger value is a broken bake
TRANSFER_BOUND = 4 * math.pi


def check_bake(t, index) -> np.ndarray:
    """A fresh bake as float32, refused (one line naming the sampled face) if not finite."""
    t = np.asarray(t, np.float32)
    if not np.isfinite(t).all():
        raise TransferModelError(f"sampled face {index}: the bake gave NaN or Inf transfer values")
    return t


def read_cached_bake(path, n_vertices):
    """A cached bake (float32 (N, bands²)), or None when missing or not usable — unreadable, of
    another shape, NaN/Inf or beyond :data:`TRANSFER_BOUND`: such an entry is named in a note,
    removed and baked again, so a damaged cache can never yield a transfer model of NaN."""
    if not os.path.exists(path):
        return None
    try:
        t = np.load(path, allow_pickle=False)
        problem = None
        if t.ndim != 2 or t.shape[0] != n_vertices or t.dtype.kind != "f":
            problem = f"holds a {t.dtype} array of shape {t.shape}, expected ({n_vertices}, bands²) floats"
        elif not np.isfinite(t).all():
            problem = "holds NaN or Inf"
        elif np.abs(t).max() > TRANSFER_BOUND:
            problem = f"holds |values| up to {float(np.abs(t).max()):.3g} (at most 4π possible)"
    except (OSError, ValueError, EOFError) as e:
        problem = f"cannot be read ({e})"
    if problem is None:
        return np.asarray(t, np.float32)
    warnings.warn(f"{path}: bake cache entry {problem}: baked again")
    with contextlib.suppress(OSError):
        os.unlink(path)
    return None


def _fit_and_report(transfers, alphas, betas, n_shapes, ridge, bands, fp, samples, backend, seed, model_file, efp=""):
    K = alphas.shape[1]
    T0, TE = fit_linear(np.hstack([alphas, betas])[:n_shapes], np.stack(transfers[:n_shapes]), ridge)
    T, E = TE[:K].astype(np.float32), TE[K:].astype(np.float32)
    tm = LinearTransferModel(T0.astype(np.float32), T, bands, fp, 0, samples, backend, n_shapes, seed, ridge,
                             model_file, E=E, expression_fingerprint=efp)
    held = (held_out_errors(tm, alphas[n_shapes:], transfers[n_shapes:], betas=betas[n_shapes:])
            if len(transfers) > n_shapes else {})
    return LinearTransferModel(tm.T0, tm.T, bands, fp, 0, samples, backend, n_shapes, seed, ridge, model_file, held,
                               E=E, expression_fingerprint=efp)


_JOB = None


def _run_job(i):
    return _JOB(i)


# -- on a Dask cluster (core/worker/cluster.py) ---------------------------------------------------
_WORKER_MODELS: dict = {}


def _worker_model(ref):
    if ref[0] not in _WORKER_MODELS:
        _WORKER_MODELS.clear()
        _WORKER_MODELS[ref[0]] = read_model(local_copy(ref))
    return _WORKER_MODELS[ref[0]]


def remote_bake(model_ref, alpha, beta, samples, bands):
    """Worker side: the Embree occlusion transfer of one sampled face (float32 (N, bands²))."""
    model = _worker_model(model_ref)
    beta = np.asarray(beta, np.float64)
    pts = model.shape_points(np.asarray(alpha, np.float64), beta if beta.size else None)
    return np.asarray(embree_transfer(pts, model.triangles, vertex_normals(pts, model.triangles), samples, bands),
                      np.float32)


def build_on_cluster(client, model, model_path, n_components, n_shapes, bands=transfer.DEFAULT_BANDS,
                     samples=transfer.DEFAULT_SAMPLES, backend="bvh", seed=0, ridge=0.0, cache_dir=None, model_file="",
                     n_expression=0, progress=None):
    """:func:`build` with one Embree bake per Dask task (the same faces, cache files and fit as a
    local build with the Embree ray caster): returns (the model, number of tasks sent). Bakes whose
    cache file exists are not sent; each arriving bake is cached at once."""
    _validate(model, n_components, n_shapes, bands, samples, n_expression)
    n_held = max(2, n_shapes // 10)
    total = n_shapes + n_held
    alphas, betas = sample_alphas(n_components, total, seed), sample_betas(n_expression, total, seed, _blendshapes(model))
    fp, efp = model_fingerprint(model, n_components), expression_fingerprint(model, n_expression)
    key = _cache_key(fp, efp, n_components, n_expression, bands, samples, backend, seed)
    os.makedirs(cache_dir, exist_ok=True)
    remove_orphans(cache_dir)
    path = lambda i: os.path.join(cache_dir, f"{key}-{i:05d}.npy")     # noqa: E731  (as _shape_baker's)
    transfers = {i: read_cached_bake(path(i), model.n_vertices) for i in range(total)}
    todo = [i for i, t in transfers.items() if t is None]
    if todo:
        shared = cluster.SharedFile(client, model_path)
        futures = {i: cluster.submit(client, remote_bake, shared.ref(), alphas[i].tolist(),
                                     betas[i].tolist(), samples, bands) for i in todo}

        def store(i, t):
            transfers[i] = t = check_bake(t, i)
            with atomic_path(path(i)) as tmp:
                with open(tmp, "wb") as f:
                    np.save(f, t)
        base = total - len(todo)
        cluster.run_all(client, futures, store,
                        (lambda d, n, w: progress(base + d, total, w)) if progress else None)
    return _fit_and_report([transfers[i] for i in range(total)], alphas, betas, n_shapes, ridge, bands, fp, samples, backend, seed, model_file,
                           efp), len(todo)


def write_transfer_model(tm: LinearTransferModel, path) -> None:
    """Write ``tm`` atomically; refused (nothing written) if any array holds NaN or Inf."""
    for name, a in (("T0", tm.T0), ("T", tm.T), ("E", tm.E)):
        if not np.isfinite(a).all():
            raise TransferModelError(f"{path}: transfer/{name}: NaN or Inf in the model to be written (not written)")
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            g = f.create_group("transfer")
            g.create_dataset("version", data=np.int32(SCHEMA_VERSION))
            g.create_dataset("T0", data=np.asarray(tm.T0, np.float32))
            g.create_dataset("T", data=np.asarray(tm.T, np.float32))
            g.create_dataset("E", data=np.asarray(tm.E, np.float32))
            m = f.create_group("metadata")
            attrs = {"modelFingerprint": tm.fingerprint, "modelFile": tm.model_file, "components": tm.n_components,
                     "expressionComponents": tm.n_expression_components,
                     "expressionFingerprint": tm.expression_fingerprint,
                     "bands": tm.bands, "bounces": tm.bounces, "raySamples": tm.ray_samples, "backend": tm.backend,
                     "shapeSamples": tm.shape_samples, "seed": tm.seed, "ridge": tm.ridge, "vertices": tm.n_vertices}
            for k, v in attrs.items():
                m.attrs[k] = v
            h = m.create_group("heldOut")
            for k, v in tm.held_out.items():
                h.attrs[k] = v


def read_transfer_model(path) -> LinearTransferModel:
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise TransferModelError(f"{path}: transfer model file not found")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise TransferModelError(f"{path}: not an HDF5 file") from None
    with f:
        for key in ("transfer/T0", "transfer/T", "metadata"):
            if key not in f:
                raise TransferModelError(f"{path}: {key}: missing (is this a momo_prt transfer model?)")
        T0, T = f["transfer/T0"][()], f["transfer/T"][()]
        E = f["transfer/E"][()] if "transfer/E" in f else None      # version 1: no expression inputs
        a = dict(f["metadata"].attrs)
        held = dict(f["metadata/heldOut"].attrs) if "metadata/heldOut" in f else {}
    if T0.ndim != 2 or T.ndim != 3 or T.shape[1:] != T0.shape:
        raise TransferModelError(f"{path}: transfer/T: shape {T.shape} does not match T0 {T0.shape}")
    if E is not None and (E.ndim != 3 or E.shape[1:] != T0.shape):
        raise TransferModelError(f"{path}: transfer/E: shape {E.shape} does not match T0 {T0.shape}")
    if not (np.isfinite(T0).all() and np.isfinite(T).all() and (E is None or np.isfinite(E).all())):
        raise TransferModelError(f"{path}: transfer: contains NaN or Inf")
    bands = int(a.get("bands", round(math.sqrt(T0.shape[1]))))
    if bands * bands != T0.shape[1]:
        raise TransferModelError(f"{path}: metadata.bands = {bands} does not match {T0.shape[1]} coefficients")

    def s(v):
        return v.decode() if isinstance(v, bytes) else str(v)
    return LinearTransferModel(T0, T, bands, s(a.get("modelFingerprint", "")), int(a.get("bounces", 0)),
                               int(a.get("raySamples", 0)), s(a.get("backend", "")), int(a.get("shapeSamples", 0)),
                               int(a.get("seed", 0)), float(a.get("ridge", 0.0)), s(a.get("modelFile", "")),
                               {k: (float(v) if k != "samples" else int(v)) for k, v in held.items()},
                               os.path.abspath(path), E, s(a.get("expressionFingerprint", "")))


def build_file_steps(model, n_components, n_shapes, bake, path, bands=transfer.DEFAULT_BANDS,
                     samples=transfer.DEFAULT_SAMPLES, backend="", cache_dir=None, model_file="", n_expression=0):
    """The transfer-model build as a long job: yields ``(done, total, "baking shapes", None)``
    per baked shape, writes the model to ``path`` (atomically) and returns a summary
    {"path", "n_components", "shape_samples", "held_out"} (plain data, as a worker returns it)."""
    with OutputFile(path):
        tm = yield from with_text(build_steps(model, n_components, n_shapes, bake, bands, samples, backend, 0, 0.0,
                                              None, cache_dir, model_file, n_expression), "baking shapes")
        write_transfer_model(tm, path)
    return {"path": path, "n_components": tm.n_components, "n_expression": tm.n_expression_components,
            "shape_samples": tm.shape_samples,
            "held_out": {k: float(v) for k, v in tm.held_out.items()}}


def build_task(args, report):
    """Worker task: the build with Embree bakes (``core.prt.rays.embree_transfer``: no Blender
    needed). ``args`` = {"model": path, "n_components", "n_shapes", "bands", "samples",
    "backend", "cache_dir", "model_file", "path", "n_expression" (optional, 0)}."""
    bands, samples = int(args["bands"]), int(args["samples"])
    return run_steps(build_file_steps(read_model(args["model"]), int(args["n_components"]), int(args["n_shapes"]),
                                      lambda p, t, n: embree_transfer(p, t, n, samples, bands), args["path"], bands,
                                      samples, args["backend"], args.get("cache_dir"), args.get("model_file", ""),
                                      int(args.get("n_expression", 0))),
                     report)
