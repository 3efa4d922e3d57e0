"""The mode finder's coarse stage: a problem at half the fitting image's size.

A coarse pixel is the mean of 2×2 fitting pixels: the fitting image seen through a
:class:`.photo_crop.PhotoCrop` of scale ½ (coarse pixel j shows fitting-image coordinate 2j + ½,
window convention), so a state moves between the two exactly — only its camera changes. The
landmarks' coordinates and σ (pixels) halve together: the landmark term in nats is the same. Each
coarse pixel weighs 4 in the image term (it stands for the four it averages; with a segmentation, 4
× their mean weight), so the coarse posterior approximates the fitting image's and its mode lies
near that one: the search ends at full size from there in a few iterations, each a quarter of the
pixels cheaper before. What the coarse stage cannot see — an outline finer than two pixels — the
full-size search after it does.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .photo_crop import PhotoCrop

COARSE_MIN_SIDE = 96     # px: a fitting image with a shorter side is searched at full size only


@dataclasses.dataclass(frozen=True, eq=False)
class PixelWeights:
    """The image term's per-pixel weights (H·W,) of a coarse image: what
    :class:`.terms.PhotoTerms` reads of a segmentation."""
    weights: np.ndarray


def halving_crop(width: int, height: int) -> PhotoCrop | None:
    """The crop of scale ½ over a fitting image of ``width`` × ``height``, or None where it is too
    small to halve (``COARSE_MIN_SIDE``)."""
    if min(width, height) < COARSE_MIN_SIDE:
        return None
    return PhotoCrop(0.5, 0.5, 0.5, width // 2, height // 2, width, height)


@dataclasses.dataclass(frozen=True, eq=False)
class CoarseStage:
    """A problem at half size (``problem``) and the maps of states to it (``down``) and back (``up``)."""
    problem: object
    down: object
    up: object


def coarse_terms(terms):
    """(the :class:`.terms.PhotoTerms` of ``terms``' photo at half size, the halving crop), or None
    where the fitting image is too small."""
    from .terms import PhotoTerms
    setup = terms.setup
    W, H = setup.size
    crop = halving_crop(W, H)
    if crop is None:
        return None
    o = setup.options
    options = dataclasses.replace(o, fit_size=None, lm_sdev=o.lm_sdev / 2, dense_lm_sdev=o.dense_lm_sdev / 2)
    coarse = setup.with_image(crop.image(setup.target), crop.landmarks_to_crop(setup.landmarks), options)
    w = np.ones(W * H) if terms.image_evaluator.weights is None else terms.image_evaluator.weights
    w = w.reshape(H, W)[:2 * crop.height, :2 * crop.width]
    w4 = w.reshape(crop.height, 2, crop.width, 2).sum((1, 3))            # 4 × the mean weight
    return PhotoTerms(coarse, terms.pixel_sdev, terms.broad_sdev, PixelWeights(w4.reshape(-1))), crop


__all__ = ["COARSE_MIN_SIDE", "CoarseStage", "PixelWeights", "coarse_terms", "halving_crop"]
