"""The fit engine: one generator, :func:`fit_steps`, over a problem of one photo or of several
(:mod:`core.fitting.problem.photos`), that :mod:`core.fitting.running.run` steps for every caller.

The stages (scalismo-faces' standard fit, the tutorial's ``PRTFitter``), written once:

1. Landmarks (with ``options.with_pose_initialization``; :mod:`.landmarks`): per photo a
   deterministic landmark least-squares estimate of rotation, translation (and focal length)
   jointly with the shape under its N(0, 1) prior, from several yaw starts, then the reference's
   landmark-only MH chain. Several photos: each its own random stream, then one shape from all
   photos' landmarks (the identity's start).
2. Light (with ``options.with_shl_optimizer``): each photo's least-squares SH light; with
   ``options.exposure_prior`` then moved along the albedo–light ridge to where the priors put it
   (:mod:`core.fitting.problem.exposure`: a dark skin is not a pale albedo under a dim light).
   With ``options.segmentation`` each photo is then segmented into face and what no model
   explains (:mod:`core.fitting.problem.segmentation`), the light solved again on the face's
   pixels, and from here on the image term is weighed by the segmentation — re-segmented every
   ``SEGMENT_EVERY`` chain iterations and once more for the result (``FitResult.segmentations``).
3. Mode (with ``options.mode_finder``; :mod:`.mode_search`): Levenberg–Marquardt on the log
   posterior from the problem's starts (with ``options.mode_finder_coarse``: at half size first,
   then at full size from the best coarse mode; :mod:`core.fitting.problem.coarse`), then
   sharpened. Deterministic (no random numbers): with
   it off, the chain is exactly the reference's, draw for draw.
4. The image chain: proposals filtered by landmarks → prior → image likelihood (each an MH
   accept/reject; a rejection keeps the current state). Several photos: each iteration moves
   one photo, or the identity in all; ``options.chain_iterations`` counts per photo.
5. Polish (with the mode finder): the mode finder again from the chain's best state by posterior.
6. The result rule: the best by image likelihood and the best by posterior, among the chain's
   states and the polish; where the search was sharpened, the states the sharpened likelihood
   prefers among the mode, the chain's bests and the polish (at the fit's σ the chain can drift
   along the flat posterior). With the exposure prior each best is moved along the albedo–light
   ridge as in 2 (the image cannot choose there; the chain's bests drift along it), then its tint
   (the light's colour against the albedo's) to where the posterior is highest.
7. Samples (with ``options.samples``): the chain run on with the image log-likelihood tempered
   (:meth:`~core.fitting.problem.photos.OnePhoto.sampling_plan`); after a burn-in (the step
   sizes adapt) every k-th state is kept (the fit's best is unchanged).

Every step yields a :class:`.results.FitStep`; the generator's return value is a
:class:`.results.FitResult`. Closing the generator early is allowed (the caller keeps the last
step's best). Same seed and inputs give an identical trace.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..mcmc.chain import mh_chain
from ..mcmc.proposals import moves_geometry
from ..mode.levenberg_marquardt import tempered_objective
from ..problem.image_evidence import EVIDENCE_EVERY
from ..problem.exposure import prior_best_on_ridge, tint_best_on_ridge
from ..problem.photos import problem_of
from .landmarks import landmark_stages
from .mode_search import coarse_to_fine, mode_search
from .results import FitResult, FitStep, Sample

SEGMENT_EVERY = 1000      # image-chain iterations (per photo) between segmentations (options.segmentation)


@dataclass
class Bests:
    """The image chain's bests: by image likelihood and by posterior, with their values; ``score``
    the objective the best by posterior is chosen by (:class:`Objective`; its log posterior
    where T is 1)."""
    image: object
    log_image: float
    posterior: object
    log_posterior: float
    score: float

    def offer(self, q, values, score=None):
        """Keep ``q`` (log values (landmarks, prior, image); ``score`` its objective, default
        their sum) where it is better."""
        score = sum(values) if score is None else score
        if values[2] > self.log_image:
            self.image, self.log_image = q, values[2]
        if score > self.score:
            self.posterior, self.log_posterior, self.score = q, sum(values), score

    @staticmethod
    def of(problem, image, posterior, objective=None) -> "Bests":
        """The bests ``image`` and ``posterior`` with their values under ``problem`` (and ``objective``)."""
        v = _values(problem, posterior)
        return Bests(image, problem.log_image(image), posterior, sum(v),
                     sum(v) if objective is None else objective(posterior, v))


@dataclass(frozen=True)
class Objective:
    """The image chain's objective at the image term's temperature ``T`` for the geometry
    (:mod:`core.fitting.problem.image_evidence`): J = landmarks + geometry prior + (image +
    appearance prior) / T; the log posterior itself where T is 1."""
    problem: object
    T: float = 1.0

    def image_temperature(self, name: str) -> float:
        """The image term's temperature for the move ``name``: T for the geometry's, 1 for the appearance's."""
        return self.T if moves_geometry(name) else 1.0

    def __call__(self, q, values) -> float:
        return tempered_objective(values, lambda: self.problem.log_appearance_prior(q), self.T)


def fit_steps(setup):
    """The fit engine: a generator of :class:`.results.FitStep` over ``setup`` (a FitSetup, a
    list of them — photos of one person —, or a problem); returns a :class:`.results.FitResult`.
    Drive it with :mod:`core.fitting.running.run` (the CLI, the operator, the worker and the
    experiments do)."""
    problem = problem_of(setup)
    for note in problem.notes:
        warnings.warn(note)
    o = problem.options
    rng = np.random.default_rng(o.seed)
    stats = {}
    start = problem.initial_state
    states, poses = problem.photo_states(start), None
    if o.with_pose_initialization:
        states, poses = yield from landmark_stages(problem, states, rng, stats)
    state = problem.after_landmarks(states)
    if o.with_shl_optimizer:
        state = problem.state_of([q.with_environment_map(photo.terms.solve_light(q, None, rng))
                                  for photo, q in zip(problem.photos, problem.photo_states(state))])
        if o.exposure_prior:
            state, _ = prior_best_on_ridge(problem, state)
    if o.segmentation:
        problem, state = segmented_with_light(problem, state, rng)
    judge = problem
    reference = state           # the landmark stage's camera: the mode finder's focal prior is centred there
    if o.mode_finder:
        state, judge = yield from coarse_to_fine(problem, problem.mode_starts(state, poses), stats, reference)
    mode = state
    state, values, bests, problem, objective = yield from image_chain(problem, state, rng, stats)
    candidates = [mode, bests.image, bests.posterior]
    if o.mode_finder and o.chain_iterations > 0:
        polished, polish_judge = yield from mode_search(problem, [bests.posterior], stats, "polish",
                                                        (bests.image, bests.log_image), temperature=objective.T,
                                                        reference=reference)
        candidates.append(polished)
        if polish_judge.pixel_sdev < judge.pixel_sdev:
            judge = polish_judge
        if judge is problem:
            v = _values(problem, polished)
            bests.offer(polished, v, objective(polished, v))
    if judge is not problem:
        bests = sharpened_bests(problem, judge, candidates)
    if o.exposure_prior and (o.chain_iterations > 0 or o.mode_finder):   # along the albedo–light ridge the
        # image cannot choose: the priors do (after a fit; zero iterations leave the start as it is)
        image, post = (on_ridge(problem, q) for q in (bests.image, bests.posterior))
        bests = Bests.of(problem, image, post)
    samples = []
    if o.samples > 0:
        samples, sample_stats = yield from sampling(problem, state, values, start, bests, rng)
        stats = {**stats, **{"sample:" + k: v for k, v in sample_stats.items()}}
    segmentations = problem.segmented(bests.image).segmentations if o.segmentation else []
    return FitResult(bests.image, bests.posterior, bests.log_image, bests.log_posterior, stats, start,
                     problem.landmark_names, problem.landmark_notes, samples, problem.inconsistent(bests.image),
                     segmentations, objective.T)


def on_ridge(problem, state):
    """``state`` moved along the albedo–light ridge to where the priors put it, then its tint to
    where the posterior does (:mod:`core.fitting.problem.exposure`): for the result (the geometry
    fitted, only the colours' split changes; at the start the tint's move changed the search's path
    — on the likeness set one render 2.17 → 7.73 mm)."""
    return tint_best_on_ridge(problem, prior_best_on_ridge(problem, state)[0])[0]


def segmented_with_light(problem, state, rng):
    """The problem segmented at ``state`` (:mod:`core.fitting.problem.segmentation`) and the state
    with each photo's light solved again on the pixels labelled face."""
    problem = problem.segmented(state)
    if problem.options.with_shl_optimizer:
        state = problem.state_of([q.with_environment_map(photo.terms.solve_light(q, None, rng))
                                  for photo, q in zip(problem.photos, problem.photo_states(state))])
    return problem, state


def sharpened_bests(problem, judge, candidates) -> Bests:
    """The result where the search was sharpened: the candidates the sharpened likelihood
    (``judge``) prefers by image likelihood and by posterior, with their values at the fit's σ."""
    best = max(candidates, key=judge.log_image)
    best_post = max(candidates, key=lambda q: judge.log_lm(q) + judge.log_prior(q) + judge.log_image(q))
    return Bests.of(problem, best, best_post)


def image_chain(problem, p, rng, stats):
    """The image chain (landmarks → prior → image), ``options.chain_iterations`` per photo;
    returns its last state, that state's log values, the chain's bests, the problem and the last
    :class:`Objective` (its T 1 without ``options.image_evidence``; with it the bests by posterior
    are by the objective, their ``log_posterior`` the posterior's) (with
    ``options.segmentation`` segmented again every ``SEGMENT_EVERY`` iterations per photo at the
    chain's best by posterior; the bests are then judged by the new likelihood)."""
    o = problem.options
    total = o.chain_iterations * len(problem)
    cadence = ([SEGMENT_EVERY] if o.segmentation else []) + ([EVIDENCE_EVERY] if o.image_evidence else [])
    every = min(cadence) * len(problem) if cadence else max(total, 1)
    objective = Objective(problem, problem.evidence_temperature(p) if o.image_evidence else 1.0)
    cur = _values(problem, p)
    bests = Bests(p, cur[2], p, sum(cur), objective(p, cur))
    yield FitStep("init", 0, total, "init", True, cur[2], cur[0], cur[1], p, p, cur[2], stats)
    done = 0
    while done < total:
        n = min(every, total - done)
        chain = mh_chain(p, cur, [(problem.log_lm, 1.0), (problem.log_prior, 1.0),
                                  (problem.log_image, objective.image_temperature if objective.T != 1.0 else 1.0)],
                         problem.chain_proposal(), n, 0, rng, stats)
        for i, name, ok, p, cur in chain:
            if ok:
                bests.offer(p, cur, objective(p, cur))
            yield FitStep("image", done + i, total, name, ok, cur[2], cur[0], cur[1], p, bests.image,
                          bests.log_image, stats)
        done += n
        if done < total:
            if o.segmentation and done % (SEGMENT_EVERY * len(problem)) == 0:
                problem = problem.segmented(bests.posterior)
            if o.image_evidence:
                objective = Objective(problem, problem.evidence_temperature(bests.posterior))
            cur = _values(problem, p)
            bests = Bests.of(problem, bests.image, bests.posterior, objective)
            bests.offer(p, cur, objective(p, cur))
    return p, cur, bests, problem, objective


def _values(problem, q):
    """(log landmarks, log prior, log image) of ``q``."""
    return problem.log_lm(q), problem.log_prior(q), problem.log_image(q)


def sampling(problem, p, values, start, bests, rng):
    """The chain run on from ``p`` (its image-chain values ``values``) with the problem's sampling
    plan: burn-in, then every ``sample_every``-th state kept; returns (samples, acceptance counts)."""
    o = problem.options
    total = o.sample_burn_in + o.samples * o.sample_every
    stats, samples = {}, []
    plan = problem.sampling_plan(p, values, start)
    chain = mh_chain(p, plan.values, plan.terms, plan.proposal, total, o.sample_burn_in, rng, stats, plan.adaptive,
                     stages=[(0, 1), (2,)])
    for j, name, ok, p, cur in chain:
        log_image = plan.log_image(p, cur)
        k = j - o.sample_burn_in
        if k > 0 and k % o.sample_every == 0:
            samples.append(Sample(p, log_image, cur[0], cur[1], j))
        yield FitStep("sample", j, total, name, ok, log_image, cur[0], cur[1], p, bests.image, bests.log_image, stats)
    return samples, stats


__all__ = ["Bests", "fit_steps", "image_chain", "sampling", "sharpened_bests"]
