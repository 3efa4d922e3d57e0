"""Several photos of one person fitted jointly: one identity, each photo its own view.

The state is a tuple of render parameters, one per photo (of its fitting image), whose shape and
colour coefficients are always equal — the identity; each photo has its own pose, camera (focal
length, principal point, distance), SH light, colour transform and expression. The posterior is

    Σ_photos [log landmarks_i + log image_i + log prior(expression_i)] + log prior(shape, colour)

(natural logs; the identity's prior counted once). Pipeline:

1. Per photo, the single fit's landmark stage: pose initialisation and the landmark chain
   (:func:`.fitter.landmark_initialisation`, each photo with its own random stream), from which the
   identity starts as the mean of the photos' shape estimates; then each photo's light by the
   least-squares solver.
2. The joint image chain (:func:`.chain.mh_chain`, landmarks → prior → image): each iteration
   picks a photo uniformly and draws the single fit's proposal on its state. A move of the
   identity (a shape or colour proposal) is carried to every photo and evaluated on all of
   them; any other move changes that photo alone, and the other photos' terms come from a cache,
   so it costs one render. ``options.chain_iterations`` counts per photo: the chain runs
   N × as many iterations, so each photo gets as many moves of its own as a single fit.

With one photo use the single fit (:func:`.fitter.fit_steps`): the same seed gives the same fit.
With ``options.mode_finder`` the joint mode finder (:mod:`.joint_mode`) runs before the chain, on
the joint least-squares system, and polishes the chain's best after it (kept if its image
likelihood is higher), as in the single fit. With ``options.samples`` the chain runs on as the single fit's
sampling phase, each photo's image term at its own temperature: samples of the joint posterior.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..problem import evaluators
from ..mcmc import proposals
from ..mcmc.chain import mh_chain
from .fitter import (SHARPEN_FLOOR, SHARPEN_RATIO, SHARPEN_STAGES, FitStep, FitTerms, count_acceptance,
                     landmark_initialisation, residual_sdev)
from ...steps import mapped
from ..mode.joint_mode import JointModeFinder
from ...model.priors import FOCAL_LOG_SDEV

# a photo whose landmark error after the fit is this many times the others' median (and more
# than INCONSISTENT_MIN_PX) is named: its landmarks cannot be explained with the others' identity
INCONSISTENT_FACTOR, INCONSISTENT_MIN_PX = 3.0, 5.0


@dataclass(frozen=True)
class JointSetup:
    """The photos' setups: one model, one set of options, each its own target and landmarks."""
    setups: tuple

    def __post_init__(self):
        setups = tuple(self.setups)
        if len(setups) < 2:
            raise ValueError("a joint fit needs at least two photos (one photo: the single fit)")
        first = setups[0]
        for s in setups[1:]:
            if s.model is not first.model or s.transfer_model is not first.transfer_model:
                raise ValueError("the photos of a joint fit share one model (and transfer model)")
            if s.options != first.options:
                raise ValueError("the photos of a joint fit share one set of fit options")
        object.__setattr__(self, "setups", setups)

    @property
    def options(self):
        return self.setups[0].options

    def __len__(self):
        return len(self.setups)


class _Cached:
    """One photo's log term, remembered for the last few states it was asked about (states are
    immutable: an unchanged photo keeps its state object)."""

    def __init__(self, fn, keep: int = 4):
        self.fn, self.keep, self.memo = fn, keep, []

    def __call__(self, q):
        for obj, value in self.memo:
            if obj is q:
                return value
        value = self.fn(q)
        self.memo = [(q, value)] + self.memo[:self.keep - 1]
        return value


class JointTerms:
    """The joint posterior's terms over a state (a tuple, one render parameter per photo)."""

    def __init__(self, joint: JointSetup, photos=None):
        self.joint = joint
        self.photos = list(photos) if photos is not None else [FitTerms(s) for s in joint.setups]
        self._lm = [_Cached(t.log_lm) for t in self.photos]
        self._image = [_Cached(t.log_image) for t in self.photos]
        e = joint.setups[0].work.expression
        self._blendshapes = e is not None and e.is_blendshapes

    def log_lm(self, state):
        return float(sum(f(q) for f, q in zip(self._lm, state)))

    def log_image(self, state):
        return float(sum(f(q) for f, q in zip(self._image, state)))

    def log_prior(self, state):
        identity = evaluators.prior_log_value(state[0].momo.shape, state[0].momo.color)
        return identity + sum(evaluators.prior_log_value((), (), q.momo.expression, self._blendshapes)
                              for q in state)

    def sharpened(self, state):
        """Terms whose photos are sharpened as the single fit's (:func:`.fitter._sharpen`): each
        photo whose residual σ̂ at ``state`` is below ``SHARPEN_RATIO`` × the σ it was searched
        with gets its own σ̂; None when no photo is."""
        photos, any_sharper = [], False
        for t, q in zip(self.photos, state):
            s_hat = max(residual_sdev(t, q), SHARPEN_FLOOR)
            sharper = s_hat < SHARPEN_RATIO * t.pixel_sdev
            photos.append(t.sharpened(s_hat) if sharper else t)
            any_sharper |= sharper
        return JointTerms(self.joint, photos) if any_sharper else None

    def photo_values(self, state):
        """Per photo: (log landmarks, log image) of ``state``."""
        return [(lm(q), im(q)) for lm, im, q in zip(self._lm, self._image, state)]


def with_identity(q, shape, color):
    return q.with_momo(q.momo.copy_with(shape=tuple(shape), color=tuple(color)))


class JointProposal:
    """A photo chosen uniformly, the single fit's proposal drawn on its state; a move of the
    identity carried to every photo (module docstring). Its ratio is the photo's proposal's
    (the choice of photo is symmetric)."""

    name = "joint"

    def __init__(self, per_photo):
        self.per_photo = list(per_photo)

    def propose(self, state, rng):
        i = int(rng.integers(len(state)))
        q, ratio, name = self.per_photo[i].propose(state[i], rng)
        if q.momo.shape != state[i].momo.shape or q.momo.color != state[i].momo.color:
            new = tuple(q if k == i else with_identity(s, q.momo.shape, q.momo.color) for k, s in enumerate(state))
            return new, ratio, f"identity:{name}"
        return state[:i] + (q,) + state[i + 1:], ratio, name


@dataclass
class JointResult:
    """The end of a joint fit: ``best`` (one render parameter per photo, of its fitting image) by
    the summed image likelihood, its per-photo values, the acceptance counts, the inits, the
    landmark names used per photo, the warnings and the photos named as inconsistent."""
    best: tuple
    best_log_image: float
    photo_log_images: list
    acceptance: dict
    init: tuple
    landmark_names: list
    warnings: list
    inconsistent: list = field(default_factory=list)
    samples: list = field(default_factory=list)     # fitter Samples of state tuples, with options.samples


def joint_fit_steps(joint: JointSetup):
    """The joint fit as a generator of :class:`.fitter.FitStep` (``current`` and ``best``: tuples,
    one render parameter per photo; ``proposal`` of the landmark stage prefixed "photo K:");
    returns a :class:`JointResult`."""
    o = joint.options
    terms = JointTerms(joint)
    for k, (s, t) in enumerate(zip(joint.setups, terms.photos)):
        for note in s.notes + t.notes:
            warnings.warn(f"photo {k + 1}: {note}")
    stats = {}
    inits = tuple(s.initial_parameters for s in joint.setups)
    state = list(inits)
    if o.with_pose_initialization:
        for k, t in enumerate(terms.photos):
            rng_k = np.random.default_rng([o.seed, k])
            gen = landmark_initialisation(t, state[k], rng_k, stats)
            while True:
                try:
                    step = next(gen)
                except StopIteration as stop:
                    state[k] = stop.value[0]
                    break
                yield FitStep(step.phase, step.iteration, step.total, f"photo {k + 1}: {step.proposal}",
                              step.accepted, step.log_image, step.log_landmarks, step.log_prior,
                              tuple(state[:k]) + (step.current,) + tuple(state[k + 1:]),
                              tuple(state[:k]) + (step.best,) + tuple(state[k + 1:]), math.nan, stats)
    state = joint_landmark_fit(joint, terms, state)
    rng = np.random.default_rng(o.seed)
    if o.with_shl_optimizer:
        state = [q.with_environment_map(t.solve_light(q, None, rng)) for q, t in zip(state, terms.photos)]
    state = tuple(state)
    judge = terms
    if o.mode_finder:
        state, judge = yield from _joint_mode(terms, state, stats)
    mode = state
    per_photo = [proposals.standard_proposal(t.window_of,
                                             proposals.SHSolver(t.solve_light) if o.with_shl_optimizer else None,
                                             o.adapt_distance, o.with_focal_length, s.expression_kind,
                                             o.reference_bugs)
                 for s, t in zip(joint.setups, terms.photos)]
    total = o.chain_iterations * len(joint)
    cur = (terms.log_lm(state), terms.log_prior(state), terms.log_image(state))
    best, best_img = state, cur[2]
    yield FitStep("init", 0, total, "init", True, cur[2], cur[0], cur[1], state, best, best_img, stats)
    chain = mh_chain(state, cur, [(terms.log_lm, 1.0), (terms.log_prior, 1.0), (terms.log_image, 1.0)],
                     JointProposal(per_photo), total, 0, rng, stats)
    for i, name, ok, state, cur in chain:
        if ok and cur[2] > best_img:
            best, best_img = state, cur[2]
        yield FitStep("image", i, total, name, ok, cur[2], cur[0], cur[1], state, best, best_img, stats)
    candidates = [mode, best]
    if o.mode_finder and total > 0:      # the polish, as the single fit's: the mode finder from the chain's best
        polished, polish_judge = yield from _joint_mode(terms, best, stats, "polish", (best, best_img))
        candidates.append(polished)
        if judge is terms:
            judge = polish_judge
        if judge is terms and terms.log_image(polished) > best_img:
            best, best_img = polished, terms.log_image(polished)
    if judge is not terms:
        # sharpened: as the single fit, the state the sharpened likelihood prefers
        best = max(candidates, key=judge.log_image)
        best_img = terms.log_image(best)
    samples = []
    if o.samples > 0:
        samples = yield from _joint_sampling(terms, state, cur, inits, best, best_img, rng)
    photo_images = [v[1] for v in terms.photo_values(best)]
    return JointResult(best, best_img, photo_images, stats, inits, [t.names for t in terms.photos],
                       [n for t in terms.photos for n in t.notes], inconsistent_photos(joint, best), samples)


def _joint_sampling(terms: JointTerms, state, cur, inits, best, best_img, rng):
    """The joint chain run on as the single fit's sampling phase: each photo's image term divided
    by its own temperature (:func:`.fitter.sample_temperature`), each photo's focal length with
    the sampling prior around its init's; burn-in (the step sizes adapt), then every
    ``sample_every``-th state kept as a fitter Sample whose ``params`` is the state tuple. The
    proposals are the photos' own without the light solver (a deterministic jump)."""
    from .fitter import Sample, sample_temperature
    from ...model.priors import focal_log_prior
    o = terms.joint.options
    temperatures = [sample_temperature(o, s.target) for s in terms.joint.setups]
    focal0 = [q.camera.focal_length for q in inits]

    def log_image_tempered(st):
        return float(sum(f(q) / T for f, q, T in zip(terms._image, st, temperatures)))

    def log_prior_sampling(st):
        return terms.log_prior(st) + sum(focal_log_prior(q.camera.focal_length, f0) for q, f0 in zip(st, focal0))
    per_photo = [proposals.standard_proposal(t.window_of, None, o.adapt_distance, o.with_focal_length,
                                             s.expression_kind, o.reference_bugs)      # no solver: reversible moves
                 for s, t in zip(terms.joint.setups, terms.photos)]
    total = o.sample_burn_in + o.samples * o.sample_every
    stats, samples = {}, []
    values = (cur[0], log_prior_sampling(state), log_image_tempered(state))
    chain = mh_chain(state, values, [(terms.log_lm, 1.0), (log_prior_sampling, 1.0), (log_image_tempered, 1.0)],
                     _Steps(per_photo), total, o.sample_burn_in, rng, stats, stages=[(0, 1), (2,)])
    for j, name, ok, state, vals in chain:
        k = j - o.sample_burn_in
        if k > 0 and k % o.sample_every == 0:
            samples.append(Sample(state, terms.log_image(state), vals[0], vals[1], j))
        yield FitStep("sample", j, total, name, ok, vals[2], vals[0], vals[1], state, best, best_img, stats)
    return samples


class _Steps(proposals.NamedMixture):
    """:class:`JointProposal` as a mixture of the photos' proposals, so that the chain's burn-in
    adapts their step sizes (:func:`.proposals.scale_steps` walks a mixture's leaves)."""

    def __init__(self, per_photo):
        super().__init__([(1.0, p) for p in per_photo], "joint")
        self.joint = JointProposal(per_photo)

    def propose(self, state, rng):
        return self.joint.propose(state, rng)


def _joint_mode(terms: JointTerms, state, stats, phase="mode", image_best=None):
    """The joint mode finder (:mod:`.joint_mode`) from ``state``; its steps as FitSteps of
    ``phase`` ("mode" before the chain, "polish" from its best after it). Their ``best``: the
    step's state — or, given ``image_best`` (state, log image), the better of the two by image
    likelihood (the fit's best as the chain counts it). With ``options.mode_finder_sharpen`` the
    search is then sharpened per photo (:meth:`JointTerms.sharpened`). Returns (the mode, the terms
    it was last searched with)."""
    o = terms.joint.options
    n = o.mode_finder_iterations
    key = f"mode:{phase}"
    searched, judge = terms, terms
    for stage in range(1 + (SHARPEN_STAGES if o.mode_finder_sharpen else 0)):
        if stage:       # sharpened (the single fit's _sharpen, per photo); log values the fit's own
            sharper = searched.sharpened(state)
            if sharper is None:
                break
            searched = judge = sharper

        def fit_step(step, stage=stage):
            count_acceptance(stats, key, step.accepted)
            li = step.log_image if stage == 0 else terms.log_image(step.params)
            shown = (step.params, li)
            if stage == 0 and image_best is not None and image_best[1] >= shown[1]:
                shown = image_best
            if stage == 0:
                count = (phase, step.iteration, n)
            else:       # as the single fit's: "sharpen" before the chain, "polish" after it
                count = ("sharpen" if phase == "mode" else phase, (stage - 1) * n + step.iteration, SHARPEN_STAGES * n)
            return FitStep(count[0], count[1], count[2], key, step.accepted, li, step.log_landmarks, step.log_prior,
                           step.params, shown[0], shown[1], stats)
        state = (yield from mapped(JointModeFinder(searched, n).steps(state), fit_step))[0]
    return state, judge


def joint_landmark_fit(joint: JointSetup, terms: JointTerms, states):
    """Every photo's pose and the one shape, by least squares on all photos' landmark
    reprojection errors (σ = ``lm_sdev`` px; focal lengths with the pose initialisation's weak
    log-normal prior, the shape with its N(0, 1) prior once), from the photos' own landmark fits
    and the mean of their shape estimates. This is where several views pin the shape down: one
    photo's landmarks leave its depth to the prior, several from other sides do not."""
    from scipy.optimize import least_squares
    from ...render import projection
    from ...render.params import Pose
    o = joint.options
    nf = 1 if o.with_focal_length else 0
    n = 6 + nf
    K = len(states[0].momo.shape)
    f0 = [q.camera.focal_length for q in states]

    def make(x, k):
        q = states[k]
        yaw, pitch, roll, tx, ty, tz = x[n * k:n * k + 6]
        q = q.with_pose(Pose(q.pose.scaling, (tx, ty, tz), roll, yaw, pitch))
        if nf:
            q = q.with_camera(q.camera.copy_with(focal_length=f0[k] * math.exp(x[n * k + 6])))
        return with_identity(q, x[n * len(states):], q.momo.color)

    def residual(x):
        shape = x[n * len(states):]
        parts = []
        for k, t in enumerate(terms.photos):
            q = make(x, k)
            pts = t.lm_model.points(shape, q.momo.expression)
            parts.append((projection.project(q, pts)[:, :2] - t.target_xy).ravel() / o.lm_sdev)
            if nf:
                parts.append(x[n * k + 6:n * k + 7] / FOCAL_LOG_SDEV)
        parts.append(shape)
        return np.concatenate(parts)

    x0, lower, upper = [], [], []
    for q in states:
        x0 += [q.pose.yaw, q.pose.pitch, q.pose.roll, *q.pose.translation] + [0.0] * nf
        z = q.pose.translation[2]
        z_lo, z_hi = (-np.inf, -1.0) if o.adapt_distance else (z - 1e-9, z + 1e-9)
        lower += [-math.pi, -math.pi / 2, -math.pi, -np.inf, -np.inf, z_lo] + [-3.0] * nf
        upper += [math.pi, math.pi / 2, math.pi, np.inf, np.inf, z_hi] + [3.0] * nf
    shape0 = np.mean([np.asarray(q.momo.shape, np.float64) for q in states], axis=0)
    x0 = np.concatenate([np.clip(x0, np.array(lower) + 1e-9, np.array(upper) - 1e-9), np.clip(shape0, -4.9, 4.9)])
    sol = least_squares(residual, x0, bounds=(lower + [-5.0] * K, upper + [5.0] * K), x_scale="jac")
    return [make(sol.x, k) for k in range(len(states))]


def inconsistent_photos(joint: JointSetup, best) -> list:
    """Indices (from 0) of the photos whose landmark error (px, fitting image) is far above the
    others' median: landmarks the shared identity cannot explain — e.g. another person's photo."""
    from ..problem.metrics import landmark_error
    errors = [landmark_error(s.renderer, q, s.landmarks) for s, q in zip(joint.setups, best)]
    out = []
    for k, e in enumerate(errors):
        others = [x for j, x in enumerate(errors) if j != k and x is not None]
        if e is not None and others and e > max(INCONSISTENT_FACTOR * float(np.median(others)), INCONSISTENT_MIN_PX):
            out.append(k)
    return out


__all__ = ["JointProposal", "JointResult", "JointSetup", "JointTerms", "inconsistent_photos", "joint_fit_steps",
           "with_identity"]
