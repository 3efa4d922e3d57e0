"""Building the linear transfer model (:class:`core.model.transfer_model.LinearTransferModel`,
t(α, β) = T₀ + Σ α_k T_k + Σ β_j E_j per vertex and SH coefficient): M sampled faces α ~ N(0, I)
of the first K shape components and β of the first J expression components (blendshape weights:
uniform in [0, 1]; J = 0: identity only) each baked by a ray caster — cached, in this process, in
forked processes or on a Dask cluster, all from one :class:`BuildPlan` — then one least-squares
solve over the shared design matrix [1, α, β] (optional ridge) and the held-out faces' errors.
Its file: :mod:`core.files.transfer_model_io`.
"""
from __future__ import annotations

import contextlib
import math
import os
import warnings
from dataclasses import dataclass

import numpy as np

from . import transfer
from ..files.atomic import atomic_path, remove_orphans
from ..files.model_io import read_model
from ..files.output_set import OutputFile
from ..files.transfer_model_io import write_transfer_model
from ..model.transfer_model import LinearTransferModel, TransferModelError, expression_fingerprint, model_fingerprint
from ..model.mesh import vertex_normals
from ..steps import drive, run_steps, with_text
from ..worker import cluster
from ..worker.cluster import local_copy
from .rays import embree_transfer

EXPRESSION_SEED_OFFSET = 1_000_003     # the expression draws' own stream (the shape draws stay as in version 1)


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


@dataclass(frozen=True)
class BuildPlan:
    """What a build bakes and how it fits them, made once for every way a build runs (here, in
    forked processes, on a Dask cluster): the checked settings, the sampled faces' coefficients
    (``alphas`` (M', K) ~ N(0, I); ``betas`` (M', J): N(0, I), blendshape weights uniform in
    [0, 1]), the model's fingerprints and the bake cache's file names. The first ``n_shapes``
    faces are fitted, the rest (``n_held_out``) measure the fit."""
    model: object
    n_components: int
    n_shapes: int
    n_held_out: int
    n_expression: int
    bands: int
    samples: int
    backend: str
    seed: int
    ridge: float
    model_file: str
    alphas: np.ndarray
    betas: np.ndarray
    fingerprint: str
    expression_fingerprint: str

    @classmethod
    def of(cls, model, n_components: int, n_shapes: int, *, bands: int = transfer.DEFAULT_BANDS,
           samples: int = transfer.DEFAULT_SAMPLES, backend: str = "", seed: int = 0, ridge: float = 0.0,
           n_held_out: int | None = None, n_expression: int = 0, model_file: str = "") -> "BuildPlan":
        """The plan of a build; one-line errors for settings the model cannot take."""
        _validate(model, n_components, n_shapes, bands, samples, n_expression)
        n_held = max(2, n_shapes // 10) if n_held_out is None else n_held_out
        total = n_shapes + n_held
        return cls(model, n_components, n_shapes, n_held, n_expression, bands, samples, backend, seed, ridge,
                   model_file, sample_alphas(n_components, total, seed),
                   sample_betas(n_expression, total, seed, _blendshapes(model)),
                   model_fingerprint(model, n_components), expression_fingerprint(model, n_expression))

    @property
    def total(self) -> int:
        """Faces baked: fitted and held out."""
        return self.n_shapes + self.n_held_out

    @property
    def cache_key(self) -> str:
        K, J = self.n_components, self.n_expression
        return (f"{self.fingerprint[:16]}-K{K}" + (f"-J{J}-{self.expression_fingerprint[:8]}" if J else "")
                + f"-b{self.bands}-s{self.samples}-{self.backend or 'custom'}-seed{self.seed}")

    def cache_path(self, cache_dir, i: int) -> str:
        """The cached bake of face ``i`` in ``cache_dir`` (one .npy each, written atomically)."""
        return os.path.join(cache_dir, f"{self.cache_key}-{i:05d}.npy")

    def open_cache(self, cache_dir) -> None:
        """Make ``cache_dir`` and drop half-written bakes of killed builds."""
        os.makedirs(cache_dir, exist_ok=True)
        remove_orphans(cache_dir)

    def store(self, cache_dir, i: int, t) -> np.ndarray:
        """A fresh bake of face ``i``, checked (:func:`check_bake`) and cached if ``cache_dir``."""
        t = check_bake(t, i)
        if cache_dir:
            with atomic_path(self.cache_path(cache_dir, i)) as tmp:
                with open(tmp, "wb") as f:
                    np.save(f, t)
        return t

    def baker(self, bake, cache_dir):
        """i → face ``i``'s transfer: cached, or baked by ``bake(points, triangles, normals)``."""
        model = self.model
        if cache_dir:
            self.open_cache(cache_dir)

        def one(i):
            cached = read_cached_bake(self.cache_path(cache_dir, i), model.n_vertices) if cache_dir else None
            if cached is not None:
                return cached
            pts = model.shape_points(self.alphas[i], self.betas[i] if self.betas.shape[1] else None)
            return self.store(cache_dir, i, bake(pts, model.triangles, vertex_normals(pts, model.triangles)))
        return one

    def fit(self, transfers) -> LinearTransferModel:
        """The model fitted to the first ``n_shapes`` transfers, with the held-out ones' errors."""
        n, K = self.n_shapes, self.n_components
        T0, TE = fit_linear(np.hstack([self.alphas, self.betas])[:n], np.stack(transfers[:n]), self.ridge)
        T, E = TE[:K].astype(np.float32), TE[K:].astype(np.float32)
        meta = (self.bands, self.fingerprint, 0, self.samples, self.backend, n, self.seed, self.ridge, self.model_file)
        efp = self.expression_fingerprint
        tm = LinearTransferModel(T0.astype(np.float32), T, *meta, E=E, expression_fingerprint=efp)
        held = (held_out_errors(tm, self.alphas[n:], transfers[n:], betas=self.betas[n:]) if len(transfers) > n else {})
        return LinearTransferModel(tm.T0, tm.T, *meta, held, E=E, expression_fingerprint=efp)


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
    plan = BuildPlan.of(model, n_components, n_shapes, bands=bands, samples=samples, backend=backend, seed=seed,
                        ridge=ridge, n_held_out=n_held_out, n_expression=n_expression, model_file=model_file)

    def check():
        if cancel is not None and cancel():
            raise TransferModelError("transfer model build cancelled (finished bakes are cached)")
    steps = forked_bake_steps(plan, bake, cache_dir, jobs) if jobs > 1 else bake_steps(plan, bake, cache_dir)
    return drive(steps, lambda step: progress(*step[:2]) if progress else None, check)


def bake_steps(plan: BuildPlan, bake, cache_dir=None):
    """The build of ``plan`` in this process: bakes one face per step, yielding (done, total);
    returns the fitted model. Closing it stops cleanly; finished bakes stay cached."""
    one = plan.baker(bake, cache_dir)
    transfers = []
    for i in range(plan.total):
        transfers.append(one(i))
        yield i + 1, plan.total
    return plan.fit(transfers)


def forked_bake_steps(plan: BuildPlan, bake, cache_dir, jobs: int):
    """:func:`bake_steps` with the bakes in ``jobs`` forked processes (the children inherit the
    model and the ray caster)."""
    # imported only here: in Debian's Blender 3.4 merely importing concurrent.futures' process
    # pool makes Blender crash at exit (addon_utils.disable_all)
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    transfers = []
    # each forked child is handed the baker by the pool's initializer (fork: inherited, never pickled)
    with ProcessPoolExecutor(jobs, mp_context=mp.get_context("fork"), initializer=_take_baker,
                             initargs=(plan.baker(bake, cache_dir),)) as pool:
        try:
            for t in pool.map(_run_job, range(plan.total)):
                transfers.append(t)
                yield len(transfers), plan.total
        except GeneratorExit:
            pool.shutdown(cancel_futures=True)
            raise
    return plan.fit(transfers)


def build_steps(model, n_components, n_shapes, bake, bands=transfer.DEFAULT_BANDS, samples=transfer.DEFAULT_SAMPLES,
                backend="", seed=0, ridge=0.0, n_held_out=None, cache_dir=None, model_file="", n_expression=0):
    """Generator form of :func:`build` (in this process): yields (done, total) per baked face;
    returns the fitted model."""
    return bake_steps(BuildPlan.of(model, n_components, n_shapes, bands=bands, samples=samples, backend=backend,
                                   seed=seed, ridge=ridge, n_held_out=n_held_out, n_expression=n_expression,
                                   model_file=model_file), bake, cache_dir)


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


_CHILD_BAKER = []       # in a forked bake child: the baker its pool's initializer handed it


def _take_baker(baker):
    _CHILD_BAKER[:] = [baker]


def _run_job(i):
    return _CHILD_BAKER[0](i)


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
    plan = BuildPlan.of(model, n_components, n_shapes, bands=bands, samples=samples, backend=backend, seed=seed,
                        ridge=ridge, n_expression=n_expression, model_file=model_file)
    plan.open_cache(cache_dir)
    transfers = {i: read_cached_bake(plan.cache_path(cache_dir, i), model.n_vertices) for i in range(plan.total)}
    todo = [i for i, t in transfers.items() if t is None]
    if todo:
        shared = cluster.SharedFile(client, model_path)
        futures = {i: cluster.submit(client, remote_bake, shared.ref(), plan.alphas[i].tolist(),
                                     plan.betas[i].tolist(), samples, bands) for i in todo}

        def store(i, t):
            transfers[i] = plan.store(cache_dir, i, t)
        base = plan.total - len(todo)
        cluster.run_all(client, futures, store,
                        (lambda d, n, w: progress(base + d, plan.total, w)) if progress else None)
    return plan.fit([transfers[i] for i in range(plan.total)]), len(todo)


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
