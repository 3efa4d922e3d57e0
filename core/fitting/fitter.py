"""The fit engine: one generator that every caller (CLI, operator execute/modal) steps.

Pipeline (scalismo-faces' standard fit, the tutorial's ``PRTFitter``):

1. Target landmarks: visible ones whose names the model knows (others are skipped with a
   warning; fewer than 4 is an error). The init is fitted to the target's image size.
2. With pose initialisation: a deterministic landmark least-squares estimate of rotation,
   translation (and focal length) jointly with the shape coefficients under their N(0, 1)
   prior (the reference starts from the mean face), tried from several yaw starts, then the
   reference's landmark-only MH chain (pose proposals against the landmark likelihood).
3. With the SH light optimiser: a one-off least-squares light.
4. The image chain: proposals filtered by landmarks → prior → image likelihood (each an MH
   accept/reject; a rejection keeps the current state).
5. Optionally, posterior samples: the same chain continues with the image log-likelihood divided
   by a temperature T = image pixels / effective pixels; after a burn-in (during which the step
   sizes adapt) every k-th state is kept (the fit's best is unchanged).

Every step yields a :class:`FitStep`; the generator's return value is a :class:`FitResult`
with the best sample by image likelihood (the reference's "best") and by posterior.
Closing the generator early is allowed (the caller keeps the last step's best).
Same seed and inputs give an identical trace.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import projection as pj
from ..errors import MomoError
from ..params import Pose, RenderParameter
from . import evaluators as ev
from . import proposals as pr
from .adaptive import (BlockProposal, CarryCoefficients, ConditionalCoefficients, LogDolly, landmark_conditional,
                       prior_gaussian)
from .light_solver import solve_light
from .mh import accept
from .options import FitOptions
from .sampling import tempered_chain
from .setup import FitSetup

__all__ = ["FitOptions", "FitSetup", "FitStep", "FitResult", "Sample", "fit_steps", "fit", "run_fit"]


@dataclass
class FitStep:
    """One step of the fit, as yielded by the engine.

    ``phase``: "pose" (the deterministic pose initialisation, one step per yaw start: not an
    MH step), "landmarks" (the landmark-only chain after the pose initialisation), "init"
    (once, the start of the image chain, iteration 0), "image" (the image chain) or "sample"
    (with ``options.samples``: the chain run on with the image likelihood divided by the
    sampling temperature; burn-in, then every ``sample_every``-th state kept).
    ``iteration`` counts from 1 within the phase, of ``total``. ``proposal``: the proposal's
    name; ``accepted``: whether the chain moved. Log values are natural-log likelihoods:
    ``log_image`` of the current sample against the target (NaN in the landmark phase),
    ``log_landmarks`` (landmark σ in pixels), ``log_prior`` (N(0, 1) coefficients).
    ``current`` / ``best`` are render parameters (best by image likelihood; in the landmark
    phase by landmark likelihood). ``acceptance``: proposal name → [accepted, proposed].
    """
    phase: str
    iteration: int
    total: int
    proposal: str
    accepted: bool
    log_image: float
    log_landmarks: float
    log_prior: float
    current: RenderParameter
    best: RenderParameter
    best_log_image: float
    acceptance: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Sample:
    """A kept state of the sampling phase: its parameters (of the fitting image), its log values
    (untempered natural logs) and its iteration in the sampling phase (from 1)."""
    params: RenderParameter
    log_image: float
    log_landmarks: float
    log_prior: float
    iteration: int


@dataclass
class FitResult:
    """The end of a fit: ``best`` by image likelihood (the reference's result), ``best_posterior``
    by image + landmarks + prior (natural logs), the acceptance counts, the fitted init, the
    names of the landmarks used and the warnings (e.g. skipped landmarks)."""
    best: RenderParameter
    best_posterior: RenderParameter
    best_log_image: float
    best_log_posterior: float
    acceptance: dict
    init: RenderParameter
    landmark_names: list
    warnings: list
    samples: list = field(default_factory=list)     # Sample, when options.samples > 0


class LandmarkModel:
    """Fast landmark positions: only the landmark vertices' rows of the shape model."""

    def __init__(self, model, names):
        self.names = list(names)
        idx = np.array([model.landmarks[n].vertex for n in self.names])
        rows = (3 * idx[:, None] + np.arange(3)).ravel()
        self.mean = model.shape.mean[rows].reshape(-1, 3)
        self.basis = np.asarray(model.shape.basis, np.float64)[rows] * model.shape.std      # (3k, K)
        e = model.expression
        if e is not None:       # the expression part: its mean and scaled modes at the same rows
            self.mean = self.mean + e.mean[rows].reshape(-1, 3)
            self.expression_basis = np.asarray(e.basis, np.float64)[rows] * e.std
        else:
            self.expression_basis = np.zeros((len(rows), 0))

    @staticmethod
    def _padded(coefficients, n):
        a = np.zeros(n)
        c = np.asarray(coefficients, np.float64)[:n]
        a[:c.size] = c
        return a

    def points(self, shape, expression=()):
        out = self.mean + (self.basis @ self._padded(shape, self.basis.shape[1])).reshape(-1, 3)
        if self.expression_basis.shape[1] and np.size(expression):
            out = out + (self.expression_basis @ self._padded(expression, self.expression_basis.shape[1])).reshape(-1, 3)
        return out

    def window(self, params):
        return pj.project(params, self.points(params.momo.shape, params.momo.expression))[:, :2]


def prepare_landmarks(model, target_landmarks, size=None):
    """Visible target landmarks known to the model (and inside the image, if ``size`` =
    (W, H) is given); returns (names, positions (k, 2), warnings)."""
    names, pts, notes, bad, outside = [], [], [], [], []
    for lm in target_landmarks:
        if not lm.visible:
            continue
        if lm.name not in model.landmarks:
            bad.append(lm.name)
            continue
        if not np.all(np.isfinite(lm.point)):
            raise MomoError(f"target landmark '{lm.name}' has a non-finite position")
        if size is not None and not (-1 <= lm.point[0] <= size[0] and -1 <= lm.point[1] <= size[1]):
            outside.append(lm.name)
            continue
        names.append(lm.name)
        pts.append(lm.point[:2])
    if bad:
        notes.append(f"{len(bad)} target landmarks unknown to the model were skipped: {', '.join(bad[:6])}"
                     + (" …" if len(bad) > 6 else ""))
    if outside:
        notes.append(f"{len(outside)} target landmarks outside the image were skipped: {', '.join(outside[:6])}")
    if len(names) < 4:
        raise MomoError(f"only {len(names)} usable target landmarks (need at least 4 the model knows)")
    return names, np.array(pts, np.float64), notes


YAW_STARTS = (0.0, -0.6, 0.6, -1.1, 1.1)     # radians: the pose initialisation's starts
# Landmarks alone hardly tell focal length from distance (a longer lens further away gives
# nearly the same points): without a prior the least squares creeps along that valley for
# hundreds of steps towards a telephoto lens metres away. σ = 0.5 in log focal length (a
# factor 1.65 either way of the init's) keeps the lens plausible; the image chain refines it.
FOCAL_LOG_SDEV = 0.5


def focal_log_prior(focal_length: float, reference: float) -> float:
    """Log density (natural log, up to a constant, per unit of focal length) of the sampling
    phase's log-normal prior on the focal length: ln f ~ N(ln f₀, FOCAL_LOG_SDEV²) around the
    init's f₀. Without it the posterior is improper along the ridge where a longer lens further
    away gives the same image (the likelihood tends to the orthographic fit's, not to zero),
    and a tempered chain drifts metres away along it, dragging the shape with it."""
    z = math.log(focal_length / reference) / FOCAL_LOG_SDEV
    return -0.5 * z * z - math.log(focal_length)


def pose_initialization(lm_model, target_xy, init: RenderParameter, with_focal_length: bool,
                        adapt_distance: bool = True, lm_sdev: float = 2.0, with_shape: bool = True):
    """Deterministic landmark fit: rotation, translation (z only with ``adapt_distance``),
    focal length (optional; with a weak log-normal prior, ``FOCAL_LOG_SDEV``) and — regularised by the N(0, 1) prior — the shape
    coefficients, by least squares on the landmark reprojection error (σ = ``lm_sdev`` px),
    from several yaw starts. Returns the initialised parameters."""
    gen = pose_initialization_steps(lm_model, target_xy, init, with_focal_length, adapt_distance, lm_sdev,
                                    with_shape)
    while True:
        try:
            next(gen)
        except StopIteration as stop:
            return stop.value


def pose_initialization_steps(lm_model, target_xy, init: RenderParameter, with_focal_length: bool,
                              adapt_distance: bool = True, lm_sdev: float = 2.0, with_shape: bool = True):
    """:func:`pose_initialization` as a generator: after each of the ``len(YAW_STARTS)``
    starts it yields (start number from 1, number of starts, best parameters so far);
    returns the initialised parameters."""
    from scipy.optimize import least_squares
    K = lm_model.basis.shape[1] if with_shape else 0
    pts0 = lm_model.points(())
    c = pts0.mean(0)
    z0 = init.pose.translation[2] or -1000.0
    nf = 1 if with_focal_length else 0

    def make(x):
        yaw, pitch, roll, tx, ty, tz = x[:6]
        p = init.with_pose(Pose(init.pose.scaling, (tx, ty, tz), roll, yaw, pitch))
        if with_focal_length:
            p = p.with_camera(init.camera.copy_with(focal_length=init.camera.focal_length * math.exp(x[6])))
        if K:
            p = p.with_momo(p.momo.copy_with(shape=tuple(x[6 + nf:]) + tuple(p.momo.shape[K:])))
        return p

    def residual(x):
        q = make(x)
        r = (pj.project(q, lm_model.points(x[6 + nf:]))[:, :2] - target_xy).ravel() / lm_sdev
        extra = [x[6:7] / FOCAL_LOG_SDEV] if nf else []       # focal length: a weak prior around the init's
        return np.concatenate([r, *extra, x[6 + nf:]])

    B = lm_model.basis.reshape(-1, 3, lm_model.basis.shape[1])[:, :, :K]       # (L, 3, K)
    n_pose = 6 + nf
    steps = np.array([1e-6, 1e-6, 1e-6, 1e-3, 1e-3, 1e-3] + [1e-6] * nf)

    def jacobian(x):
        """Central differences for pose (and focal length); the shape columns through the chain
        rule — the landmarks are linear in the coefficients, so 6 projections of shifted points
        give them all — instead of one residual per coefficient."""
        L = len(target_xy)
        J = np.zeros((2 * L + nf + K, x.size))
        if nf:
            J[2 * L, 6] = 1.0 / FOCAL_LOG_SDEV
        pts = lm_model.points(x[n_pose:])
        for i in range(n_pose):
            e = np.zeros(x.size)
            e[i] = steps[i]
            up = pj.project(make(x + e), pts)[:, :2]
            down = pj.project(make(x - e), pts)[:, :2]
            J[:2 * L, i] = ((up - down) / (2 * steps[i])).ravel() / lm_sdev
        if K:
            q = make(x)
            h = 1e-4                                                  # mm
            D = np.empty((L, 2, 3))
            for j in range(3):
                dp = np.zeros(3)
                dp[j] = h
                D[:, :, j] = (pj.project(q, pts + dp)[:, :2] - pj.project(q, pts - dp)[:, :2]) / (2 * h)
            J[:2 * L, n_pose:] = np.einsum("lij,ljk->lik", D, B).reshape(2 * L, K) / lm_sdev
            J[2 * L + nf:, n_pose:] = np.eye(K)
        return J

    # start with the landmarks' centre on the ray through the target landmarks' centre
    tx, ty = pj.window_to_eye(init, target_xy.mean(0), z0)[0, :2] - c[:2]
    z_lo, z_hi = (-np.inf, -1.0) if adapt_distance else (z0 - 1e-9, z0 + 1e-9)
    lower = [-math.pi, -math.pi / 2, -math.pi, -np.inf, -np.inf, z_lo] + [-3.0] * nf + [-5.0] * K
    upper = [math.pi, math.pi / 2, math.pi, np.inf, np.inf, z_hi] + [3.0] * nf + [5.0] * K
    best = None
    for k, yaw0 in enumerate(YAW_STARTS):
        x0 = np.array([yaw0, 0.0, 0.0, tx, ty, z0] + [0.0] * nf + [0.0] * K)
        sol = least_squares(residual, x0, jac=jacobian, bounds=(lower, upper), x_scale="jac")
        if best is None or sol.cost < best.cost:
            best = sol
        yield k + 1, len(YAW_STARTS), make(best.x)
    return make(best.x)


def sample_temperature(options, target) -> float:
    """T = pixels of the fitting image / effective pixels (at least 1); 1 without effective pixels."""
    n = options.sample_effective_pixels
    if not n:
        return 1.0
    return max(1.0, target.shape[0] * target.shape[1] / float(n))


def sampling_proposal(window_of, start, lm_model, target_xy, o, with_expression, focal_reference=None):
    """The sampling phase's proposal and its adaptive parts: the fit's proposals without the light
    solver (a deterministic jump, not a reversible move), the shape's conditional (pCN) moves, pose
    moves that carry the shape along, adaptive-Metropolis blocks and the colour's prior pCN moves
    (:mod:`.adaptive`); the landmark and prior terms are then accepted as one stage."""
    frozen = {k for k, fitted in (("depth", o.adapt_distance), ("focal", o.with_focal_length)) if not fitted}
    dolly = LogDolly(prior=(math.log(focal_reference or start.camera.focal_length), FOCAL_LOG_SDEV))
    movable = o.adapt_distance and o.with_focal_length
    shape = ConditionalCoefficients("shape", landmark_conditional(lm_model, target_xy, o.lm_sdev))
    color = ConditionalCoefficients("color", prior_gaussian("color"))
    geometry, appearance = BlockProposal("geometry", start, frozen), BlockProposal("appearance", start)
    pose = BlockProposal("pose", start, frozen)
    fit_pose = pr.pose_proposal(window_of, o.adapt_distance, o.with_focal_length, o.reference_bugs)
    standard = pr.standard_proposal(window_of, None, o.adapt_distance, o.with_focal_length, with_expression,
                                    o.reference_bugs)
    mixture = pr.NamedMixture([(0.5, standard), (1.0, geometry), (1.0, appearance), (1.5, shape), (0.5, color),
                               (1.0, CarryCoefficients(fit_pose, "shape", shape)),
                               (2.0, CarryCoefficients(pose, "shape", shape, pose.name))]
                              + ([(1.0, CarryCoefficients(dolly, "shape", shape, dolly.name))] if movable else []), "sample")
    return mixture, [geometry, appearance, shape, color, pose] + ([dolly] if movable else [])


def _acceptance(stats, name, ok):
    s = stats.setdefault(name, [0, 0])
    s[0] += int(ok)
    s[1] += 1


def fit_steps(model, target_rgba, target_landmarks, init: RenderParameter, options: FitOptions = FitOptions(),
              transfer_model=None):
    """The fit as a generator of :class:`FitStep`; returns a :class:`FitResult`
    (shorthand for ``FitSetup(...).steps()``)."""
    return FitSetup(model, target_rgba, target_landmarks, options, transfer_model, init).steps()


def run_fit(setup: FitSetup):
    """The fit engine: a generator of :class:`FitStep` over ``setup``; returns a :class:`FitResult`."""
    o = setup.options
    target, work, renderer = setup.target, setup.work, setup.renderer
    names, target_xy, notes = setup.landmark_data
    lm_model = setup.landmark_model
    image_eval = ev.ImageEvaluator(target, o.pixel_sdev, o.reference_bugs)
    rng = np.random.default_rng(o.seed)
    p = setup.initial_parameters

    def log_lm(q):
        return ev.landmarks_log_value(lm_model.window(q), target_xy, o.lm_sdev)

    def log_prior(q):
        return ev.prior_log_value(q.momo.shape, q.momo.color, q.momo.expression)

    def log_image(q):
        pixels, rgb = renderer.face_pixels(q)
        return image_eval.log_value_fragments(pixels, rgb)

    def solver(q, n, r):
        return solve_light(renderer, q, target, n, r, robust=o.robust_light)

    def window_of(name):
        i = names.index(name) if name in names else None
        if i is not None:
            return lambda q: lm_model.window(q)[i]
        full = LandmarkModel(work, [name])
        return lambda q: full.window(q)[0]

    centre = [n for n in ("right.eye.corner_outer", "left.eye.corner_outer", "right.lips.corner", "left.lips.corner")
              if n in work.landmarks] or names[:4]
    stats = {}
    start = p

    # -- initialisation ------------------------------------------------------------------
    if o.with_pose_initialization:
        init_steps = pose_initialization_steps(lm_model, target_xy, p, o.with_focal_length, o.adapt_distance,
                                               o.lm_sdev)
        while True:
            try:
                k, n, q = next(init_steps)
            except StopIteration as stop:
                p = stop.value
                break
            yield FitStep("pose", k, n, "pose-init", True, math.nan, log_lm(q), log_prior(q), q, q, math.nan, stats)
        pose_prop = pr.pose_proposal(window_of, o.adapt_distance, o.with_focal_length, o.reference_bugs, centre)
        cur_lm = log_lm(p)
        best_lm, best_lm_p = cur_lm, p
        for i in range(o.landmark_iterations):
            q, ratio, name = pose_prop.propose(p, rng)
            new_lm = log_lm(q)
            ok = accept(new_lm, cur_lm, ratio, rng)
            _acceptance(stats, "lm:" + name, ok)
            if ok:
                p, cur_lm = q, new_lm
                if cur_lm > best_lm:
                    best_lm, best_lm_p = cur_lm, p
            yield FitStep("landmarks", i + 1, o.landmark_iterations, name, ok, math.nan, cur_lm, log_prior(p), p,
                          best_lm_p, math.nan, stats)
        p = best_lm_p
    if o.with_shl_optimizer:
        p = p.with_environment_map(solver(p, None, rng))

    # -- image chain -------------------------------------------------------------------------
    top = pr.standard_proposal(window_of, pr.SHSolver(solver) if o.with_shl_optimizer else None,
                               o.adapt_distance, o.with_focal_length, setup.n_expression > 0, o.reference_bugs)
    cur = (log_lm(p), log_prior(p), log_image(p))
    best, best_img = p, cur[2]
    best_post, best_post_val = p, sum(cur)
    yield FitStep("init", 0, o.iterations, "init", True, cur[2], cur[0], cur[1], p, best, best_img, stats)
    for i in range(o.iterations):
        q, ratio, name = top.propose(p, rng)
        ok = False
        new_lm = log_lm(q)
        if accept(new_lm, cur[0], ratio, rng):
            new_prior = log_prior(q)
            if accept(new_prior, cur[1], 0.0, rng):
                new_img = log_image(q)
                if accept(new_img, cur[2], 0.0, rng):
                    ok = True
                    p, cur = q, (new_lm, new_prior, new_img)
                    if new_img > best_img:
                        best, best_img = p, new_img
                    if sum(cur) > best_post_val:
                        best_post, best_post_val = p, sum(cur)
        _acceptance(stats, name, ok)
        yield FitStep("image", i + 1, o.iterations, name, ok, cur[2], cur[0], cur[1], p, best, best_img, stats)

    # -- posterior samples: the chain runs on with the image likelihood tempered -----------------
    samples = []
    if o.samples > 0:
        T = sample_temperature(o, target)
        total = o.sample_burn_in + o.samples * o.sample_every
        sample_stats = {}
        focal0 = start.camera.focal_length
        sampler, adaptive = sampling_proposal(window_of, p, lm_model, target_xy, o, setup.n_expression > 0, focal0)

        def log_prior_sampling(q):
            return log_prior(q) + focal_log_prior(q.camera.focal_length, focal0)
        cur = (cur[0], log_prior_sampling(p), cur[2])
        chain = tempered_chain(p, cur, [(log_lm, 1.0), (log_prior_sampling, 1.0), (log_image, T)], sampler, total,
                               o.sample_burn_in, rng, sample_stats, adaptive, stages=[(0, 1), (2,)])
        for j, name, ok, p, cur in chain:
            k = j - o.sample_burn_in
            if k > 0 and k % o.sample_every == 0:
                samples.append(Sample(p, cur[2], cur[0], cur[1], j))
            yield FitStep("sample", j, total, name, ok, cur[2], cur[0], cur[1], p, best, best_img, sample_stats)
        stats = {**stats, **{"sample:" + k: v for k, v in sample_stats.items()}}
    return FitResult(best, best_post, best_img, best_post_val, stats, start, names, notes, samples)


def fit(model, target_rgba, target_landmarks, init, options=FitOptions(), transfer_model=None, callback=None):
    """Run the fit to the end (``callback(step)`` on every step); the :class:`FitResult`."""
    return FitSetup(model, target_rgba, target_landmarks, options, transfer_model, init).run(callback)
