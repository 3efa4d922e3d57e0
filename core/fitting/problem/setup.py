"""One description of a fit, from which everything the fit needs is built.

:class:`FitSetup` holds the inputs — the model (for PRT: the deluminated model), the target
image, the target landmarks, the initial parameters, the :class:`FitOptions` and the optional
transfer model — and builds from them, once, the fitting image (a photo larger than
``options.fit_size`` is fitted on a crop around its landmarks, :class:`core.fitting.problem.photo_crop.PhotoCrop`;
``target``, ``landmarks`` and every state are then the crop's, :meth:`FitSetup.to_photo` gives
the whole photo's parameters), the working model (neutral, truncated to the
fitted components), its renderer (PRT when a transfer model is given, else local), the
landmark model and the initial parameters fitted to the image. The CLI, the Fit operator and
both experiments start from it; :mod:`core.fitting.running.run` runs the fit of a setup.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from ...errors import MomoError
from ...render.params import MoMoInstance, RenderParameter, SphericalHarmonicsLight
from ...render.renderer import MoMoRenderer, PRTRenderer
from ...files.model_io import read_model
from ...files.params_io import read_rps
from ...files.transfer_model_io import read_transfer_model
from ...model.mesh_names import is_contour, is_dense
from ...model.rendered_parts import with_rendered_parts
from ..mcmc.proposals import AlbedoRidge
from .inputs import FitInputs
from .contour import ContourTerm
from .landmark_model import LandmarkModel, prepare_landmarks
from .landmark_outliers import drop_inconsistent
from .options import PCA_EXPRESSIONS, FitOptions
from .photo_crop import PhotoCrop


MIN_TARGET_SIDE = 16      # pixels: a smaller image holds no face to fit (and no image error to report)


@dataclass(frozen=True, eq=False)
class FitSetup:
    model: object                       # MorphableModel (the deluminated one for a PRT fit)
    target: np.ndarray                  # (H, W, 3|4) float RGB(A) in [0, 1], row 0 = top
    landmarks: tuple                    # target landmarks (TLMS 2D, pixels)
    options: FitOptions = FitOptions()
    transfer_model: object = None       # LinearTransferModel, or None for the local model
    init: RenderParameter | None = None  # default: the default square, fitted to the image

    @classmethod
    def from_inputs(cls, inputs: FitInputs, read_image=None, *, target=None, read_model=read_model,
                    read_transfer_model=read_transfer_model) -> FitSetup:
        """The setup of ``inputs`` — the one way a fit is built from what its callers hold. The
        target is ``target`` (an image array: the one a worker is handed, an experiment's rendered
        target) or ``read_image(inputs.image)``; models are read with ``read_model`` and
        ``read_transfer_model`` (e.g. Blender's cache, or the models an experiment holds)."""
        if target is None:
            target = read_image(inputs.image)
        if np.ndim(target) == 3 and min(np.shape(target)[:2]) < MIN_TARGET_SIDE:
            raise MomoError(f"{inputs.image or 'the target image'}: {np.shape(target)[1]}×{np.shape(target)[0]} "
                            f"pixels; a fit needs at least {MIN_TARGET_SIDE}×{MIN_TARGET_SIDE}")
        tm = read_transfer_model(inputs.transfer_model) if inputs.transfer_model else None
        init = read_rps(inputs.init) if inputs.init else None
        return cls(read_model(inputs.model), target, inputs.read_landmarks(), inputs.options, tm, init)

    @classmethod
    def of_photos(cls, inputs, targets, *, read_model=read_model,
                  read_transfer_model=read_transfer_model) -> list:
        """The setups of one photo or several of one person (``inputs``, ``targets``: one each per
        photo): the model and transfer model read once for all; with several, an error names the
        photo (from 1) it is about."""
        model = read_model(inputs[0].model)
        tm = read_transfer_model(inputs[0].transfer_model) if inputs[0].transfer_model else None
        setups = []
        for k, (i, t) in enumerate(zip(inputs, targets), 1):
            try:
                setups.append(cls.from_inputs(i, target=t, read_model=lambda path: model,
                                              read_transfer_model=lambda path: tm))
            except MomoError as e:
                if len(inputs) == 1:
                    raise
                raise MomoError(f"photo {k} ({i.image}): {e}") from None
        return setups

    def __post_init__(self):
        t = np.asarray(self.target, np.float64)
        if t.ndim != 3 or t.shape[2] not in (3, 4):
            raise MomoError(f"target image must be (H, W, 3|4), got {t.shape}")
        if min(t.shape[:2]) < MIN_TARGET_SIDE:
            raise MomoError(f"target image is {t.shape[1]}×{t.shape[0]} pixels; a fit needs at least "
                            f"{MIN_TARGET_SIDE}×{MIN_TARGET_SIDE}")
        if t.shape[2] == 3:
            t = np.concatenate([t, np.ones(t.shape[:2] + (1,))], 2)
        # a landmark no pose explains is dropped before it can stretch the crop or drag the pose
        H, W = t.shape[:2]
        # (the outline's points slide: no fixed vertex to judge them by)
        outline = tuple(lm for lm in self.landmarks if is_contour(lm.name))
        landmarks, outlier_note = drop_inconsistent(
            self.model, tuple(lm for lm in self.landmarks if not is_contour(lm.name)), (W, H))
        landmarks = tuple(landmarks) + outline
        object.__setattr__(self, "_landmark_notes", (outlier_note,) if outlier_note else ())
        crop = None
        size = self.options.fit_size
        if size is not None and max(W, H) > size:
            # the crop around the points the fit can use: a point outside the photo (a typo,
            # x = −3000) must not stretch it until the face is a few pixels (it is skipped, with a note)
            points = [lm.point[:2] for lm in landmarks
                      if lm.visible and -1 <= lm.point[0] <= W and -1 <= lm.point[1] <= H]
            crop = (PhotoCrop.around_landmarks(points, W, H, size) if len(points) >= 2
                    else PhotoCrop.whole(W, H, size))
            if self.init is not None and (self.init.image_size.width, self.init.image_size.height) == (W, H):
                object.__setattr__(self, "init", crop.params_to_crop(self.init))
            t = crop.image(t)
            landmarks = crop.landmarks_to_crop(landmarks)
        object.__setattr__(self, "crop", crop)
        object.__setattr__(self, "photo_size", (W, H))
        object.__setattr__(self, "target", t)
        object.__setattr__(self, "landmarks", landmarks)
        if self.options.iterations is not None and self.options.iterations < 0:
            raise MomoError(f"iterations must be ≥ 0, got {self.options.iterations}")
        if self.transfer_model is not None:
            self.transfer_model.check_model(self.model)

    def with_image(self, target, landmarks, options) -> "FitSetup":
        """The same fit of another fitting image (``target``, its ``landmarks``, ``options``): the
        model's parts — the working model, what is rendered, the albedo ridge — shared, not made
        again; the image's (crop, landmarks, renderer) its own."""
        other = replace(self, target=target, landmarks=landmarks, options=options, init=None)
        for name in ("work", "render_model", "albedo_ridge"):
            other.__dict__[name] = getattr(self, name)       # the cached properties, filled in
        return other

    @property
    def size(self):
        """(W, H) of the target (the fitting image) in pixels."""
        return self.target.shape[1], self.target.shape[0]

    def to_photo(self, params: RenderParameter) -> RenderParameter:
        """Parameters of the fitting image → the same view of the whole photo (no crop: as they are)."""
        return params if self.crop is None else self.crop.params_to_photo(params)

    def to_fitting_image(self, params: RenderParameter) -> RenderParameter:
        """Parameters of the whole photo (e.g. a ground truth) → the fitting image."""
        if self.crop is None or (params.image_size.width, params.image_size.height) != self.photo_size:
            return params
        return self.crop.params_to_crop(params)

    @property
    def uses_prt(self) -> bool:
        return self.transfer_model is not None

    @property
    def n_expression(self) -> int:
        """Expression components fitted: the option, at most the model's (0 without an expression model)."""
        e = self.model.expression
        if e is None:
            return 0
        n = self.options.n_expression
        if n is None:
            n = e.rank if e.is_blendshapes else PCA_EXPRESSIONS
        return min(n, e.rank)

    @property
    def notes(self) -> list:
        """What the fit leaves out of what was asked (one line each)."""
        out = []
        if self.options.n_expression and self.model.expression is None:
            out.append(f"the model has no expression model: {self.options.n_expression} expression components "
                       "asked for, none fitted")
        return out

    @property
    def expression_kind(self):
        """What the fit's expression proposals are: False (none fitted), "pca" or "blendshapes"."""
        if not self.n_expression:
            return False
        return self.model.expression.kind

    @cached_property
    def work(self):
        """The working model, truncated to the fitted components: with expression components,
        shape and expression (the model's expression mean included); without, the neutral face."""
        o = self.options
        n_shape, n_color = min(o.n_shape, self.model.shape.rank), min(o.n_color, self.model.color.rank)
        if self.n_expression:
            return self.model.truncate(n_shape, n_color, self.n_expression)
        return self.model.neutral().truncate(n_shape, n_color)

    @cached_property
    def render_model(self):
        """What the fit renders: the working model, with its eyes and mouth (the model's parts,
        :mod:`core.model.rendered_parts`) appended after the face's vertices where the options
        render them and the fit is local (a transfer model covers the face's vertices only)."""
        if self.options.render_parts and not self.uses_prt:
            return with_rendered_parts(self.work)
        return self.work

    @cached_property
    def renderer(self):
        """The fit's renderer: PRT (with self-shadowing) or local."""
        return PRTRenderer(self.work, self.transfer_model) if self.uses_prt else MoMoRenderer(self.render_model)

    @cached_property
    def view_renderer(self):
        """A second renderer like :attr:`renderer`, for looking at states *during* the fit (live
        image error, ground-truth errors in the trace). The fit's renderer keeps its caches to
        itself: a render in between changes which cached stages the next proposal reuses, whose
        results agree only to rounding — and an MH chain diverges on rounding."""
        return PRTRenderer(self.work, self.transfer_model) if self.uses_prt else MoMoRenderer(self.render_model)

    @cached_property
    def local_renderer(self):
        """The local renderer of the working model (for albedo views: no light, no shadowing)."""
        return self.renderer if not self.uses_prt else MoMoRenderer(self.work)

    @cached_property
    def landmark_data(self):
        """(names, target positions (k, 2), warnings) of the usable target landmarks on fixed
        vertices (the outline's sliding points are :attr:`contour`'s)."""
        return prepare_landmarks(self.work, [lm for lm in self.landmarks if not is_contour(lm.name)], self.size,
                                 notes=self._landmark_notes)

    @cached_property
    def contour(self) -> ContourTerm:
        """The sliding outline's term (:mod:`.contour`): the visible target outline points
        (``mesh_names.CONTOUR``) the model has, inside the image, at σ ``dense_lm_sdev``; empty when
        the options leave it out or fewer than 3 are usable."""
        outline = [lm for lm in self.landmarks if self.options.contour and is_contour(lm.name)]
        names, xy, _ = prepare_landmarks(self.work, outline, self.size, minimum=0)
        if len(names) < 3:
            names, xy = [], np.zeros((0, 2))
        return ContourTerm(self.work, names, xy, self.options.dense_lm_sdev)

    @cached_property
    def landmark_sdevs(self):
        """σ (pixels) of the target landmarks: ``lm_sdev`` (a float, when all are alike), or per
        landmark (k,) with the detector's dense mesh points (``mediapipe.NNN``) at ``dense_lm_sdev``."""
        o = self.options
        names = self.landmark_data[0]
        if not any(is_dense(n) for n in names):
            return float(o.lm_sdev)
        return np.array([o.dense_lm_sdev if is_dense(n) else o.lm_sdev for n in names])

    @cached_property
    def albedo_ridge(self) -> AlbedoRidge:
        """The working colour model's albedo–light ridge (the exposure prior's moves)."""
        return AlbedoRidge(self.work.color)

    @cached_property
    def landmark_model(self):
        return LandmarkModel(self.work, self.landmark_data[0])

    @cached_property
    def initial_parameters(self) -> RenderParameter:
        """The init fitted to the image, coefficients zeroed to the working model's ranks, an SH
        light of the bands the renderer shades with (frontal light if the init has none)."""
        W, H = self.size
        p = self.init if self.init is not None else RenderParameter.default_square()
        if (p.image_size.width, p.image_size.height) != (W, H):
            p = p.fit_to_image_size(W, H)
        p = p.with_momo(MoMoInstance(tuple(np.zeros(self.work.shape.rank)), tuple(np.zeros(self.work.color.rank)),
                                     tuple(np.zeros(self.n_expression)), p.momo.model_uri))
        if p.environment_map.is_empty:
            p = p.with_environment_map(SphericalHarmonicsLight.frontal().with_number_of_bands(2))
        n_light = self.transfer_model.n_coefficients if self.uses_prt else 9
        return p.with_environment_map(p.environment_map.with_number_of_bands(int(math.isqrt(n_light)) - 1))
