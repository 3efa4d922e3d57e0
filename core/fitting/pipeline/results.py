"""What the fit's stages yield and return: :class:`FitStep`, :class:`Sample`, :class:`FitResult`.

A state is the problem's (:mod:`core.fitting.problem.photos`): one photo's render parameter, or
a tuple of them, one per photo (of its fitting image). Log values are natural logs.
"""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class FitStep:
    """One step of the fit, as yielded by the engine.

    ``phase``: "pose" (the deterministic pose initialisation, one step per yaw start: not an
    MH step), "landmarks" (the landmark-only chain after the pose initialisation), "mode" (the
    mode finder: one step per Levenberg–Marquardt iteration, counted over its starts), "sharpen"
    (its sharpened searches), "init" (once, the start of the image chain, iteration 0), "image"
    (the image chain), "polish" (with the mode finder: its steps from the image chain's best
    state by posterior) or "sample" (with ``options.samples``: the chain run on with the image
    likelihood divided by the sampling temperature; burn-in, then every ``sample_every``-th
    state kept). ``iteration`` counts from 1 within the phase, of ``total``. ``proposal``: the
    proposal's name (in a landmark stage of several photos prefixed "photo K:"); ``accepted``:
    whether the chain moved. ``log_image`` of the current state against the target(s) (NaN in
    the landmark phase), ``log_landmarks`` (landmark σ in pixels), ``log_prior`` (N(0, 1)
    coefficients). ``current`` / ``best`` are states (best by image likelihood; in the landmark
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
    current: object
    best: object
    best_log_image: float
    acceptance: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Sample:
    """A kept state of the sampling phase: its state, its log values (untempered natural logs)
    and its iteration in the sampling phase (from 1)."""
    params: object
    log_image: float
    log_landmarks: float
    log_prior: float
    iteration: int


@dataclass
class FitResult:
    """The end of a fit: ``best`` by image likelihood (the reference's result), ``best_posterior``
    by image + landmarks + prior, the acceptance counts, the fitted init, the names of the
    landmarks used (per photo for several), the warnings (e.g. skipped landmarks), the samples
    and, for several photos, the photos (from 0) whose landmarks the shared identity cannot
    explain; with ``options.segmentation`` each photo's segmentation at ``best``
    (:class:`core.fitting.problem.segmentation.Segmentation`)."""
    best: object
    best_posterior: object
    best_log_image: float
    best_log_posterior: float
    acceptance: dict
    init: object
    landmark_names: list
    warnings: list
    samples: list = field(default_factory=list)     # Sample, when options.samples > 0
    inconsistent: list = field(default_factory=list)
    segmentations: list = field(default_factory=list)   # per photo, with options.segmentation
    image_temperature: float = 1.0      # the image term's last temperature for the geometry (options.image_evidence)


def count_acceptance(stats, key, accepted):
    """Count one tried step of ``key`` in ``stats`` (name → [accepted, tried])."""
    acc, tried = stats.get(key, (0, 0))
    stats[key] = [acc + int(accepted), tried + 1]


__all__ = ["FitResult", "FitStep", "Sample", "count_acceptance"]
