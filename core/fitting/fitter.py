"""The fit engine: one generator, :func:`fit_steps`, that :mod:`.run` steps for every caller.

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
import warnings
from dataclasses import dataclass, field

import numpy as np

from . import evaluators, proposals
from .adaptive import (BlockProposal, CarryCoefficients, ConditionalCoefficients, LogDolly, landmark_conditional,
                       prior_gaussian)
from .light_solver import solve_light
from ..render.params import RenderParameter
from .chain import mh_chain
from .landmark_model import LandmarkModel
from .pose_init import FOCAL_LOG_SDEV, focal_log_prior, pose_initialization_steps
from .setup import FitSetup

__all__ = ["FitStep", "FitResult", "Sample", "fit_steps"]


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


def fit_steps(setup: FitSetup):
    """The fit engine: a generator of :class:`FitStep` over ``setup``; returns a :class:`FitResult`.
    Drive it with :mod:`.run` (the CLI, the operator, the worker and the experiments do)."""
    for note in setup.notes + setup.landmark_data[2]:
        warnings.warn(note)
    o = setup.options
    target, work, renderer = setup.target, setup.work, setup.renderer
    names, target_xy, notes = setup.landmark_data
    lm_model = setup.landmark_model
    image_eval = evaluators.ImageEvaluator(target, o.pixel_sdev, o.reference_bugs)
    rng = np.random.default_rng(o.seed)
    p = setup.initial_parameters

    def log_lm(q):
        return evaluators.landmarks_log_value(lm_model.window(q), target_xy, o.lm_sdev)

    def log_prior(q):
        return evaluators.prior_log_value(q.momo.shape, q.momo.color, q.momo.expression)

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

    # -- initialisation: pose least squares, then the landmark chain ------------------------------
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
        pose_prop = proposals.pose_proposal(window_of, o.adapt_distance, o.with_focal_length, o.reference_bugs, centre)
        best_lm, best_lm_p = log_lm(p), p
        chain = mh_chain(p, (best_lm,), [(log_lm, 1.0)], pose_prop, o.landmark_iterations, 0, rng, stats,
                         stat_prefix="lm:")
        for i, name, ok, p, (cur_lm,) in chain:
            if ok and cur_lm > best_lm:
                best_lm, best_lm_p = cur_lm, p
            yield FitStep("landmarks", i, o.landmark_iterations, name, ok, math.nan, cur_lm, log_prior(p), p,
                          best_lm_p, math.nan, stats)
        p = best_lm_p
    if o.with_shl_optimizer:
        p = p.with_environment_map(solver(p, None, rng))

    # -- image chain: landmarks → prior → image --------------------------------------------------
    top = proposals.standard_proposal(window_of, proposals.SHSolver(solver) if o.with_shl_optimizer else None,
                                      o.adapt_distance, o.with_focal_length, setup.n_expression > 0, o.reference_bugs)
    cur = (log_lm(p), log_prior(p), log_image(p))
    best, best_img = p, cur[2]
    best_post, best_post_val = p, sum(cur)
    yield FitStep("init", 0, o.iterations, "init", True, cur[2], cur[0], cur[1], p, best, best_img, stats)
    chain = mh_chain(p, cur, [(log_lm, 1.0), (log_prior, 1.0), (log_image, 1.0)], top, o.iterations, 0, rng, stats)
    for i, name, ok, p, cur in chain:
        if ok:
            if cur[2] > best_img:
                best, best_img = p, cur[2]
            if sum(cur) > best_post_val:
                best_post, best_post_val = p, sum(cur)
        yield FitStep("image", i, o.iterations, name, ok, cur[2], cur[0], cur[1], p, best, best_img, stats)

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
        chain = mh_chain(p, cur, [(log_lm, 1.0), (log_prior_sampling, 1.0), (log_image, T)], sampler, total,
                         o.sample_burn_in, rng, sample_stats, adaptive, stages=[(0, 1), (2,)])
        for j, name, ok, p, cur in chain:
            k = j - o.sample_burn_in
            if k > 0 and k % o.sample_every == 0:
                samples.append(Sample(p, cur[2], cur[0], cur[1], j))
            yield FitStep("sample", j, total, name, ok, cur[2], cur[0], cur[1], p, best, best_img, sample_stats)
        stats = {**stats, **{"sample:" + k: v for k, v in sample_stats.items()}}
    return FitResult(best, best_post, best_img, best_post_val, stats, start, names, notes, samples)
