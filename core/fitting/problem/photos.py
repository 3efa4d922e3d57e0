"""What a fit fits: one photo, or several photos of one person — one interface for the stages
of :mod:`core.fitting.pipeline.fitter`.

:class:`OnePhoto`: a state is the photo's render parameter (of its fitting image).
:class:`SeveralPhotos`: a state is a tuple of render parameters, one per photo, whose shape and
colour coefficients are always equal — the identity; each photo has its own pose, camera (focal
length, principal point, distance), SH light, colour transform and expression. Its posterior is

    Σ_photos [log landmarks_i + log image_i + log prior(expression_i)] + log prior(shape, colour)

(natural logs; the identity's prior counted once). :func:`problem_of` gives the problem of one
or more setups.

The interface the stages use: the log terms (``log_lm``, ``log_prior``, ``log_image``, and
``pixel_sdev``, the image term's σ), the sharpened form (``sharpened(state)``), the per-photo
view of a state (``photos``, ``photo_states``, ``state_of``; each photo a :class:`OnePhoto`),
the landmark stage's streams and relabelled steps (``landmark_rng``, ``photo_step``) and the
shared identity after it (``after_landmarks``), the mode finder's starts and its least-squares
system (``mode_starts``, ``least_squares``), the chain's proposal (``chain_proposal``) and the
sampling phase (``sampling_plan``), the notes and the photos the result cannot explain.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ...errors import MomoError
from ...model.priors import focal_log_prior
from ..mcmc import proposals
from ..mode.photo_system import PhotoSystem
from ..mode.photos_system import PhotosSystem
from . import evaluators
from .coarse import CoarseStage, coarse_terms
from .image_evidence import pooled_temperature
from .metrics import landmark_error
from .sampling import sample_temperature, sampling_proposal
from .shared_identity import shared_identity_landmark_fit, with_identity
from .terms import PhotoTerms

# a photo whose landmark error after the fit is this many times the others' median (and more
# than INCONSISTENT_MIN_PX) is named: its landmarks cannot be explained with the others' identity
INCONSISTENT_FACTOR, INCONSISTENT_MIN_PX = 3.0, 5.0


@dataclass(frozen=True)
class SamplingPlan:
    """The sampling chain of a problem: its proposal and the adaptive proposals inside it, its log
    terms [(log value, temperature)] (landmarks, prior with the focal lengths' prior, image), the
    start's values of those terms and ``log_image(state, values)``: the untempered log image."""
    proposal: object
    adaptive: list
    terms: list
    values: tuple
    log_image: object


class OnePhoto:
    """The fit of one photo (module docstring); ``terms``: its log terms (default the setup's)."""

    def __init__(self, setup, terms: PhotoTerms | None = None):
        self.setup = setup
        self.terms = terms if terms is not None else PhotoTerms(setup)

    @property
    def options(self):
        """The options this fit runs with: the setup's, resolved for one photo."""
        return self.setup.options.resolved(1)

    @property
    def setups(self) -> tuple:
        return (self.setup,)

    @property
    def photos(self) -> tuple:
        return (self,)

    def __len__(self):
        return 1

    # -- states ------------------------------------------------------------------------------
    @property
    def initial_state(self):
        return self.setup.initial_parameters

    @staticmethod
    def photo_states(state) -> list:
        return [state]

    @staticmethod
    def state_of(photo_states):
        return photo_states[0]

    # -- log terms (natural logs) -------------------------------------------------------------
    @property
    def pixel_sdev(self) -> float:
        return self.terms.pixel_sdev

    def log_lm(self, q):
        return self.terms.log_lm(q)

    def log_prior(self, q, albedo=None):
        return self.terms.log_prior(q, albedo)

    def log_image(self, q):
        return self.terms.log_image(q)

    def log_appearance_prior(self, q):
        return self.terms.log_appearance_prior(q)

    def evidence_temperature(self, q) -> float:
        """The image term's temperature for the geometry's moves at ``q`` (:mod:`.image_evidence`)."""
        return self.terms.evidence(q)[0]

    def sharpened(self, q) -> "OnePhoto | None":
        """The problem with the image term sharpened to ``q``'s residual
        (:meth:`.terms.PhotoTerms.sharpened_at`), or None where ``q`` does not explain the photo
        well enough for it."""
        terms = self.terms.sharpened_at(q)
        return OnePhoto(self.setup, terms) if terms is not None else None

    def segmented(self, q) -> "OnePhoto":
        """The problem with the image term weighed by the photo's segmentation at ``q``
        (:mod:`.segmentation`; seeded by the current one)."""
        return OnePhoto(self.setup, self.terms.with_segmentation(self.terms.segment(q)))

    @property
    def segmentations(self) -> list:
        """Per photo: the segmentation its image term is weighed by, or None."""
        return [self.terms.segmentation]

    def coarse(self) -> CoarseStage | None:
        """The mode finder's coarse stage (:mod:`.coarse`): this photo at half size, or None where
        its fitting image is too small to halve."""
        made = coarse_terms(self.terms)
        if made is None:
            return None
        terms, crop = made
        return CoarseStage(OnePhoto(terms.setup, terms), crop.params_to_crop, crop.params_to_photo)

    # -- the stages' parts ----------------------------------------------------------------------
    @staticmethod
    def landmark_rng(k, rng):
        """The random stream of photo ``k``'s landmark stage: the fit's own."""
        return rng

    @staticmethod
    def photo_step(k, step, states):
        return step

    @staticmethod
    def after_landmarks(states):
        return states[0]

    def mode_starts(self, p, pose_states):
        """The mode finder's starts (``options.mode_finder_starts`` of them): ``p`` (the landmark
        chain's best, lit), the pose initialisation's state with ``p``'s light, then ``p`` moved
        along the perspective ridge (distance and focal length × 0.8, × 1.25: the ambiguity
        landmarks leave; where both are fitted); ``p`` alone without a pose initialisation."""
        if pose_states is None:
            return [p]
        o = self.options
        out = [p, pose_states[0].with_environment_map(p.environment_map)]
        if o.adapt_distance and o.with_focal_length:     # the ridge only where both are fitted
            out += [along_ridge(p, 0.8), along_ridge(p, 1.25)]
        out = out[:o.mode_finder_starts]
        return [q for k, q in enumerate(out) if q not in out[:k]]      # the landmark chain may not have moved

    def least_squares(self, temperature: float = 1.0, reference=None) -> PhotoSystem:
        """The mode finder's system (:mod:`core.fitting.mode.photo_system`), its image term at
        ``temperature``, its focal prior (``options.mode_finder_focal_sdev``) around ``reference``'s."""
        return PhotoSystem(self.terms, temperature, reference)

    def chain_proposal(self, with_solver: bool = True):
        """The image chain's proposal (the reference's standard mixture; the light solver with
        ``options.with_shl_optimizer`` unless ``with_solver`` is False)."""
        o, t = self.options, self.terms
        solver = proposals.SHSolver(t.solve_light) if o.with_shl_optimizer and with_solver else None
        ridge = self.setup.albedo_ridge if o.exposure_prior else None
        ridge = ridge if ridge is not None and ridge.exact else None      # a move that keeps the image only there
        return proposals.standard_proposal(t.window_of, solver, o.adapt_distance, o.with_focal_length,
                                           self.setup.expression_kind, o.reference_bugs, ridge)

    def sampling_plan(self, p, values, init) -> SamplingPlan:
        """The sampling phase from ``p`` (its image-chain values ``values``), the focal length's
        prior around ``init``'s: the image term tempered by :func:`.sampling.sample_temperature`,
        the moves of :func:`.sampling.sampling_proposal`."""
        o, t = self.options, self.terms
        focal0 = init.camera.focal_length
        sampler, adaptive = sampling_proposal(t.window_of, p, t.lm_model, t.target_xy, o, self.setup.expression_kind,
                                              focal0, t.lm_sdevs)

        def log_prior_sampling(q):
            return t.log_prior(q) + focal_log_prior(q.camera.focal_length, focal0)
        T = sample_temperature(o, self.setup.target)
        return SamplingPlan(sampler, adaptive, [(t.log_lm, 1.0), (log_prior_sampling, 1.0), (t.log_image, T)],
                            (values[0], log_prior_sampling(p), values[2]), lambda q, v: v[2])

    # -- notes and the result -----------------------------------------------------------------
    @property
    def notes(self) -> list:
        """What the fit warns about at its start: the setup's notes, then the landmarks'."""
        return self.setup.notes + self.terms.notes

    @property
    def landmark_notes(self) -> list:
        return list(self.terms.notes)

    @property
    def landmark_names(self) -> list:
        return self.terms.names

    @staticmethod
    def inconsistent(best) -> list:
        return []


def along_ridge(p, factor):
    """``p`` moved along the perspective ridge: the distance × ``factor``, the focal length
    alike (the face keeps its size in the image)."""
    d = p.view.translation[2] - p.pose.translation[2]
    t = list(p.pose.translation)
    t[2] = p.view.translation[2] - d * factor
    return p.with_pose(p.pose.with_translation(t)).with_camera(
        p.camera.copy_with(focal_length=p.camera.focal_length * factor))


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


def _photo(k, setup) -> OnePhoto:
    """Photo ``k`` (from 1) of several; its setup's errors (e.g. too few landmarks) name it."""
    try:
        return OnePhoto(setup)
    except MomoError as e:
        raise MomoError(f"photo {k}: {e}") from None


class SeveralPhotos:
    """The fit of several photos of one person (module docstring): one model, one set of options,
    each photo its own target and landmarks. ``photos``: the photos' problems (default each
    setup's :class:`OnePhoto`)."""

    def __init__(self, setups, photos=None):
        setups = tuple(setups)
        if len(setups) < 2:
            raise ValueError("several photos: at least two (one photo: OnePhoto)")
        first = setups[0]
        for s in setups[1:]:
            if s.model is not first.model or s.transfer_model is not first.transfer_model:
                raise ValueError("the photos of a fit share one model (and transfer model)")
            if s.options != first.options:
                raise ValueError("the photos of a fit share one set of fit options")
        self._setups = setups
        self.photos = tuple(photos) if photos is not None else tuple(_photo(k, s) for k, s in enumerate(setups, 1))
        self._lm = [_Cached(ph.log_lm) for ph in self.photos]
        self._image = [_Cached(ph.log_image) for ph in self.photos]
        e = first.work.expression
        self._blendshapes = e is not None and e.is_blendshapes

    @property
    def options(self):
        """The options this fit runs with: the photos' (one set), resolved for several."""
        return self._setups[0].options.resolved(len(self._setups))

    @property
    def setups(self) -> tuple:
        return self._setups

    def __len__(self):
        return len(self._setups)

    # -- states ------------------------------------------------------------------------------
    @property
    def initial_state(self) -> tuple:
        return tuple(s.initial_parameters for s in self._setups)

    @staticmethod
    def photo_states(state) -> list:
        return list(state)

    @staticmethod
    def state_of(photo_states) -> tuple:
        return tuple(photo_states)

    # -- log terms ---------------------------------------------------------------------------
    @property
    def pixel_sdev(self) -> float:
        """The photos' mean image σ (which of two sharpened forms is sharper)."""
        return float(sum(ph.pixel_sdev for ph in self.photos) / len(self.photos))

    def log_lm(self, state):
        return float(sum(f(q) for f, q in zip(self._lm, state)))

    def log_image(self, state):
        return float(sum(f(q) for f, q in zip(self._image, state)))

    def log_prior(self, state, albedo=None):
        identity = (evaluators.prior_log_value(state[0].momo.shape, state[0].momo.color)
                    + self.photos[0].terms.log_albedo_bound(state[0], albedo))      # the shared colour's, once
        return identity + sum(ph.terms.log_photo_prior(q) for ph, q in zip(self.photos, state))

    def log_appearance_prior(self, state):
        """The albedo's and the lights' part of :meth:`log_prior`: the shared colour's prior and
        bound, each photo's light priors."""
        return (evaluators.prior_log_value((), state[0].momo.color) + self.photos[0].terms.log_albedo_bound(state[0])
                + sum(ph.terms.log_exposure_prior(q) for ph, q in zip(self.photos, state)))

    def evidence_temperature(self, state) -> float:
        """One temperature for every photo's image term (:func:`.image_evidence.pooled_temperature`)."""
        return pooled_temperature([ph.terms.evidence(q) for ph, q in zip(self.photos, state)])

    def photo_values(self, state) -> list:
        """Per photo: (log landmarks, log image) of ``state``."""
        return [(lm(q), im(q)) for lm, im, q in zip(self._lm, self._image, state)]

    def coarse(self) -> CoarseStage | None:
        """Every photo at half size (:mod:`.coarse`), or None where one is too small to halve."""
        made = [coarse_terms(ph.terms) for ph in self.photos]
        if any(m is None for m in made):
            return None
        crops = [crop for _, crop in made]
        problem = SeveralPhotos([t.setup for t, _ in made], photos=[OnePhoto(t.setup, t) for t, _ in made])
        return CoarseStage(problem, lambda state: tuple(c.params_to_crop(q) for c, q in zip(crops, state)),
                           lambda state: tuple(c.params_to_photo(q) for c, q in zip(crops, state)))

    def sharpened(self, state) -> "SeveralPhotos | None":
        """Each photo sharpened as one photo's (:meth:`OnePhoto.sharpened`) where its state explains
        it well enough; None when no photo is."""
        photos = [ph.sharpened(q) for ph, q in zip(self.photos, state)]
        if all(s is None for s in photos):
            return None
        return SeveralPhotos(self._setups, [s if s is not None else ph for s, ph in zip(photos, self.photos)])

    def segmented(self, state) -> "SeveralPhotos":
        """Each photo segmented at its state (:meth:`OnePhoto.segmented`)."""
        return SeveralPhotos(self._setups, [ph.segmented(q) for ph, q in zip(self.photos, state)])

    @property
    def segmentations(self) -> list:
        return [ph.terms.segmentation for ph in self.photos]

    # -- the stages' parts ----------------------------------------------------------------------
    def landmark_rng(self, k, rng):
        """Photo ``k``'s landmark stage has a random stream of its own (seed, k)."""
        return np.random.default_rng([self.options.seed, k])

    @staticmethod
    def photo_step(k, step, states):
        """A step of photo ``k``'s landmark stage as a step of the whole state (the other photos at
        ``states``); its proposal prefixed "photo K:"."""
        others = tuple(states)
        return replace(step, proposal=f"photo {k + 1}: {step.proposal}",
                       current=others[:k] + (step.current,) + others[k + 1:],
                       best=others[:k] + (step.best,) + others[k + 1:], best_log_image=math.nan)

    def after_landmarks(self, states) -> tuple:
        """Every photo's pose and the one shape from all photos' landmarks
        (:func:`.shared_identity.shared_identity_landmark_fit`)."""
        return tuple(shared_identity_landmark_fit(self, list(states)))

    @staticmethod
    def mode_starts(state, pose_states):
        return [state]

    def least_squares(self, temperature: float = 1.0, reference=None) -> PhotosSystem:
        """The mode finder's system of every photo (:mod:`core.fitting.mode.photos_system`) at
        ``temperature``, each photo's focal prior around ``reference``'s (a state) where the options ask."""
        return PhotosSystem(self, temperature, reference)

    def chain_proposal(self, with_solver: bool = True):
        """A photo chosen uniformly and its own proposal drawn on its state; a move of the identity
        carried to every photo (:class:`PhotosProposal`)."""
        return PhotosProposal([ph.chain_proposal(with_solver) for ph in self.photos])

    def sampling_plan(self, state, values, init) -> SamplingPlan:
        """Each photo's image term divided by its own temperature (:func:`.sampling.sample_temperature`),
        each photo's focal length with the sampling prior around its init's; the photos' own proposals
        without the light solver (a deterministic jump), whose step sizes the burn-in adapts."""
        temperatures = [sample_temperature(self.options, s.target) for s in self._setups]
        focal0 = [q.camera.focal_length for q in init]

        def log_image_tempered(st):
            return float(sum(f(q) / T for f, q, T in zip(self._image, st, temperatures)))

        def log_prior_sampling(st):
            return self.log_prior(st) + sum(focal_log_prior(q.camera.focal_length, f0) for q, f0 in zip(st, focal0))
        return SamplingPlan(PhotosProposal([ph.chain_proposal(False) for ph in self.photos]), [],
                            [(self.log_lm, 1.0), (log_prior_sampling, 1.0), (log_image_tempered, 1.0)],
                            (values[0], log_prior_sampling(state), log_image_tempered(state)),
                            lambda st, v: self.log_image(st))

    # -- notes and the result -----------------------------------------------------------------
    @property
    def notes(self) -> list:
        return [f"photo {k + 1}: {n}" for k, ph in enumerate(self.photos) for n in ph.notes]

    @property
    def landmark_notes(self) -> list:
        return [n for ph in self.photos for n in ph.landmark_notes]

    @property
    def landmark_names(self) -> list:
        return [ph.landmark_names for ph in self.photos]

    def inconsistent(self, best) -> list:
        """Indices (from 0) of the photos whose landmark error (px, fitting image) is far above the
        others' median: landmarks the shared identity cannot explain — e.g. another person's photo."""
        errors = [landmark_error(s.renderer, q, s.landmarks) for s, q in zip(self._setups, best)]
        out = []
        for k, e in enumerate(errors):
            others = [x for j, x in enumerate(errors) if j != k and x is not None]
            if e is not None and others and e > max(INCONSISTENT_FACTOR * float(np.median(others)), INCONSISTENT_MIN_PX):
                out.append(k)
        return out


class PhotosProposal(proposals.NamedMixture):
    """A photo chosen uniformly, its own proposal drawn on its state; a move of the identity carried
    to every photo. Its ratio is the photo's proposal's (the choice of photo is symmetric). A
    mixture of the photos' proposals, so that a burn-in adapts their step sizes
    (:func:`.proposals.scale_steps` walks a mixture's leaves)."""

    def __init__(self, per_photo):
        super().__init__([(1.0, p) for p in per_photo], "joint")
        self.per_photo = list(per_photo)

    def propose(self, state, rng):
        i = int(rng.integers(len(state)))
        q, ratio, name = self.per_photo[i].propose(state[i], rng)
        if q.momo.shape != state[i].momo.shape or q.momo.color != state[i].momo.color:
            new = tuple(q if k == i else with_identity(s, q.momo.shape, q.momo.color) for k, s in enumerate(state))
            return new, ratio, f"identity:{name}"
        return state[:i] + (q,) + state[i + 1:], ratio, name


def problem_of(setups):
    """The problem of one setup (or a list of one): :class:`OnePhoto`; of several: :class:`SeveralPhotos`;
    a problem is returned as it is."""
    if isinstance(setups, (OnePhoto, SeveralPhotos)):
        return setups
    if isinstance(setups, (list, tuple)):
        return OnePhoto(setups[0]) if len(setups) == 1 else SeveralPhotos(setups)
    return OnePhoto(setups)


__all__ = ["INCONSISTENT_FACTOR", "INCONSISTENT_MIN_PX", "OnePhoto", "PhotosProposal", "SamplingPlan", "SeveralPhotos",
           "along_ridge", "problem_of", "with_identity"]
