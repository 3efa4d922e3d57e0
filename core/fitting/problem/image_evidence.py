"""How much the photo's pixels can say about the geometry: the image term's temperature for shape,
pose and camera moves (``options.image_evidence``).

The image likelihood (:class:`.evaluators.ImageEvaluator`) counts every face pixel as an
independent observation of its colour with noise σ (``pixel_sdev``). On a face the model renders
that holds: what is left after the fit is noise. On a photo it does not: the residual is several
times σ (hair, skin detail, highlights, shading the model cannot make) and smooth over the face, so
thousands of pixels err together. Counted as independent, they outweigh every landmark and prior
by orders of magnitude, and the shape, the expression and the camera bend to move the outline off
what the model cannot explain (measured: the held-out landmarks drift 2.2 → 2.7–4.3 px over a
10,000-iteration chain on real photos while the image error falls).

Evidence counted at what it holds: of a residual ``r`` per channel (over the face, robustly:
:func:`robust_variance`), the
likelihood's σ already allows for σ² as independent noise; the rest, r² − σ², is what the model
cannot render, and it errs together over an area of ``A`` pixels (the residual's integrated
autocorrelation, :func:`correlation_area`). Per pixel the evidence's variance is then
σ² + (r² − σ²)·A instead of σ², and the image term's temperature

    T = max(1, 1 + (r²/σ² − 1) · A),

exactly 1 where the residual is within σ (a face the model explains: the fit is the reference's,
draw for draw), large on a real photo (≈ 10⁴ at 215² px: r ≈ 4–6 σ, A ≈ 200–600 px²). Only the
geometry's moves see the image term divided by ``T``; the albedo and light keep it in full. The
fit's objective is then one function, ``J = landmarks + geometry prior + (image + appearance
prior) / T``: a geometry move is the Metropolis–Hastings step on ``J``, an appearance move the
step on ``T·J`` (the same mode, sampled colder), and the chain's best by posterior is the best by
``J``. ``T`` is estimated at the chain's start and again at its best every ``EVIDENCE_EVERY``
iterations (:func:`core.fitting.pipeline.fitter.image_chain`). It is never below 1: it can only
weaken the image's hold on the geometry, never sharpen it (a rendering mismatch within σ leaves
the fit as it was).
"""
from __future__ import annotations

import math

import numpy as np

EVIDENCE_EVERY = 1000          # image-chain iterations (per photo) between estimates of T
LAG_FRACTION = 0.25            # the autocorrelation summed over lags within this × the face's radius
MIN_LAG = 2.0                  # px
CHI2_3_MEDIAN = 2.3660          # the median of a χ² variable of 3 degrees of freedom


def correlation_area(residual: np.ndarray, weight: np.ndarray) -> float:
    """The integrated spatial autocorrelation (px²) of ``residual`` (C, H, W) where ``weight``
    (H, W, in [0, 1]: the face pixels, a segmentation's weights) is positive: Σ_τ ρ(τ) over the
    lags |τ| ≤ ``LAG_FRACTION`` × the face's radius (√(Σ weight / π)), ρ the residual's
    autocorrelation normalised by the mask's own (lags the mask overlaps by less than half left
    out); 1 for white noise, the number of pixels that err together otherwise; at least 1."""
    w = np.asarray(weight, np.float64)
    ys, xs = np.nonzero(w > 0)
    if ys.size == 0:
        return 1.0
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    w = w[y0:y1, x0:x1]
    e = np.asarray(residual, np.float64)[:, y0:y1, x0:x1] * w
    H, W = w.shape
    shape = (2 * H, 2 * W)                       # zero-padded: no wrap-around

    def auto(x):
        f = np.fft.rfft2(x, s=shape)
        return np.fft.irfft2(f * np.conj(f), s=shape)
    cm = auto(w)
    ce = sum(auto(c) for c in e)
    if ce[0, 0] <= 0:
        return 1.0
    overlap = cm > 0.5 * cm[0, 0]
    radius = max(MIN_LAG, LAG_FRACTION * math.sqrt(w.sum() / math.pi))
    dy = np.fft.fftfreq(shape[0]) * shape[0]
    dx = np.fft.fftfreq(shape[1]) * shape[1]
    near = (dy[:, None] ** 2 + dx[None, :] ** 2 <= radius * radius) & overlap
    rho = ce[near] / cm[near] / (ce[0, 0] / cm[0, 0])
    return max(1.0, float(rho.sum()))


def robust_variance(d2: np.ndarray, weights: np.ndarray) -> float:
    """A residual's variance per channel from its pixels' squared RGB distances ``d2`` (K,),
    robustly: their weighted median over the median of χ²₃ (2.366), which Gaussian noise of
    variance v per channel gives as v. A local occluder — a minority of the pixels, the
    segmentation's job — leaves it where the rest of the face puts it."""
    order = np.argsort(d2, kind="stable")
    cum = np.cumsum(np.asarray(weights, np.float64)[order])
    k = int(np.searchsorted(cum, 0.5 * cum[-1]))
    return float(d2[order[min(k, d2.size - 1)]] / CHI2_3_MEDIAN)


def evidence_temperature(residual: np.ndarray, pixels: np.ndarray, height: int, width: int, sigma: float,
                         weights: np.ndarray | None = None) -> float:
    """T = max(1, 1 + (r²/σ² − 1) · A) for a rendering's residual (rendered − target, (3, K) colour values)
    at its face pixels ``pixels`` (K flat indices into a height × width image), the likelihood's σ
    and the pixels' weights (K,) or None (module docstring); 1 when nothing is rendered."""
    d = np.asarray(residual, np.float64)
    pixels = np.asarray(pixels)
    if pixels.size == 0:
        return 1.0
    w = np.ones(pixels.size) if weights is None else np.asarray(weights, np.float64)
    total = w.sum()
    if total <= 0:
        return 1.0
    r2 = robust_variance((d * d).sum(0), w)
    if r2 <= sigma * sigma:
        return 1.0
    image = np.zeros((3, height * width))
    image[:, pixels] = d
    mask = np.zeros(height * width)
    mask[pixels] = w
    area = correlation_area(image.reshape(3, height, width), mask.reshape(height, width))
    return round_temperature(1.0 + (r2 / (sigma * sigma) - 1.0) * area)


def round_temperature(T: float) -> float:
    """``T`` (at least 1) to two significant digits: an estimate of an order of magnitude, and
    a rendering's last bits (which depend on the BLAS thread count) must not change the chain."""
    return max(1.0, float(f"{T:.2g}"))


def pooled_temperature(parts) -> float:
    """One T for several photos' residuals: ``parts`` [(T of a photo, its face pixels' weight)];
    the weighted geometric mean (their evidence pooled on a log scale)."""
    parts = [(t, n) for t, n in parts if n > 0]
    if not parts:
        return 1.0
    total = sum(n for _, n in parts)
    return round_temperature(math.exp(sum(n * math.log(t) for t, n in parts) / total))


__all__ = ["EVIDENCE_EVERY", "correlation_area", "evidence_temperature", "pooled_temperature", "robust_variance",
           "round_temperature"]
