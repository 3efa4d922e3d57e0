"""Evaluators (log densities) of the standard fitting pipeline (scalismo-faces §7.3).

* Image likelihood: independent pixels over the rendered face, Σ_face (fg − bg) with an
  isotropic Gaussian foreground on the RGB difference (σ = pixel sdev) against a 25³ RGB
  histogram background of the target; −∞ when nothing is rendered.
* Landmarks: isotropic 2D Gaussians (σ in pixels) on the window positions.
* Prior: N(0, 1) on the used shape, colour and expression coefficients (no pose or light prior).

``reference_bugs=True`` reproduces the reference's Gaussian normaliser, written
−3/2·log 2π − 3·log σ but evaluated with Scala's integer division 3/2 = 1, i.e.
−log 2π − 3·log σ; the default is the correct −3/2·log 2π − 3·log σ. The constant only
shifts fg − bg per face pixel, which changes how much rendering a pixel is worth.
"""
from __future__ import annotations

import math

import numpy as np

from ...model.morphable import BLENDSHAPE_BOUNDS, BLENDSHAPE_PRIOR_SDEV

LOG_2PI = math.log(2 * math.pi)
HISTOGRAM_BINS = 25


class HistogramBackground:
    """Background model: the target's colour histogram, 25 bins per channel.

    Built from target pixels with alpha > 1e-4; bin = min(⌊25·c⌋, 24) per channel (the
    reference's round(25c − 0.5) with half-up rounding); log bg(c) = log(count/total) +
    3·log 25 (a density on the unit RGB cube). Empty bins (only possible for colours not
    in the target) get half a count.
    """

    def __init__(self, target_rgba: np.ndarray, bins: int = HISTOGRAM_BINS):
        t = np.asarray(target_rgba, np.float64)
        rgb = np.clip(t[..., :3].reshape(-1, 3), 0.0, 1.0)
        alpha = t[..., 3].reshape(-1) if t.shape[-1] == 4 else np.ones(len(rgb))
        self.bins = bins
        idx = self.index(rgb)
        counts = np.bincount(idx[alpha > 1e-4], minlength=bins ** 3).astype(np.float64)
        total = counts.sum()
        if total == 0:
            raise ValueError("target image has no opaque pixels")
        self.log_density = np.log(np.maximum(counts, 0.5) / total) + 3 * math.log(bins)

    def index(self, rgb):
        b = np.minimum(np.floor(np.clip(rgb, 0.0, 1.0) * self.bins), self.bins - 1).astype(np.int64)
        return b[..., 0] * self.bins * self.bins + b[..., 1] * self.bins + b[..., 2]

    def log_value(self, rgb) -> np.ndarray:
        return self.log_density[self.index(rgb)]


GATHERED = 3           # pixel arrays whose target and background rows an ImageEvaluator keeps


def gaussian_pixel_norm(sigma: float, reference_bugs: bool = False) -> float:
    """Log normaliser of the isotropic 3D Gaussian foreground."""
    return (-LOG_2PI if reference_bugs else -1.5 * LOG_2PI) - 3 * math.log(sigma)


class ImageEvaluator:
    """Independent-pixel image likelihood of renderings against one target image.

    The background of every target pixel is computed once; a rendering is then scored
    on its face pixels only: Σ α·(fg − bg) with α = 1 on face pixels.

    ``broad_sigma`` (the mode finder's sharpened likelihood, :func:`core.fitting.pipeline.mode_search.sharpen`): the
    foreground is the better of two Gaussians, σ and ``broad_sigma`` — a pixel explained to
    about σ counts at σ, one far off (an outline pixel the rendering covers wrongly) costs what it
    does at ``broad_sigma``, not the (broad/σ)² times more a single small σ would charge.

    ``weights`` (H·W,) or None: each pixel's weight in the sum (a segmentation's,
    :mod:`.segmentation`: an occluder's pixels count 0); None: every pixel 1, exactly as without.
    """

    def __init__(self, target_rgba: np.ndarray, sigma: float = 0.043, reference_bugs: bool = False,
                 broad_sigma: float | None = None, weights: np.ndarray | None = None):
        t = np.asarray(target_rgba, np.float64)
        self.height, self.width = t.shape[:2]
        self.target = t[..., :3].reshape(-1, 3)
        self.sigma = float(sigma)
        self.norm = gaussian_pixel_norm(sigma, reference_bugs)
        self.broad = None if broad_sigma is None else (float(broad_sigma),
                                                       gaussian_pixel_norm(broad_sigma, reference_bugs))
        self.background = HistogramBackground(t).log_value(self.target)      # (H·W,)
        if weights is not None and np.shape(weights) != (self.height * self.width,):
            raise ValueError(f"pixel weights of shape {np.shape(weights)} for a {self.width}×{self.height} image")
        self.weights = None if weights is None else np.asarray(weights, np.float64)
        self._gathered = []

    def _at(self, pixels: np.ndarray):
        """(target rows (3, K), background (K,), weights or None) at ``pixels``, remembered for the
        last ``GATHERED`` pixel arrays: a colour or light proposal keeps its state's visibility (the
        same object), between geometry proposals that were not accepted."""
        for memo in self._gathered:
            if memo[0] is pixels:
                return memo[1:]
        memo = (pixels, self.target[pixels].T, self.background[pixels], self.pixel_weights(pixels))
        self._gathered = [memo] + self._gathered[:GATHERED - 1]
        return memo[1:]

    def pixel_weights(self, pixels: np.ndarray):
        """The weights of ``pixels`` (flat indices), or None when every pixel counts 1."""
        return None if self.weights is None else self.weights[pixels]

    def foreground(self, d2: np.ndarray) -> np.ndarray:
        """Foreground log densities of pixels whose squared RGB differences (summed over the
        channels) are ``d2``."""
        fg = self.norm - 0.5 * d2 / (self.sigma * self.sigma)
        if self.broad is not None:
            s, norm = self.broad
            fg = np.maximum(fg, norm - 0.5 * d2 / (s * s))
        return fg

    def pixel_sigma(self, d2: np.ndarray) -> np.ndarray:
        """Per pixel, the σ of the Gaussian its foreground takes (:meth:`foreground`)."""
        sigma = np.full(np.shape(d2), self.sigma)
        if self.broad is not None:
            s, norm = self.broad
            sigma[norm - 0.5 * d2 / (s * s) > self.norm - 0.5 * d2 / (self.sigma * self.sigma)] = s
        return sigma

    def log_value_fragments(self, pixels: np.ndarray, rgb_rows: np.ndarray) -> float:
        """Likelihood of a rendering given as face pixels (K,) and their colours (3, K)."""
        if pixels.size == 0:
            return -math.inf
        target, background, w = self._at(pixels)
        d = rgb_rows - target
        v = self.foreground((d * d).sum(0)) - background
        return float(v.sum() if w is None else (w * v).sum())

    def log_value(self, rendering_rgba: np.ndarray) -> float:
        r = np.asarray(rendering_rgba, np.float64).reshape(-1, 4)
        alpha = r[:, 3]
        if alpha.sum() == 0:
            return -math.inf
        d = r[:, :3] - self.target
        fg = self.foreground((d * d).sum(1))
        if self.weights is not None:
            alpha = alpha * self.weights
        return float((alpha * (fg - self.background)).sum())


def landmarks_log_value(predicted: np.ndarray, target: np.ndarray, sigma) -> float:
    """Σ over landmarks of the 2D isotropic Gaussian log density (pixels); ``sigma`` one σ for
    all or one per landmark."""
    d = np.asarray(predicted, np.float64) - np.asarray(target, np.float64)
    n = len(d)
    if np.ndim(sigma) == 0:
        return float(n * (-LOG_2PI - 2 * math.log(sigma)) - 0.5 * (d * d).sum() / (sigma * sigma))
    s = np.asarray(sigma, np.float64)
    return float((-LOG_2PI - 2 * np.log(s)).sum() - 0.5 * ((d * d).sum(1) / (s * s)).sum())


def prior_log_value(shape, color, expression=(), blendshapes: bool = False) -> float:
    """N(0, 1) prior on the shape, colour and expression coefficients (an empty vector
    contributes 0). With ``blendshapes`` the expression coefficients are blendshape weights:
    a half-normal N(0, σ_b²) truncated to [0, 1] (σ_b = ``BLENDSHAPE_PRIOR_SDEV``), −inf outside."""
    if blendshapes:
        return prior_log_value(shape, color) + blendshape_log_prior(expression)
    a = np.concatenate([np.asarray(shape, np.float64).ravel(), np.asarray(color, np.float64).ravel(),
                        np.asarray(expression, np.float64).ravel()])
    return float(-0.5 * a.size * LOG_2PI - 0.5 * (a * a).sum())


ALBEDO_BOUND_SDEV = 0.01    # colour values: a vertex's albedo 0.05 above white costs 12.5 nats per channel


def albedo_bound_log_value(albedo) -> float:
    """The physical bound on a face's albedo: a surface reflects at most all the light that falls
    on it and never less than none, so each vertex's albedo (N, 3) lies in [0, 1] (white … black in
    the photo's values, which the fit compares). A soft wall, −½ Σ (excess / τ)² over the vertices'
    channels outside [0, 1] (τ = ``ALBEDO_BOUND_SDEV``), exactly 0 within. Along the albedo–light
    ridge a dim light under an albedo brighter than white renders like a bright light under a
    skin-coloured one: without the bound the colour prior's broad lightness axis let a strong
    colour cast end there (a ruddy face fitted white, :mod:`core.model.skin_tones`)."""
    a = np.asarray(albedo, np.float64)
    if a.size == 0 or (a.min() >= 0.0 and a.max() <= 1.0):
        return 0.0
    excess = np.maximum(a - 1.0, 0.0) + np.maximum(-a, 0.0)
    return float(-0.5 * np.square(excess / ALBEDO_BOUND_SDEV).sum())


def blendshape_log_prior(weights) -> float:
    """Σ log density of the truncated half-normal on [0, 1] (normalised), −inf outside [0, 1]."""
    w = np.asarray(weights, np.float64).ravel()
    if w.size == 0:
        return 0.0
    lo, hi = BLENDSHAPE_BOUNDS
    if (w < lo).any() or (w > hi).any():
        return -math.inf
    s = BLENDSHAPE_PRIOR_SDEV
    # density 2 φ(w/s) / (s · erf(1/(s√2))) on [0, 1]
    log_norm = math.log(2.0) - 0.5 * LOG_2PI - math.log(s) - math.log(math.erf(hi / (s * math.sqrt(2.0))))
    return float(w.size * log_norm - 0.5 * ((w / s) ** 2).sum())
