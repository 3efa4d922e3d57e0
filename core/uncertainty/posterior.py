"""Posterior samples of a fit, and what they say about how sure the fit is.

Samples come from the fit engine's sampling phase (``FitOptions.samples``): the image chain run
on with its image log-likelihood divided by a temperature T (``sample_temperature``). Why a
temperature: the independent-pixel likelihood treats thousands of strongly correlated pixels as
independent, which makes the raw posterior orders of magnitude too narrow (per-vertex std of
0.01 mm where the fit is mm off); dividing the log-likelihood by T is the same as counting
N/T independent pixels. T's default is calibrated on synthetic targets (bench/calibration.py).

Per vertex, in the **placed frame** (model units = mm for BFM and the built-in face): each
sample's points turned by its own pose into the camera's orientation and centred on their
centroid, then expressed in the best fit's model axes (``placed_points``; the best itself is
unchanged). This is the face as it lies over the photo, less its position: the photo pins the
surface it sees in the camera's orientation, so a sample whose head is turned a little more and
whose seen cheek is counter-deformed to match the photo is a sample whose *far* side swung. In the
model frame the same sample counts as uncertainty of the *seen* side (``model_position_std``: the
pose-shape compensation moves the pose's spread onto the seen side). The centroid removes the
translation, whose depth is the perspective ridge's (a longer lens further away: 0.3–0.6 m of
spread that moves every vertex alike and says nothing about which part is determined).

* ``position_std``: √(σₓ² + σ_y² + σ_z²), the RMS distance of the samples from their mean;
* ``depth_std``: the std along the viewing direction of the best fit (vertex → camera);
* ``model_position_std``: ``position_std`` of the shapes alone (model frame, pose ignored);
* ``albedo_std``: √(mean over RGB of σ²) of the albedo (linear RGB).
Computed in one pass over the samples (Welford), so memory does not grow with their number.

``split_rhat``: Gelman et al.'s split-R̂ of one scalar over chains (each chain split in halves);
> 1.1 means the chains have not mixed. ``effective_sample_size``: how many independent samples
the autocorrelated ones are worth (over all chains).
"""
from __future__ import annotations

import json
from dataclasses import dataclass

import h5py
import numpy as np

from ..errors import MomoError
from ..files.atomic import atomic_path
from ..files.params_io import from_json, to_json
from ..render import projection
from ..render.colormap import colormap, nice_scale
from ..render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from ..render.renderer import MoMoRenderer

SAMPLES_VERSION = 1
RHAT_WARNING = 1.1
# the scalars split-R̂ is reported for: name → function of RenderParameter
RHAT_PARAMETERS = {
    "yaw": lambda p: p.pose.yaw, "pitch": lambda p: p.pose.pitch, "roll": lambda p: p.pose.roll,
    "distance": lambda p: p.pose.translation[2], "focal_length": lambda p: p.camera.focal_length,
    "shape_1": lambda p: p.momo.shape[0] if p.momo.shape else 0.0,
    "shape_2": lambda p: p.momo.shape[1] if len(p.momo.shape) > 1 else 0.0,
    "color_1": lambda p: p.momo.color[0] if p.momo.color else 0.0,
    "light_00": lambda p: float(p.environment_map.array[0].mean()) if not p.environment_map.is_empty else 0.0,
}


class UncertaintyError(MomoError):
    pass


# -- samples.h5 ----------------------------------------------------------------------------
def write_samples(path, chains, attrs: dict | None = None, to_photo=None) -> None:
    """``chains``: one list of fitter ``Sample`` per chain. Writes (atomically) HDF5 with
    ``/samples`` datasets, one row per sample in chain order: ``chain`` int32, ``iteration``
    int32 (in the sampling phase), ``logImage`` / ``logLandmarks`` / ``logPrior`` float64
    (untempered natural logs), ``shape`` / ``color`` / ``expression`` float64 (n, K),
    ``pose`` float64 (n, 7: yaw, pitch, roll [rad], tx, ty, tz, scaling), ``focalLength``,
    ``principalPoint`` (n, 2), ``light`` (n, L, 3) SH coefficients (world frame), ``rps``
    (n,) the V4 render parameters as JSON (of the whole photo when ``to_photo`` is given);
    ``attrs`` go onto ``/samples`` (``temperature``, ``every``, ``burnIn``, ``seeds``, …)."""
    rows = [(c, s) for c, chain in enumerate(chains) for s in chain]
    if not rows:
        raise UncertaintyError("no samples to write")
    params = [to_photo(s.params) if to_photo else s.params for _, s in rows]

    def coeffs(get):
        n = max(len(get(p)) for p in params)
        a = np.zeros((len(params), n))
        for i, p in enumerate(params):
            v = get(p)
            a[i, :len(v)] = v
        return a
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            g = f.create_group("samples")
            g["chain"] = np.array([c for c, _ in rows], np.int32)
            g["iteration"] = np.array([s.iteration for _, s in rows], np.int32)
            g["logImage"] = np.array([s.log_image for _, s in rows])
            g["logLandmarks"] = np.array([s.log_landmarks for _, s in rows])
            g["logPrior"] = np.array([s.log_prior for _, s in rows])
            g["shape"] = coeffs(lambda p: p.momo.shape)
            g["color"] = coeffs(lambda p: p.momo.color)
            g["expression"] = coeffs(lambda p: p.momo.expression)
            g["pose"] = np.array([[p.pose.yaw, p.pose.pitch, p.pose.roll, *p.pose.translation, p.pose.scaling]
                                  for p in params])
            g["focalLength"] = np.array([p.camera.focal_length for p in params])
            g["principalPoint"] = np.array([p.camera.principal_point for p in params], np.float64)
            nl = max(len(p.environment_map.array) for p in params)
            light = np.zeros((len(params), nl, 3))
            for i, p in enumerate(params):
                light[i, :len(p.environment_map.array)] = p.environment_map.array
            g["light"] = light
            g.create_dataset("rps", data=np.array([json.dumps(to_json(p)) for p in params], dtype=object),
                             dtype=h5py.string_dtype())
            g.attrs["version"] = SAMPLES_VERSION
            for k, v in (attrs or {}).items():
                g.attrs[k] = v


def read_samples(path) -> dict:
    """``{"params": [RenderParameter], "chain": (n,), "iteration": (n,), "attrs": {…}, …arrays}``."""
    try:
        with h5py.File(path, "r") as f:
            g = f["samples"]
            out = {k: g[k][()] for k in g if k != "rps"}
            out["params"] = [from_json(json.loads(s.decode() if isinstance(s, bytes) else s), path)
                             for s in g["rps"][()]]
            out["attrs"] = dict(g.attrs)
    except (OSError, KeyError) as e:
        raise UncertaintyError(f"{path}: not a samples file ({e})") from None
    return out


# -- summaries -------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Summary:
    """Per-vertex spreads of the samples (see the module docstring) and the posterior mean."""

    position_std: np.ndarray     # (N,) model units, placed frame
    axis_std: np.ndarray         # (N, 3) std per axis (the best's model axes), placed frame
    depth_std: np.ndarray        # (N,) placed frame
    albedo_std: np.ndarray       # (N,)
    mean_points: np.ndarray      # (N, 3) posterior mean of the placed points
    mean_params: object          # RenderParameter: mean coefficients, the best's pose, camera, light
    n_samples: int
    rhat: dict                   # parameter → split-R̂ (NaN with < 4 samples per chain)
    ess: dict = None             # parameter → effective sample size over all chains
    model_position_std: np.ndarray = None   # (N,) model frame (the shapes alone)
    model_axis_std: np.ndarray = None       # (N, 3) model frame
    model_mean_points: np.ndarray = None    # (N, 3) posterior mean shape, model frame
    best: object = None                     # the RenderParameter the placed frame is the fit's of

    def as_dict(self) -> dict:
        def stats(a):
            return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(a.max())}
        return {"samples": self.n_samples, "position_std": stats(self.position_std),
                "depth_std": stats(self.depth_std), "albedo_std": stats(self.albedo_std),
                "model_position_std": stats(self.model_position_std),
                "rhat": {k: (None if not np.isfinite(v) else round(float(v), 4)) for k, v in self.rhat.items()},
                "rhat_warning": [k for k, v in self.rhat.items() if np.isfinite(v) and v > RHAT_WARNING],
                "effective_samples": {k: (None if not np.isfinite(v) else round(float(v), 1))
                                      for k, v in (self.ess or {}).items()}}


def _instance(model, p):
    expr = (p.momo.expression or None) if model.has_expression else None
    return model.shape_points(p.momo.shape or None, expr), model.colors(p.momo.color or None)


def _turn(pose) -> np.ndarray:
    """The pose's linear part (rotation × scaling), model → world."""
    return projection.pose_rotation(pose) * pose.scaling


def placed_points(points, pose, best_pose, best_points) -> np.ndarray:
    """``points`` (N, 3, model frame) of a sample with ``pose`` in the placed frame of the fit
    (``best_pose``, ``best_points``): turned by the sample's pose, centred, turned back by the
    best's, and put at the best's centroid — A_best⁻¹ (A x − mean(A x)) + mean(x_best), with A
    a pose's rotation × scaling. The camera's orientation is common to all samples and cancels;
    so does the translation. For the best itself: its own points."""
    world = points @ _turn(pose).T
    world -= world.mean(0)
    return np.linalg.solve(_turn(best_pose), world.T).T + best_points.mean(0)


def summarise(model, best, chains) -> Summary:
    """Summary of ``chains`` (lists of RenderParameter or fitter Samples) around the fit ``best``."""
    params = [[getattr(s, "params", s) for s in chain] for chain in chains]
    flat = [p for chain in params for p in chain]
    if not flat:
        raise UncertaintyError("no samples: run the fit with samples > 0")
    N = model.n_vertices
    mv = projection.model_view(best)
    cam = np.linalg.inv(mv)[:3, 3]
    pts0, _ = _instance(model, best)
    view = cam - pts0
    view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-12)
    n = 0
    moments = {k: (np.zeros(shape), np.zeros(shape)) for k, shape in
               (("placed", (N, 3)), ("model", (N, 3)), ("depth", N), ("albedo", (N, 3)))}
    for p in flat:
        pts, col = _instance(model, p)
        placed = placed_points(pts, p.pose, best.pose, pts0)
        n += 1
        for key, x in (("placed", placed), ("model", pts), ("depth", (placed * view).sum(1)), ("albedo", col)):
            mean, m2 = moments[key]
            delta = x - mean
            mean += delta / n
            m2 += delta * (x - mean)
    ddof = max(n - 1, 1)
    var = {k: m2 / ddof for k, (_, m2) in moments.items()}

    def mean_coeffs(get):
        k = max(len(get(p)) for p in flat)
        a = np.zeros(k)
        for p in flat:
            v = np.asarray(get(p), np.float64)
            a[:len(v)] += v
        return tuple(a / len(flat))
    mean_params = best.with_momo(best.momo.copy_with(shape=mean_coeffs(lambda p: p.momo.shape),
                                                     color=mean_coeffs(lambda p: p.momo.color),
                                                     expression=mean_coeffs(lambda p: p.momo.expression)))
    traces = {name: [[f(p) for p in chain] for chain in params] for name, f in RHAT_PARAMETERS.items()}
    rhat = {name: split_rhat(t) for name, t in traces.items()}
    ess = {name: effective_sample_size(t) for name, t in traces.items()}
    return Summary(np.sqrt(var["placed"].sum(1)), np.sqrt(var["placed"]), np.sqrt(var["depth"]),
                   np.sqrt(var["albedo"].mean(1)), moments["placed"][0].copy(), mean_params, n, rhat, ess,
                   model_position_std=np.sqrt(var["model"].sum(1)), model_axis_std=np.sqrt(var["model"]),
                   model_mean_points=moments["model"][0].copy(), best=best)


def effective_sample_size(chains) -> float:
    """Effective sample size of one scalar, summed over chains: per chain n / (1 + 2 Σ ρ_t) with
    the autocorrelations ρ_t summed in pairs while a pair's sum stays positive (Geyer's initial
    positive sequence). NaN with fewer than 4 values in a chain; n when nothing varies."""
    total = 0.0
    for c in chains:
        x = np.asarray(c, np.float64)
        n = len(x)
        if n < 4:
            return float("nan")
        x = x - x.mean()
        v = (x * x).mean()
        if v <= 0:
            total += n
            continue
        f = np.fft.rfft(x, 2 * n)
        rho = np.fft.irfft(f * np.conj(f))[:n] / (n * v)
        s = 0.0
        for t in range(1, n - 1, 2):
            pair = rho[t] + rho[t + 1]
            if pair <= 0:
                break
            s += pair
        total += n / (1.0 + 2.0 * s)
    return float(total)


def split_rhat(chains) -> float:
    """Split-R̂ (Gelman et al., BDA3 §11.4) of one scalar: each chain's first and second halves
    count as separate chains; √(((n−1)/n·W + B/n) / W). NaN with fewer than 2 values per half;
    1.0 when nothing varies."""
    halves = []
    for c in chains:
        c = np.asarray(c, np.float64)
        h = len(c) // 2
        if h < 2:
            return float("nan")
        halves += [c[:h], c[len(c) - h:]]
    n = min(len(h) for h in halves)
    x = np.array([h[:n] for h in halves])
    W = x.var(axis=1, ddof=1).mean()
    B = n * x.mean(axis=1).var(ddof=1)
    if W <= 0:
        return 1.0 if B <= 0 else float("inf")
    return float(np.sqrt(((n - 1) / n * W + B / n) / W))


def calibration(model, summary: Summary, truth, k: float = 2.0) -> dict:
    """How well the spread predicts the real error against the true parameters ``truth``, in the
    placed frame (the truth's points placed by its own pose, in the summary's fit's frame): ``coverage`` — the fraction of vertex coordinates whose true value
    lies within k·σ of the posterior mean (nominal 0.954 for k = 2 if the posterior were right);
    ``rank_correlation`` — Spearman's ρ between per-vertex position std and true error;
    ``median_error`` and ``median_std`` in model units; ``model_frame``: the same of the shapes
    alone (model frame, pose ignored)."""
    best = summary.best
    true_pts, _ = _instance(model, truth)
    best_pts, _ = _instance(model, best)
    placed = _coverage(summary.mean_points, summary.axis_std, summary.position_std,
                       placed_points(true_pts, truth.pose, best.pose, best_pts), k)
    return {**placed, "model_frame": _coverage(summary.model_mean_points, summary.model_axis_std,
                                               summary.model_position_std, true_pts, k)}


def _coverage(mean, axis_std, std, truth, k) -> dict:
    err = mean - truth
    inside = np.abs(err) <= k * np.maximum(axis_std, 1e-12)
    e = np.linalg.norm(err, axis=1)
    from scipy import stats      # ≈ 1 s to import: loaded when a calibration needs it, not with the add-on
    rho = stats.spearmanr(std, e).correlation
    return {"coverage": float(inside.mean()), "rank_correlation": float(rho), "median_error": float(np.median(e)),
            "median_std": float(np.median(std))}


def calibration_targets(model, count: int, seed: int, size: int = 128, albedo_bounded: bool = True):
    """``count`` synthetic targets for calibrating the sampling temperature, as (image RGBA,
    landmarks, true RenderParameter): coefficients N(0, 1) for every shape and colour component of
    ``model`` (the colour's restricted to albedos in [0, 1] as the fit's prior, unless
    ``albedo_bounded`` is off), yaw uniform in ±0.6 rad, pitch ±0.15, translation N(0, 10 mm) at 1 m, an SH light
    with a random ambient term and a random first band; rendered with the local renderer at
    size² on a flat grey-blue background, the landmarks projected exactly (all visible)."""
    rng = np.random.default_rng(seed)
    r = MoMoRenderer(model)
    out = []
    for _ in range(count):
        light = _random_light(rng)
        pose = dict(translation=(rng.normal(0, 10), rng.normal(0, 10), -1000), yaw=rng.uniform(-0.6, 0.6),
                    pitch=rng.uniform(-0.15, 0.15))
        out.append(_synthetic_target(r, rng, size, light, pose, occlusion=False, bounded=albedo_bounded))
    return out


def far_side_target(model, seed: int, yaw: float = 0.6, size: int = 128):
    """A turned face for the far-side check, as (image RGBA, landmarks, truth, seen): coefficients
    N(0, 1), yaw ``yaw`` at 1 m, a random SH light as ``calibration_targets``', the landmarks a
    detector would see (occluded ones not visible) and ``seen`` (N,) bool, the vertices the camera
    sees (``MoMoRenderer.vertex_visibility``)."""
    rng = np.random.default_rng(1000 + seed)
    r = MoMoRenderer(model)
    img, lms, truth = _synthetic_target(r, rng, size, _random_light(rng), dict(translation=(0, 0, -1000), yaw=yaw),
                                        occlusion=True)
    return img, lms, truth, r.vertex_visibility(truth)


def _random_light(rng):
    L = np.zeros((9, 3))
    L[0] = rng.uniform(0.8, 1.1, 3)
    L[1:4] = rng.normal(0, 0.25, (3, 1)) * np.ones(3)
    return SphericalHarmonicsLight(L)


def _synthetic_target(renderer, rng, size, light, pose: dict, occlusion: bool, bounded: bool = True):
    model = renderer.model
    truth = RenderParameter.default_square().with_image_size(ImageSize(size, size)).with_pose(
        Pose(1.0, **pose)).with_environment_map(light).with_momo(
        MoMoInstance(tuple(rng.normal(0, 1, model.shape.rank)), tuple(model.color.sample_coefficients(rng, (0.0, 1.0) if bounded else None))))
    img = renderer.render(truth)
    img[img[..., 3] == 0, :3] = [0.35, 0.4, 0.45]
    img[..., 3] = 1.0
    return img, renderer.render_landmarks(truth, occlusion=occlusion), truth


# -- uncertainty.png -----------------------------------------------------------------------
OTHER_SIDE_MIN_YAW = 0.6     # rad: the second row's view turns at least this far


def other_side(params, min_yaw: float = OTHER_SIDE_MIN_YAW):
    """``params`` with the head turned to show the side the camera saw least: yaw → −sign(yaw)
    · max(|yaw|, ``min_yaw``) (a frontal fit: −``min_yaw``), the rest unchanged — the far
    cheek of a turned face, the nose's depth of a frontal one."""
    yaw = params.pose.yaw
    turned = -(1.0 if yaw >= 0 else -1.0) * max(abs(yaw), min_yaw)
    return params.with_pose(params.pose.copy_with(yaw=turned))


# a 3×5 bitmap font for the colour bars' labels (digits, '.', 'm', '%', '-', ' ')
_GLYPHS = {
    "0": "111101101101111", "1": "010110010010111", "2": "111001111100111", "3": "111001111001111",
    "4": "101101111001001", "5": "111100111001111", "6": "111100111101111", "7": "111001001001001",
    "8": "111101111101111", "9": "111101111001111", ".": "000000000000010", "m": "000000111111101",
    "-": "000000111000000", " ": "000000000000000", "x": "000101010101000",
}


def _text(img, x, y, text, scale=2, color=(1.0, 1.0, 1.0)):
    """Draw ``text`` with the bitmap font into img (H, W, 3) at top-left (x, y), in place."""
    for ch in text:
        g = np.array([int(c) for c in _GLYPHS.get(ch, _GLYPHS[" "])], bool).reshape(5, 3)
        block = np.kron(g, np.ones((scale, scale), bool))
        h, w = block.shape
        sub = img[y:y + h, x:x + w]
        sub[block[:sub.shape[0], :sub.shape[1]]] = color
        x += (3 + 1) * scale


def heat_maps(renderer, params, maps) -> np.ndarray:
    """uncertainty.png: one panel per (label unit, per-vertex values) in ``maps`` — the fitted face
    at the fit's pose coloured by the value (0 → the ramp's start, the panel's scale maximum →
    its end), and a colour bar under it labelled 0, half and the maximum (in the unit)."""
    vis = renderer.visibility(params)
    tris = renderer.model.triangles
    H, W = params.image_size.height, params.image_size.width
    scale = max(1, int(round(256 / max(W, H))))
    panels = []
    for unit, values in maps:
        top = nice_scale(float(np.percentile(values, 99)))
        rgb = colormap(np.asarray(values, np.float64) / top).T
        extra = len(renderer.model.points) - rgb.shape[1]     # a rendering model's eyes and mouth: grey
        if extra > 0:
            rgb = np.concatenate([rgb, np.full((3, extra), 0.5)], axis=1)
        img = vis.compose_rows(tuple(vis.interpolate_rows(np.ascontiguousarray(rgb), tris)) + (1.0,),
                               (0.08, 0.08, 0.08, 1.0))[..., :3]
        img = np.kron(img, np.ones((scale, scale, 1)))
        w = img.shape[1]
        bar = np.full((40, w, 3), 0.08)
        bar[4:16, 8:w - 8] = colormap(np.linspace(0, 1, w - 16))[None]
        for frac in (0.0, 0.5, 1.0):
            label = f"{frac * top:g}" + (unit if frac == 1.0 else "")
            x = int(8 + frac * (w - 17)) - (len(label) * 8 if frac == 1.0 else (len(label) * 4 if frac else 0))
            _text(bar, max(0, min(x, w - len(label) * 8)), 22, label)
        panels.append(np.concatenate([img, bar], axis=0))
    gap = np.full((panels[0].shape[0], 6, 3), 1.0)
    out = panels[0]
    for p in panels[1:]:
        out = np.concatenate([out, gap, p], axis=1)
    return out


__all__ = ["SAMPLES_VERSION", "RHAT_WARNING", "RHAT_PARAMETERS", "UncertaintyError", "write_samples",
           "read_samples", "Summary", "placed_points", "summarise", "split_rhat", "effective_sample_size", "calibration", "calibration_targets", "far_side_target", "other_side", "heat_maps"]
