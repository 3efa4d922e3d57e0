"""The fit engine: one generator, :func:`fit_steps`, that :mod:`.run` steps for every caller.

Pipeline (scalismo-faces' standard fit, the tutorial's ``PRTFitter``):

1. Target landmarks: visible ones whose names the model knows (others are skipped with a
   warning; fewer than 4 is an error). The init is fitted to the target's image size.
2. With pose initialisation: a deterministic landmark least-squares estimate of rotation,
   translation (and focal length) jointly with the shape coefficients under their N(0, 1)
   prior (the reference starts from the mean face), tried from several yaw starts, then the
   reference's landmark-only MH chain (pose proposals against the landmark likelihood).
3. With the SH light optimiser: a one-off least-squares light.
3b. With the mode finder (``options.mode_finder``): Levenberg–Marquardt on the log posterior
   (:mod:`.mode_finder`) from one or more starts; the image chain starts at the mode of the
   highest posterior. Deterministic (no random numbers): with it off, the chain is exactly the
   reference's, draw for draw. After the chain it polishes the chain's best state the same way.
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
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..problem import evaluators
from ..mcmc import proposals
from ..mcmc.adaptive import (BlockProposal, CarryCoefficients, ConditionalCoefficients, LogDolly, landmark_conditional,
                       prior_gaussian)
from ..problem.light_solver import solve_light
from ...render.params import RenderParameter
from ..mcmc.chain import mh_chain
from ..problem.landmark_model import LandmarkModel
from ..mode.mode_finder import ModeFinder, blocks_of
from ...model.priors import FOCAL_LOG_SDEV, focal_log_prior
from .pose_init import pose_initialization_steps
from ..problem.setup import FitSetup
from ...steps import mapped

SHARPEN_RATIO = 0.7      # sharpen while the mode's residual σ̂ is below this × the σ searched with
SHARPEN_FLOOR = 0.004    # σ̂ at least about one 8-bit step (1/255): residuals below are quantisation
SHARPEN_STAGES = 4       # at most this many sharpened searches

__all__ = ["FitStep", "FitResult", "Sample", "fit_steps", "landmark_initialisation"]


@dataclass
class FitStep:
    """One step of the fit, as yielded by the engine.

    ``phase``: "pose" (the deterministic pose initialisation, one step per yaw start: not an
    MH step), "landmarks" (the landmark-only chain after the pose initialisation), "mode" (the
    mode finder: one step per Levenberg–Marquardt iteration, counted over its starts), "sharpen"
    (its sharpened searches, :func:`_sharpen`), "init"
    (once, the start of the image chain, iteration 0), "image" (the image chain), "polish" (with
    the mode finder: its steps from the image chain's best state by posterior) or "sample"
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
    fit_pose = proposals.pose_proposal(window_of, o.adapt_distance, o.with_focal_length, o.reference_bugs)
    standard = proposals.standard_proposal(window_of, None, o.adapt_distance, o.with_focal_length, with_expression,
                                           o.reference_bugs)
    mixture = proposals.NamedMixture([(0.5, standard), (1.0, geometry), (1.0, appearance), (1.5, shape), (0.5, color),
                                      (1.0, CarryCoefficients(fit_pose, "shape", shape)),
                                      (2.0, CarryCoefficients(pose, "shape", shape, pose.name))]
                                     + ([(1.0, CarryCoefficients(dolly, "shape", shape, dolly.name))] if movable else []), "sample")
    return mixture, [geometry, appearance, shape, color, pose] + ([dolly] if movable else [])


class FitTerms:
    """The fit's log terms (natural logs) and landmark windows over one setup: landmarks
    (σ = ``lm_sdev`` px), the N(0, 1) coefficient prior, the image likelihood, the SH light solver."""

    def __init__(self, setup: FitSetup, pixel_sdev: float | None = None, broad_sdev: float | None = None):
        o = setup.options
        self.setup, self.options = setup, o
        self.names, self.target_xy, self.notes = setup.landmark_data
        self.lm_model = setup.landmark_model
        self.pixel_sdev = float(pixel_sdev or o.pixel_sdev)
        self._image = evaluators.ImageEvaluator(setup.target, self.pixel_sdev, o.reference_bugs, broad_sdev)

    def sharpened(self, pixel_sdev: float) -> "FitTerms":
        """The same terms with the image likelihood's σ ``pixel_sdev`` for the pixels explained to
        about that, the fit's σ for the rest (:class:`.evaluators.ImageEvaluator` ``broad_sigma``;
        the mode finder's sharpening)."""
        return FitTerms(self.setup, pixel_sdev, self.options.pixel_sdev)

    @property
    def image_evaluator(self) -> evaluators.ImageEvaluator:
        """The image likelihood's evaluator (per-pixel background, Gaussian normaliser, σ)."""
        return self._image

    def log_lm(self, q):
        return evaluators.landmarks_log_value(self.lm_model.window(q), self.target_xy, self.options.lm_sdev)

    def log_prior(self, q):
        e = self.setup.work.expression
        return evaluators.prior_log_value(q.momo.shape, q.momo.color, q.momo.expression,
                                          e is not None and e.is_blendshapes)

    def log_image(self, q):
        pixels, rgb = self.setup.renderer.face_pixels(q)
        return self._image.log_value_fragments(pixels, rgb)

    def solve_light(self, q, n, rng):
        return solve_light(self.setup.renderer, q, self.setup.target, n, rng, robust=self.options.robust_light)

    def window_of(self, name):
        """q → the window position of landmark ``name`` (a target landmark's, or any the model has)."""
        if name in self.names:
            i = self.names.index(name)
            return lambda q: self.lm_model.window(q)[i]
        full = LandmarkModel(self.setup.work, [name])
        return lambda q: full.window(q)[0]


def fit_steps(setup: FitSetup):
    """The fit engine: a generator of :class:`FitStep` over ``setup``; returns a :class:`FitResult`.
    Drive it with :mod:`.run` (the CLI, the operator, the worker and the experiments do)."""
    for note in setup.notes + setup.landmark_data[2]:
        warnings.warn(note)
    o = setup.options
    terms = FitTerms(setup)
    rng = np.random.default_rng(o.seed)
    stats = {}
    start = setup.initial_parameters
    p = starts = start
    if o.with_pose_initialization:
        p, pose_p = yield from landmark_initialisation(terms, p, rng, stats)
        starts = [p, pose_p]
    if o.with_shl_optimizer:
        p = p.with_environment_map(terms.solve_light(p, None, rng))
    judge = terms
    if o.mode_finder:
        p, judge = yield from _mode_search(terms, _mode_starts(terms, p, starts), stats)
    mode = p
    p, cur, best, best_img, best_post, best_post_val = yield from _image_chain(terms, p, rng, stats)
    if o.mode_finder and o.chain_iterations > 0:
        polished, polish_judge = yield from _mode_search(terms, [best_post], stats, "polish", (best, best_img))
        if polish_judge.pixel_sdev < judge.pixel_sdev:
            judge = polish_judge
        if judge is terms:
            values = (terms.log_lm(polished), terms.log_prior(polished), terms.log_image(polished))
            if sum(values) > best_post_val:
                best_post, best_post_val = polished, sum(values)
            if values[2] > best_img:
                best, best_img = polished, values[2]
    if judge is not terms:
        # sharpened: the result is the state the sharpened likelihood prefers among the mode, the
        # chain's best and the polish (at the fit's σ the chain can drift along the flat posterior)
        candidates = [mode, best, best_post] + ([polished] if o.chain_iterations > 0 else [])
        best = max(candidates, key=judge.log_image)
        best_post = max(candidates, key=lambda q: judge.log_lm(q) + judge.log_prior(q) + judge.log_image(q))
        best_img = terms.log_image(best)
        best_post_val = terms.log_lm(best_post) + terms.log_prior(best_post) + terms.log_image(best_post)
    samples = []
    if o.samples > 0:
        samples, sample_stats = yield from _sampling(terms, p, cur, start, best, best_img, rng)
        stats = {**stats, **{"sample:" + k: v for k, v in sample_stats.items()}}
    return FitResult(best, best_post, best_img, best_post_val, stats, start, terms.names, terms.notes, samples)


def landmark_initialisation(terms: FitTerms, p, rng, stats):
    """Pose initialisation from the landmarks, then the landmark chain; returns the best state
    by landmark likelihood."""
    o = terms.options
    init_steps = pose_initialization_steps(terms.lm_model, terms.target_xy, p, o.with_focal_length,
                                           o.adapt_distance, o.lm_sdev)
    while True:
        try:
            k, n, q = next(init_steps)
        except StopIteration as stop:
            p = pose_p = stop.value
            break
        yield FitStep("pose", k, n, "pose-init", True, math.nan, terms.log_lm(q), terms.log_prior(q), q, q,
                      math.nan, stats)
    landmarks = terms.setup.work.landmarks
    centre = [n for n in ("right.eye.corner_outer", "left.eye.corner_outer", "right.lips.corner", "left.lips.corner")
              if n in landmarks] or terms.names[:4]
    pose_prop = proposals.pose_proposal(terms.window_of, o.adapt_distance, o.with_focal_length, o.reference_bugs,
                                        centre)
    best_lm, best_lm_p = terms.log_lm(p), p
    chain = mh_chain(p, (best_lm,), [(terms.log_lm, 1.0)], pose_prop, o.landmark_iterations, 0, rng, stats,
                     stat_prefix="lm:")
    for i, name, ok, p, (cur_lm,) in chain:
        if ok and cur_lm > best_lm:
            best_lm, best_lm_p = cur_lm, p
        yield FitStep("landmarks", i, o.landmark_iterations, name, ok, math.nan, cur_lm, terms.log_prior(p), p,
                      best_lm_p, math.nan, stats)
    return best_lm_p, pose_p


def _mode_starts(terms: FitTerms, p, starts):
    """The mode finder's starts (``options.mode_finder_starts`` of them): ``p`` (the landmark
    chain's best, lit), the pose initialisation's state with ``p``'s light, then ``p`` moved along
    the perspective ridge (distance and focal length × 0.8, × 1.25: the ambiguity landmarks
    leave; where both are fitted); one start without a pose initialisation."""
    n = terms.options.mode_finder_starts
    if not isinstance(starts, list):
        return [p]
    o = terms.options
    out = [p, starts[1].with_environment_map(p.environment_map)]
    if o.adapt_distance and o.with_focal_length:     # the ridge only where both are fitted
        out += [_along_ridge(p, 0.8), _along_ridge(p, 1.25)]
    out = out[:n]
    return [q for k, q in enumerate(out) if q not in out[:k]]      # the landmark chain may not have moved


def _along_ridge(p, factor):
    """``p`` moved along the perspective ridge: the distance × ``factor``, the focal length
    alike (the face keeps its size in the image)."""
    d = p.view.translation[2] - p.pose.translation[2]
    t = list(p.pose.translation)
    t[2] = p.view.translation[2] - d * factor
    return p.with_pose(p.pose.with_translation(t)).with_camera(
        p.camera.copy_with(focal_length=p.camera.focal_length * factor))


def _mode_search(terms: FitTerms, starts, stats, phase="mode", image_best=None):
    """The mode finder (:mod:`.mode_finder`) from each start; returns the mode of the highest
    log posterior. Its steps are FitSteps of phase ``phase`` ("mode" before the image chain,
    "polish" from the chain's best after it), counted over all starts. Their ``best``: the best
    mode so far by posterior — or, given ``image_best`` (state, log image), the better of the two
    by image likelihood (the fit's best as the chain counts it).

    With ``options.mode_finder_sharpen`` the search is then sharpened (:func:`_sharpen`). Returns
    (the mode, the terms it was last searched with: ``terms``, or sharpened ones).""" 
    o = terms.options
    finder = ModeFinder(terms, o.mode_finder_iterations)
    sharpen = o.mode_finder_sharpen
    total = len(starts) * o.mode_finder_iterations
    best, best_val, best_image = None, -math.inf, -math.inf
    key = f"mode:{phase}"
    for k, start in enumerate(starts):
        steps = finder.steps(start, blocks_of(terms.setup, start))
        while True:
            try:
                step = next(steps)
            except StopIteration as stop:
                mode, vals = stop.value
                break
            count_acceptance(stats, key, step.accepted)
            shown = (step.params, step.log_image) if step.log_posterior > best_val else (best, best_image)
            if image_best is not None and image_best[1] >= shown[1]:
                shown = image_best
            yield FitStep(phase, k * o.mode_finder_iterations + step.iteration, total, key, step.accepted,
                          step.log_image, step.log_landmarks, step.log_prior, step.params, shown[0], shown[1], stats)
        if sum(vals) > best_val:
            best, best_val, best_image = mode, sum(vals), vals[2]
    judge = terms
    if sharpen and best is not None:
        best, judge = yield from _sharpen(terms, best, stats, key, phase)
    return best, judge


def count_acceptance(stats, key, accepted):
    """Count one tried step of ``key`` in ``stats`` (name → [accepted, tried])."""
    acc, tried = stats.get(key, (0, 0))
    stats[key] = [acc + int(accepted), tried + 1]


def residual_sdev(terms: FitTerms, p) -> float:
    """The RMS colour residual of ``p``'s rendering against the target over its face pixels, per
    channel (colour values in [0, 1]); inf when nothing is rendered."""
    pixels, rgb = terms.setup.renderer.face_pixels(p)
    if pixels.size == 0:
        return math.inf
    d = rgb - terms.image_evaluator.target[pixels].T
    return float(np.sqrt(np.mean(d * d)))


def _sharpen(terms: FitTerms, p, stats, key, phase):
    """The mode finder again from the mode ``p`` with the image likelihood's σ set to the mode's own
    residual σ̂ (:func:`residual_sdev`, at least ``SHARPEN_FLOOR``), repeated while σ̂ is below
    ``SHARPEN_RATIO`` × the σ searched with (at most ``SHARPEN_STAGES`` times); returns the last mode
    and the terms of its σ. Its steps: phase "sharpen" after the search before the chain, "polish"
    after the polish's, counted over the stages.

    Why: at the fit's σ (0.043 by default) a pixel's face-against-background term is worth about
    a nat, so where the photo is explained to a few hundredths the posterior is nearly flat along
    shape, distance and focal length together, and its staircase of outline pixels stops the
    search millimetres from the shape that explains the photo best (bench/mode_finder.py). A σ that
    matches how well the photo is explained makes those differences count. Where it is not
    explained that well (a real photo: σ̂ of 0.05–0.2) nothing changes. The chain and the samples
    keep the fit's σ; the fit's result is then the state the sharpened likelihood prefers
    (:func:`fit_steps`). The steps' log values are the fit's own (at its σ)."""
    o = terms.options
    sharp = terms
    n = o.mode_finder_iterations
    phase = "sharpen" if phase == "mode" else phase      # the polish's sharpening stays "polish"
    for stage in range(SHARPEN_STAGES):
        s_hat = max(residual_sdev(terms, p), SHARPEN_FLOOR)
        if not s_hat < SHARPEN_RATIO * sharp.pixel_sdev:
            break
        sharp = terms.sharpened(s_hat)

        def fit_step(step, first=stage * n):
            count_acceptance(stats, key, step.accepted)
            li = terms.log_image(step.params)
            return FitStep(phase, first + step.iteration, SHARPEN_STAGES * n, key, step.accepted, li,
                           step.log_landmarks, step.log_prior, step.params, step.params, li, stats)
        p = (yield from mapped(ModeFinder(sharp, n).steps(p, blocks_of(terms.setup, p)), fit_step))[0]
    return p, sharp


def _image_chain(terms: FitTerms, p, rng, stats):
    """The image chain (landmarks → prior → image); returns its last state and values, the best
    by image likelihood and the best by posterior."""
    o = terms.options
    top = proposals.standard_proposal(terms.window_of,
                                      proposals.SHSolver(terms.solve_light) if o.with_shl_optimizer else None,
                                      o.adapt_distance, o.with_focal_length, terms.setup.expression_kind,
                                      o.reference_bugs)
    cur = (terms.log_lm(p), terms.log_prior(p), terms.log_image(p))
    best, best_img = p, cur[2]
    best_post, best_post_val = p, sum(cur)
    yield FitStep("init", 0, o.chain_iterations, "init", True, cur[2], cur[0], cur[1], p, best, best_img, stats)
    chain = mh_chain(p, cur, [(terms.log_lm, 1.0), (terms.log_prior, 1.0), (terms.log_image, 1.0)], top,
                     o.chain_iterations, 0, rng, stats)
    for i, name, ok, p, cur in chain:
        if ok:
            if cur[2] > best_img:
                best, best_img = p, cur[2]
            if sum(cur) > best_post_val:
                best_post, best_post_val = p, sum(cur)
        yield FitStep("image", i, o.chain_iterations, name, ok, cur[2], cur[0], cur[1], p, best, best_img, stats)
    return p, cur, best, best_img, best_post, best_post_val


def _sampling(terms: FitTerms, p, cur, start, best, best_img, rng):
    """The chain run on with the image likelihood tempered (and the focal length's prior):
    burn-in, then every ``sample_every``-th state kept; returns (samples, acceptance counts)."""
    o = terms.options
    T = sample_temperature(o, terms.setup.target)
    total = o.sample_burn_in + o.samples * o.sample_every
    sample_stats, samples = {}, []
    focal0 = start.camera.focal_length
    sampler, adaptive = sampling_proposal(terms.window_of, p, terms.lm_model, terms.target_xy, o,
                                          terms.setup.expression_kind, focal0)

    def log_prior_sampling(q):
        return terms.log_prior(q) + focal_log_prior(q.camera.focal_length, focal0)
    cur = (cur[0], log_prior_sampling(p), cur[2])
    chain = mh_chain(p, cur, [(terms.log_lm, 1.0), (log_prior_sampling, 1.0), (terms.log_image, T)], sampler, total,
                     o.sample_burn_in, rng, sample_stats, adaptive, stages=[(0, 1), (2,)])
    for j, name, ok, p, cur in chain:
        k = j - o.sample_burn_in
        if k > 0 and k % o.sample_every == 0:
            samples.append(Sample(p, cur[2], cur[0], cur[1], j))
        yield FitStep("sample", j, total, name, ok, cur[2], cur[0], cur[1], p, best, best_img, sample_stats)
    return samples, sample_stats
