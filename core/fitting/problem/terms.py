"""One photo's log terms: what the fit's posterior says about a state of one photo.

:class:`PhotoTerms` over a :class:`.setup.FitSetup`: the landmarks (σ = ``lm_sdev`` px, the
target landmarks the model knows), the N(0, 1) coefficient prior (blendshape weights with their
own) with the light's exposure prior, the image likelihood (:class:`.evaluators.ImageEvaluator`, σ = ``pixel_sdev`` colour
values in [0, 1]; with a segmentation, :mod:`.segmentation`, weighed by it) and the SH light solver. Natural logs throughout. Its sharpened form
(:meth:`PhotoTerms.sharpened`) is the mode finder's: the image term's σ set to how well a
state explains the photo (:func:`residual_sdev`).
"""
from __future__ import annotations

import math

import numpy as np

from . import evaluators
from ...render.exposure import exposure_log_prior
from ...render.physical_light import is_physical
from ...model.mesh_names import is_dense
from ...render.landmarks import coordinate_sdevs
from .image_evidence import evidence_temperature
from .landmark_model import LandmarkModel
from .light_solver import solve_light
from .segmentation import Segmentation, segment
from .setup import FitSetup

SHARPEN_RATIO = 0.7      # sharpened while a state's residual σ̂ is below this × the σ of the terms
LM_MEMO = 4              # geometries whose landmark term is remembered
SHARPEN_FLOOR = 0.004    # σ̂ at least about one 8-bit step (1/255): residuals below are quantisation


class PhotoTerms:
    """One photo's log terms (natural logs) and landmark windows over one setup: landmarks
    (σ = ``lm_sdev`` px), the N(0, 1) coefficient prior, the image likelihood, the SH light solver."""

    def __init__(self, setup: FitSetup, pixel_sdev: float | None = None, broad_sdev: float | None = None,
                 segmentation: Segmentation | None = None):
        o = setup.options
        self.setup, self.options = setup, o
        self.segmentation = segmentation
        self._args = (pixel_sdev, broad_sdev)
        self.names, self.target_xy, self.notes = setup.landmark_data
        self.lm_model = setup.landmark_model
        self.lm_sdevs = setup.landmark_sdevs                    # (k,) px, per target landmark
        self.coordinate_sdevs = coordinate_sdevs(self.lm_sdevs, len(self.names))
        self._ls_view = None
        self._lm_memo = []
        self._light_memo = None
        self.pixel_sdev = float(pixel_sdev or o.pixel_sdev)
        self._image = evaluators.ImageEvaluator(setup.target, self.pixel_sdev, o.reference_bugs, broad_sdev,
                                                None if segmentation is None else segmentation.weights)

    @property
    def least_squares_landmarks(self):
        """(landmark model, target positions (k, 2), σ) for the bounded landmark least squares (the
        pose initialisation, the shared identity's fit): the named landmarks where there are at
        least four, else all. The dense mesh points join from the landmark chain on: a bounded
        least squares of hundreds of points runs through threaded LAPACK, whose rounding depends on
        the thread count — the UI's fit in Blender and the same fit in its worker would differ."""
        if self._ls_view is None:
            keep = [i for i, n in enumerate(self.names) if not is_dense(n)]
            if len(keep) == len(self.names) or len(keep) < 4:
                self._ls_view = (self.lm_model, self.target_xy, self.lm_sdevs)
            else:
                sd = np.broadcast_to(np.asarray(self.lm_sdevs, np.float64), (len(self.names),))[keep]
                self._ls_view = (LandmarkModel(self.setup.work, [self.names[i] for i in keep]), self.target_xy[keep],
                                 float(sd[0]) if np.all(sd == sd[0]) else sd)
        return self._ls_view

    def sharpened(self, pixel_sdev: float) -> "PhotoTerms":
        """The same terms with the image likelihood's σ ``pixel_sdev`` for the pixels explained to
        about that, the fit's σ for the rest (:class:`.evaluators.ImageEvaluator` ``broad_sigma``;
        the mode finder's sharpening)."""
        return PhotoTerms(self.setup, pixel_sdev, self.options.pixel_sdev, self.segmentation)

    @property
    def broad_sdev(self):
        """The σ of the pixels a sharpened likelihood does not explain closely (None unsharpened)."""
        return self._args[1]

    def with_segmentation(self, segmentation: Segmentation | None) -> "PhotoTerms":
        """The same terms with the image likelihood weighed by ``segmentation`` (:mod:`.segmentation`)."""
        return PhotoTerms(self.setup, *self._args, segmentation)

    def segment(self, q) -> Segmentation:
        """The photo's segmentation at state ``q`` (:func:`.segmentation.segment`), seeded by this
        terms' segmentation; at the fit's σ."""
        pixels, rgb = self.setup.renderer.face_pixels(q)
        return segment(self.setup.target, pixels, rgb, self.options.pixel_sdev, self.target_xy, self.segmentation,
                       self.names)

    def sharpened_at(self, p) -> "PhotoTerms | None":
        """The terms sharpened to ``p``'s residual σ̂ (:func:`residual_sdev`, at least
        ``SHARPEN_FLOOR``) where σ̂ is below ``SHARPEN_RATIO`` × this σ; else None."""
        s_hat = max(residual_sdev(self, p), SHARPEN_FLOOR)
        return self.sharpened(s_hat) if s_hat < SHARPEN_RATIO * self.pixel_sdev else None

    @property
    def image_evaluator(self) -> evaluators.ImageEvaluator:
        """The image likelihood's evaluator (per-pixel background, Gaussian normaliser, σ)."""
        return self._image

    @property
    def contour(self):
        """The sliding outline's term (:class:`.contour.ContourTerm`; empty without outline points)."""
        return self.setup.contour

    def log_lm(self, q):
        """The landmarks' log density: the fixed points' 2D Gaussians and the sliding outline's.
        Remembered for the last few geometries (pose, view, camera, image size, shape and
        expression coefficients — the same objects: states are immutable and a colour or light
        proposal keeps its state's), which the chain asks about again for every such proposal."""
        key = (q.pose, q.view, q.camera, q.image_size, q.momo.shape, q.momo.expression)
        for known, value in self._lm_memo:
            if all(a is b for a, b in zip(known, key)):
                return value
        value = evaluators.landmarks_log_value(self.lm_model.window(q), self.target_xy, self.lm_sdevs)
        if len(self.contour):
            value += self.contour.log_value(q)
        self._lm_memo = [(key, value)] + self._lm_memo[:LM_MEMO - 1]
        return value

    def log_prior(self, q, albedo=None):
        """The prior's log density at ``q`` (``albedo``: its albedo (N, 3) where the caller has it
        without instancing the colour model, :func:`.exposure.log_prior_along_ridge`)."""
        e = self.setup.work.expression
        return (evaluators.prior_log_value(q.momo.shape, q.momo.color, q.momo.expression,
                                           e is not None and e.is_blendshapes) + self.log_exposure_prior(q)
                + self.log_albedo_bound(q, albedo))

    def log_appearance_prior(self, q):
        """The parts of :meth:`log_prior` on the albedo and the light: the colour coefficients'
        prior, the light's priors and the albedo's bound."""
        return (evaluators.prior_log_value((), q.momo.color) + self.log_exposure_prior(q)
                + self.log_albedo_bound(q))

    def evidence(self, q):
        """(T, weight): the image term's temperature for the geometry at ``q``'s residual
        (:func:`.image_evidence.evidence_temperature`) and its face pixels' total weight."""
        pixels, rgb = self.setup.renderer.face_pixels(q)
        ev = self._image
        w = ev.pixel_weights(pixels)
        T = evidence_temperature(rgb - ev.target[pixels].T, pixels, ev.height, ev.width, self.pixel_sdev, w)
        return T, float(pixels.size if w is None else w.sum())

    def log_albedo_bound(self, q, albedo=None):
        """The albedo's physical bound (:func:`.evaluators.albedo_bound_log_value`) at ``q``'s
        colour (the renderer's cached albedo, or ``albedo`` where given; 0 within [0, 1]); 0 with
        ``reference_bugs`` (the reference has none)."""
        if self.options.reference_bugs:
            return 0.0
        return evaluators.albedo_bound_log_value(self.setup.renderer.colors(q.momo) if albedo is None else albedo)

    def log_exposure_prior(self, q):
        """The SH light's priors: its exposure's (:mod:`core.render.exposure`) and, with
        ``options.physical_light``, −inf for a light no non-negative radiance gives
        (:mod:`core.render.physical_light`); 0 for what the options leave out."""
        env = q.environment_map
        memo = self._light_memo
        if memo is not None and memo[0] is env:      # states are immutable: most proposals keep the light
            return memo[1]
        L = env.array
        if self.options.physical_light and len(L) and not is_physical(L):
            value = -math.inf
        else:
            value = exposure_log_prior(L) if self.options.exposure_prior else 0.0
        self._light_memo = (env, value)
        return value

    def log_photo_prior(self, q):
        """The parts of :meth:`log_prior` that are a photo's own when several share an identity:
        the expression's and the light's."""
        e = self.setup.work.expression
        return (evaluators.prior_log_value((), (), q.momo.expression, e is not None and e.is_blendshapes)
                + self.log_exposure_prior(q))

    def log_image(self, q):
        pixels, rgb = self.setup.renderer.face_pixels(q)
        return self._image.log_value_fragments(pixels, rgb)

    def solve_light(self, q, n, rng):
        return solve_light(self.setup.renderer, q, self.setup.target, n, rng, robust=self.options.robust_light,
                           exposure=self.options.exposure_prior, pixel_sdev=self.pixel_sdev,
                           weights=self._image.weights, physical=self.options.physical_light)

    def window_of(self, name):
        """q → the window position of landmark ``name`` (a target landmark's, or any the model has)."""
        if name in self.names:
            i = self.names.index(name)
            return lambda q: self.lm_model.window(q)[i]
        full = LandmarkModel(self.setup.work, [name])
        return lambda q: full.window(q)[0]


def residual_sdev(terms: PhotoTerms, p) -> float:
    """The RMS colour residual of ``p``'s rendering against the target over its face pixels, per
    channel (colour values in [0, 1]); inf when nothing is rendered."""
    pixels, rgb = terms.setup.renderer.face_pixels(p)
    if pixels.size == 0:
        return math.inf
    d = rgb - terms.image_evaluator.target[pixels].T
    return float(np.sqrt(np.mean(d * d)))


__all__ = ["SHARPEN_FLOOR", "SHARPEN_RATIO", "PhotoTerms", "residual_sdev"]
