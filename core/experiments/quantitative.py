"""The tutorial's quantitative experiment: PRT vs local fits of synthetic targets where
self-shadowing matters, ground-truth errors, Wilcoxon signed-rank tests.

Protocol (the tutorial's ``sampleTarget`` and fitting code):

1. Target selection, per target: sample n faces from the standard model; for each, the
   mesh's coefficients in the standard and in the deluminated model (PPCA projection);
   render the PRT image (deluminated instance) and the local image (standard instance)
   under ambient white light from the init view; keep the face whose images differ most
   (Σ per-pixel RGB distance / PRT face pixels). Then among n random grey SH lights (9 iid
   N(0, 1) coefficients, equal in R, G, B) keep the one with the largest difference.
   The target image is the clamped PRT rendering; its landmarks are the model's.
2. Fits from the same init with the same settings: PRT (deluminated model + transfer
   model) and local (standard model); no pose initialisation, fixed distance, σ_pixel
   0.03, σ_landmark 1.0 px, 50 shape / 30 colour components.
3. Errors of each fit against its own ground truth (PRT: deluminated instance; local:
   standard instance), means and variances per method, and a two-sided Wilcoxon
   signed-rank test per metric.

Each target's result is cached as JSON in the output folder, so an interrupted experiment
resumes with the finished targets.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import time
from dataclasses import asdict, dataclass

import numpy as np

from ..files.atomic import atomic_write_text
from ..files.model_io import read_model
from ..files.params_io import from_json, to_json
from ..files.png import write_png
from ..fitting.problem.options import FitOptions
from ..fitting.running.run import FitRun, run_fit
from ..fitting.problem.setup import FitSetup
from ..files.transfer_model_io import read_transfer_model
from ..render.params import ImageSize, MoMoInstance, RenderParameter, SphericalHarmonicsLight
from ..render.renderer import MoMoRenderer, PRTRenderer
from ..uncertainty import posterior
from ..worker import cluster
from ..worker.cluster import local_copy
from ..fitting.problem.metrics import ground_truth_errors
from ..steps import drive

METRICS = ("IlluminationError", "avgShapeError", "avgTextureError", "avgImageError", "PositionError")
EXPRESSION_METRIC = "avgExpressionError"     # with expression components: the expression part's vertex error (mm)


def metric_names(results) -> tuple:
    """The tutorial's metrics, plus the expression error where the results have it."""
    extra = (EXPRESSION_METRIC,) if results and EXPRESSION_METRIC in results[0]["metrics_prt"] else ()
    return METRICS + extra


@dataclass(frozen=True)
class QuantitativeSettings:
    targets: int = 4
    candidates: int = 200
    iterations: int = 100
    seed: int = 0
    size: int = 128
    n_shape: int = 50
    n_color: int = 30
    pixel_sdev: float = 0.03
    lm_sdev: float = 1.0
    landmark_iterations: int = 0
    n_expression: int = 0       # > 0: targets with expressions, fitted with that many components
    samples: int = 0            # > 0: posterior samples per fit, and their calibration (raw and tempered)
    sample_every: int = 10
    sample_burn_in: int = 500
    mode_finder: bool = False   # the fits' mode finder before (and polish after) the chain


def default_init(size=128) -> RenderParameter:
    return RenderParameter.default_square().with_image_size(ImageSize(size, size))


def _clamp(img):
    out = np.array(img, np.float64)
    out[..., :3] = np.clip(out[..., :3], 0.0, 1.0)
    return out


def image_difference(a, b) -> float:
    """Σ over pixels of the RGB distance, per face pixel of ``a`` (the tutorial's criterion)."""
    n = int((a[..., 3] == 1.0).sum())
    if n == 0:
        return 0.0
    return float(np.linalg.norm(a[..., :3] - b[..., :3], axis=-1).sum() / n)


class Setup:
    """The two renderers of the experiment and the truncated models."""

    def __init__(self, model, deluminated, transfer_model, settings: QuantitativeSettings):
        s = settings

        def work(m):
            n_shape, n_color = min(s.n_shape, m.shape.rank), min(s.n_color, m.color.rank)
            if s.n_expression and m.has_expression:
                return m.truncate(n_shape, n_color, min(s.n_expression, m.expression.rank))
            return m.neutral().truncate(n_shape, n_color)
        self.momo, self.delum = work(model), work(deluminated)
        self.local = MoMoRenderer(self.momo)
        self.prt = PRTRenderer(self.delum, transfer_model)
        self.transfer_model = transfer_model
        self.settings = s

    def difference(self, params, inst_momo, inst_delum):
        g = _clamp(self.prt.render(params.with_momo(inst_delum)))
        l_ = _clamp(self.local.render(params.with_momo(inst_momo)))
        return image_difference(g, l_)


def _instances(setup, rng):
    c = setup.momo.sample(rng)
    expression = c.expression if setup.momo.has_expression else None
    mesh = setup.momo.instance(c.shape, c.color, expression)
    cm = setup.momo.coefficients(mesh.points, mesh.colors)
    cd = setup.delum.coefficients(mesh.points, mesh.colors)
    return (MoMoInstance(tuple(cm.shape), tuple(cm.color), tuple(cm.expression)),
            MoMoInstance(tuple(cd.shape), tuple(cd.color), tuple(cd.expression)))


def select_target(setup: Setup, rng, n: int):
    """(face difference, light difference, params, standard instance, deluminated instance)."""
    init = default_init(setup.settings.size)
    ambient = init.with_environment_map(SphericalHarmonicsLight.ambient_white())
    faces = []
    for _ in range(n):
        im, idl = _instances(setup, rng)
        faces.append((setup.difference(ambient, im, idl), im, idl))
    d_face, im, idl = max(faces, key=lambda f: f[0])
    lights = []
    for _ in range(n):
        v = rng.standard_normal(9)
        p = init.with_environment_map(SphericalHarmonicsLight(np.repeat(v[:, None], 3, axis=1)))
        lights.append((setup.difference(p, im, idl), p))
    d_light, p = max(lights, key=lambda x: x[0])
    return d_face, d_light, p, im, idl


def fit_options(settings, seed):
    """The tutorial's fits: its chain (no pose initialisation, distance and focal length fixed)
    with every pixel independent evidence (``image_evidence`` off): on these targets the residual
    beyond σ is mostly the transfer model's approximation and the local model's missing shadows,
    and the image's evidence for the shape is still largely true — tempered by it, the PRT fits'
    shape error rose from 2.93 to 4.31 mm at the tutorial's size (docs/results.md)."""
    return FitOptions(iterations=settings.iterations, with_shl_optimizer=True, with_pose_initialization=False,
                      image_evidence=False,
                      adapt_distance=False, with_focal_length=False, n_shape=settings.n_shape,
                      n_color=settings.n_color, pixel_sdev=settings.pixel_sdev, lm_sdev=settings.lm_sdev, seed=seed,
                      landmark_iterations=settings.landmark_iterations, n_expression=settings.n_expression,
                      samples=settings.samples, sample_every=settings.sample_every,
                      sample_burn_in=settings.sample_burn_in, mode_finder=settings.mode_finder)


def estimated_bytes(settings: QuantitativeSettings) -> int:
    """A generous bound on the experiment's folder (bytes): per target two fits' files (five
    uncompressed RGBA images, 400 bytes of trace per iteration; with samples 8 images more and
    the samples), its strip of images and cached result, plus the report's plots."""
    image = 4 * settings.size * settings.size
    fit = image * 5 + 400 * (settings.iterations + settings.landmark_iterations + 1000) + (1 << 20)
    if settings.samples:
        fit += image * 8 + settings.samples * (settings.n_shape + settings.n_color + settings.n_expression + 64) * 8
    return int(settings.targets * (2 * fit + 8 * image + (1 << 20)) + (8 << 20))


def run_target(setup: Setup, index: int, out_dir=None):
    """Select, render and fit one target (both methods); a JSON-able result dict. With
    ``out_dir``, each fit's files (fit.rps, fit.png, albedo.png, compare.png, summary.json; with
    samples also samples.h5, uncertainty.png, uncertainty.json, posterior_mean.rps) go to
    ``out_dir/targets/target_NNN/{prt,local}``."""
    s = setup.settings
    rng = np.random.default_rng([s.seed, index])
    t0 = time.perf_counter()
    d_face, d_light, params, inst_momo, inst_delum = select_target(setup, rng, s.candidates)
    gt_global, gt_local = params.with_momo(inst_delum), params.with_momo(inst_momo)
    target = _clamp(setup.prt.render(gt_global))
    landmarks = setup.prt.render_landmarks(gt_global)
    init = default_init(s.size)
    opts = fit_options(s, s.seed * 1000 + index)
    fit_setups = {"prt": FitSetup(setup.delum, target, landmarks, opts, setup.transfer_model, init),
                  "local": FitSetup(setup.momo, target, landmarks, opts, None, init)}
    truths = {"prt": gt_global, "local": gt_local}
    runs = {name: FitRun(fs, truth=truths[name]) for name, fs in fit_setups.items()}
    results = {name: fit.run() for name, fit in runs.items()}
    fits = {name: r.best for name, r in results.items()}
    prt_fit, local_fit = fits["prt"], fits["local"]
    calibration = {}
    if s.samples:
        calibration = {name: posterior_calibration(fit_setups[name], results[name], truth, target, landmarks, s)
                       for name, truth in (("prt", gt_global), ("local", gt_local))}
    if out_dir is not None:
        for name, fit in runs.items():
            fit.write(os.path.join(out_dir, "targets", f"target_{index:03d}", name), write_png,
                      model_uri=fit.setup.model.source, seeds=(opts.seed,))
    return {
        "index": index, "difference_face": d_face, "difference_light": d_light,
        "truth_global": to_json(gt_global), "truth_local": to_json(gt_local),
        "fit_prt": to_json(prt_fit), "fit_local": to_json(local_fit),
        "metrics_prt": ground_truth_errors(setup.prt, prt_fit, gt_global, target),
        "metrics_local": ground_truth_errors(setup.local, local_fit, gt_local, target),
        **({"calibration": calibration} if calibration else {}),
        "seconds": time.perf_counter() - t0,
    }


def posterior_calibration(fit_setup, result, truth, target, landmarks, settings) -> dict:
    """Coverage of the true positions by the posterior's 2σ band and the rank correlation of
    per-vertex std and true error (core.uncertainty.posterior.calibration), for the fit's own tempered samples
    ("calibrated", the default effective pixels) and for samples at the raw likelihood ("raw":
    the same sampling from the fit's best with temperature 1)."""
    model = fit_setup.model
    out = {"calibrated": posterior.calibration(model, posterior.summarise(model, result.best, [result.samples]), truth)}
    raw_opts = dataclasses.replace(fit_setup.options, iterations=0, landmark_iterations=0,
                                   with_pose_initialization=False, with_shl_optimizer=False,
                                   sample_effective_pixels=None, mode_finder=False)
    raw = run_fit(FitSetup(model, target, landmarks, raw_opts, fit_setup.transfer_model, result.best))
    out["raw"] = posterior.calibration(model, posterior.summarise(model, result.best, [raw.samples]), truth)
    return out


def summarize_calibration(results) -> dict:
    """Per method and setting: mean coverage and rank correlation over the targets (None without samples)."""
    if not results or "calibration" not in results[0]:
        return None
    out = {}
    for method in ("prt", "local"):
        for setting in ("raw", "calibrated"):
            rows = [r["calibration"][method][setting] for r in results]
            out[f"{method}/{setting}"] = {k: float(np.nanmean([row[k] for row in rows]))
                                          for k in ("coverage", "rank_correlation", "median_std", "median_error")}
    return out


_SETUP = None


def _run_in_worker(index):
    return run_target(_SETUP[0], index, _SETUP[1])


def run_steps(model, deluminated, transfer_model, settings: QuantitativeSettings, out_dir):
    """Generator form of :func:`run` (one target per step, in this process): yields
    (done, total); returns the per-target results."""
    os.makedirs(os.path.join(out_dir, "targets"), exist_ok=True)
    setup = Setup(model, deluminated, transfer_model, settings)
    key = json.dumps(asdict(settings), sort_keys=True)
    results, todo = _cached(settings, out_dir, key)
    for i in todo:
        yield len(results), settings.targets
        _store(out_dir, key, run_target(setup, i, out_dir), results)
    yield settings.targets, settings.targets
    return [results[i] for i in range(settings.targets)]


def _store(out_dir, key, r, results):
    """Cache one finished target (atomically) and add it to ``results``."""
    r["settings"] = key
    atomic_write_text(_cache_path(out_dir, r["index"]), json.dumps(r))
    results[r["index"]] = r


def _cache_path(out_dir, index):
    return os.path.join(out_dir, "targets", f"target_{index:03d}.json")


def run(model, deluminated, transfer_model, settings: QuantitativeSettings, out_dir, jobs: int = 1, progress=None):
    """Run (or resume) the experiment; returns the list of per-target results."""
    global _SETUP
    os.makedirs(os.path.join(out_dir, "targets"), exist_ok=True)
    setup = Setup(model, deluminated, transfer_model, settings)
    key = json.dumps(asdict(settings), sort_keys=True)
    results, todo = _cached(settings, out_dir, key)
    done = len(results)
    if progress:
        progress(done, settings.targets)

    def store(r):
        nonlocal done
        _store(out_dir, key, r, results)
        done += 1
        if progress:
            progress(done, settings.targets)

    if jobs > 1 and len(todo) > 1:
        # imported only here: in Debian's Blender 3.4 merely importing concurrent.futures' process
        # pool makes Blender crash at exit (addon_utils.disable_all)
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor
        _SETUP = (setup, out_dir)
        with ProcessPoolExecutor(min(jobs, len(todo)), mp_context=mp.get_context("fork")) as pool:
            for r in pool.map(_run_in_worker, todo):
                store(r)
    else:
        for i in todo:
            store(run_target(setup, i, out_dir))
    return [results[i] for i in range(settings.targets)]


# -- on a Dask cluster (core/worker/cluster.py) ---------------------------------------------------
_WORKER_SETUPS: dict = {}


def remote_target(model_ref, delum_ref, tm_ref, settings: dict, index: int) -> dict:
    """Worker side: one target, both methods (:func:`run_target` without the per-target fit files)."""
    key = (model_ref[0], delum_ref[0], tm_ref[0], json.dumps(settings, sort_keys=True))
    if key not in _WORKER_SETUPS:
        _WORKER_SETUPS.clear()
        _WORKER_SETUPS[key] = Setup(read_model(local_copy(model_ref)), read_model(local_copy(delum_ref)),
                                    read_transfer_model(local_copy(tm_ref)), QuantitativeSettings(**settings))
    return run_target(_WORKER_SETUPS[key], index, None)


def run_on_cluster_steps(client, paths: dict, settings: QuantitativeSettings, out_dir):
    """:func:`run` with one target per Dask task, as a generator of (done, total, per-worker
    counts): ``paths`` = {"model", "deluminated", "transfer_model"} files (sent to the workers
    once). The per-target cache is :func:`run`'s (an interrupted run resumes; cached targets are
    not sent); per-target fit folders are not written (the workers' disks may not be this
    machine's). Returns (results, number of tasks sent)."""
    os.makedirs(os.path.join(out_dir, "targets"), exist_ok=True)
    key = json.dumps(asdict(settings), sort_keys=True)
    results, todo = _cached(settings, out_dir, key)
    base = len(results)
    yield base, settings.targets, {}
    if todo:
        refs = [cluster.SharedFile(client, paths[k]).ref() for k in ("model", "deluminated", "transfer_model")]
        futures = {i: cluster.submit(client, remote_target, *refs, asdict(settings), i)
                   for i in todo}

        def store(i, r):
            _store(out_dir, key, r, results)
        for done, _, per_worker in cluster.gather_steps(client, futures, store):
            yield base + done, settings.targets, per_worker
    return [results[i] for i in range(settings.targets)], len(todo)


def run_on_cluster(client, paths: dict, settings: QuantitativeSettings, out_dir, progress=None):
    """:func:`run_on_cluster_steps` to the end; ``progress(done, total, per_worker)``."""
    return drive(run_on_cluster_steps(client, paths, settings, out_dir),
                 lambda step: progress(*step) if progress and step[2] else None)


def _cached(settings, out_dir, key):
    """The finished targets cached in ``out_dir/targets`` for these settings, and the indices still
    to run. What does not belong to this run — another settings' targets, indices beyond
    ``settings.targets``, an unreadable cache file, a target's fit folder without its finished
    result — is removed, so the set written at the end holds this run's targets only."""
    results, todo = {}, []
    folder = os.path.join(out_dir, "targets")
    for i in range(settings.targets):
        try:
            with open(_cache_path(out_dir, i), encoding="utf-8") as f:
                r = json.load(f)
            if isinstance(r, dict) and r.get("settings") == key and r.get("index") == i:
                results[i] = r
                continue
        except (OSError, ValueError):
            pass
        todo.append(i)
    keep = {f"target_{i:03d}{ext}" for i in results for ext in ("", ".json")}
    for name in os.listdir(folder) if os.path.isdir(folder) else ():
        if name not in keep:
            path = os.path.join(folder, name)
            shutil.rmtree(path) if os.path.isdir(path) and not os.path.islink(path) else os.unlink(path)
    return results, todo


def wilcoxon(prt, local):
    """Two-sided Wilcoxon signed-rank test of paired samples: (p, method)."""
    d = np.asarray(prt, float) - np.asarray(local, float)
    if np.all(d == 0):
        return 1.0, "no differences"
    no_ties = np.count_nonzero(d) == len(d) and len(np.unique(np.abs(d))) == len(d)
    method = "exact" if len(d) <= 25 and no_ties else "approx"     # exact needs no zeros and no ties
    from scipy.stats import wilcoxon as scipy_wilcoxon     # ≈ 1 s to import: loaded when a report is made
    res = scipy_wilcoxon(prt, local, alternative="two-sided", method=method)
    return float(res.pvalue), method


def summarize(results):
    """Means, variances and Wilcoxon p-values per metric."""
    out = {}
    for m in metric_names(results):
        a = np.array([r["metrics_prt"][m] for r in results], float)
        b = np.array([r["metrics_local"][m] for r in results], float)
        p, method = wilcoxon(a, b) if len(a) > 1 else (math.nan, "n < 2")
        out[m] = {"prt_mean": float(a.mean()), "prt_var": float(a.var(ddof=1)) if len(a) > 1 else 0.0,
                  "local_mean": float(b.mean()), "local_var": float(b.var(ddof=1)) if len(b) > 1 else 0.0,
                  "p_value": p, "test": method, "n": int(len(a))}
    return out


def tutorial_printout(summary) -> str:
    """The tutorial's printout format (means and variances, then "metric / P value")."""
    lines = []
    names = [m for m in METRICS + (EXPRESSION_METRIC,) if m in summary]
    for m in names:
        s = summary[m]
        lines.append(f"PRT {m} mu: {s['prt_mean']:2.4f} var: {s['prt_var']:2.4f}")
        lines.append(f"Std {m} mu: {s['local_mean']:2.4f} var: {s['local_var']:2.4f}")
    lines.append("metric / P value")
    for m in names:
        lines.append(f"{m} {format_p(summary[m]['p_value'])}")
    return "\n".join(lines)


def format_p(p) -> str:
    """A p-value for a report: three decimals, "< 0.001" below that (never "0.000")."""
    if p is None or p != p:
        return "n/a"
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


def params_of(d):
    return from_json(d)
