"""Human skin tones as a colour model's global modes: the Monk Skin Tone Scale with the hue of
measured facial skin.

The Monk Skin Tone (MST) Scale (E. Monk, 2019; released by Google in 2022 under CC-BY-4.0,
skintone.google) is ten published swatches, from the lightest to the darkest human skin, chosen
to span the world's skin tones evenly for evaluating imaging systems. It is a scale of
*lightness* (with the yellowness that goes with it): its swatches are nearly collinear and of low
redness (CIELAB a* 0–12), while measured facial skin is redder — cluster centroids of 120
subjects of four groups at a* 14.6–25.5 (:data:`FACIAL_SKIN_LAB`), facial redness the same
across ethnic groups and varying with the place on the face (Xiao et al., "Characterising the
variations in ethnic skin colours", Skin Research and Technology 2017). Fitted to the swatches
alone, a ruddy face (a photo's a* ≈ 27) lay 6σ away, and the fit rendered it as a white albedo
under a dim red light instead.

Model: each swatch (in CIELAB, D65) spread in redness and yellowness — a* + ``REDNESS_SHIFT`` ±
``REDNESS_SDEV``, b* ± ``YELLOWNESS_SDEV``, independent Gaussians — back in sRGB values; the
Gaussian with that mixture's mean and covariance (exact moments by a 5 × 5 Gauss–Hermite rule
per swatch), variances × ``INFLATION``². Every MST swatch and every measured facial centroid
lies within 2σ of the mean (at most 1.95σ and 1.91σ: ``tests/core/test_skin_tones.py``).

Values are the photo's sRGB values, as the fit compares them (a photo's stored values,
sRGB-encoded, as scalismo-faces does; :func:`srgb_to_linear` converts where light is added up):
a swatch is the value a diffuse skin patch takes in a white-balanced photo whose ambient light
renders white as white (the fit's exposure prior, :mod:`core.render.exposure`).
"""
from __future__ import annotations

import functools

import numpy as np

#: the ten MST swatches, sRGB hex, MST 1 (lightest) … MST 10 (darkest)
MONK_SRGB_HEX = ("f6ede4", "f3e7db", "f7ead0", "eadaba", "d7bd96",
                 "a07e56", "825c43", "604134", "3a312a", "292420")
#: measured facial skin (nose tip and upper lip; 120 subjects, White, Black, Asian and others, five
#: age groups): the five cluster centroids (L*, a*, b*) of "Proposed shade guide for human facial
#: skin" (IADR General Session 2009, Miami, abstract 120461; spectroradiometer, 45°/0°)
FACIAL_SKIN_LAB = ((52.5, 17.0, 18.9), (37.7, 17.2, 14.7), (49.4, 22.0, 12.3), (41.5, 25.5, 13.3),
                   (26.7, 14.6, 14.7))
REDNESS_SHIFT = 4.0       # CIELAB a* units added to each swatch's redness
REDNESS_SDEV = 8.0
YELLOWNESS_SDEV = 5.0
INFLATION = 1.1

_SRGB_TO_XYZ = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
_WHITE = _SRGB_TO_XYZ @ np.ones(3)        # D65, the sRGB white
_EPS = 6.0 / 29.0


def srgb_to_linear(c) -> np.ndarray:
    """The sRGB transfer function inverted (IEC 61966-2-1), values in [0, 1]."""
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c) -> np.ndarray:
    """The sRGB transfer function (IEC 61966-2-1) of linear values ≥ 0."""
    c = np.maximum(np.asarray(c, np.float64), 0.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1.0 / 2.4) - 0.055)


def srgb_to_lab(c) -> np.ndarray:
    """sRGB values (..., 3) → CIELAB (L*, a*, b*), D65 white."""
    xyz = srgb_to_linear(c) @ _SRGB_TO_XYZ.T / _WHITE
    f = np.where(xyz > _EPS ** 3, np.cbrt(xyz), xyz / (3 * _EPS ** 2) + 4.0 / 29.0)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], -1)


def lab_to_srgb(lab) -> np.ndarray:
    """CIELAB (..., 3), D65 white → sRGB values (out-of-gamut linear values below 0 clipped)."""
    lab = np.asarray(lab, np.float64)
    fy = (lab[..., 0] + 16) / 116
    f = np.stack([fy + lab[..., 1] / 500, fy, fy - lab[..., 2] / 200], -1)
    xyz = np.where(f > _EPS, f ** 3, 3 * _EPS ** 2 * (f - 4.0 / 29.0)) * _WHITE
    return linear_to_srgb(xyz @ np.linalg.inv(_SRGB_TO_XYZ).T)


def monk_albedos() -> np.ndarray:
    """(10, 3) the MST swatches as albedo: their sRGB values in [0, 1]."""
    return np.array([[int(h[i:i + 2], 16) / 255.0 for i in (0, 2, 4)] for h in MONK_SRGB_HEX])


def facial_skin_albedos() -> np.ndarray:
    """(5, 3) the measured facial skin centroids (:data:`FACIAL_SKIN_LAB`) in sRGB values."""
    return lab_to_srgb(np.array(FACIAL_SKIN_LAB))


@functools.lru_cache(maxsize=1)
def _moments():
    x, w = np.polynomial.hermite_e.hermegauss(5)          # nodes and weights for N(0, 1)
    w = w / w.sum()
    labs = srgb_to_lab(monk_albedos())
    da = REDNESS_SHIFT + REDNESS_SDEV * x
    db = YELLOWNESS_SDEV * x
    offsets = np.stack([np.zeros(25), np.repeat(da, 5), np.tile(db, 5)], -1)       # (25, 3)
    points = lab_to_srgb(labs[:, None, :] + offsets[None]).reshape(-1, 3)
    weights = np.tile(np.outer(w, w).ravel(), len(labs)) / len(labs)
    mean = weights @ points
    d = points - mean
    return mean, (d * weights[:, None]).T @ d


def skin_tone_modes():
    """(mean (3,), axes (3, 3) columns orthonormal, variances (3,) largest first) of the model
    described above, in the photo's values."""
    mean, cov = _moments()
    w, V = np.linalg.eigh(cov)
    order = np.argsort(w)[::-1]
    V = V[:, order]
    V = V * np.where(V[np.argmax(np.abs(V), axis=0), np.arange(3)] < 0, -1.0, 1.0)   # signs fixed
    return mean.copy(), V, w[order] * INFLATION ** 2


def mahalanobis(albedo) -> np.ndarray:
    """Distance of albedos (..., 3) from the skin-tone model's mean in its standard deviations."""
    mean, V, var = skin_tone_modes()
    z = (np.asarray(albedo, np.float64) - mean) @ V / np.sqrt(var)
    return np.linalg.norm(z, axis=-1)


__all__ = ["MONK_SRGB_HEX", "FACIAL_SKIN_LAB", "REDNESS_SHIFT", "REDNESS_SDEV", "YELLOWNESS_SDEV", "INFLATION",
           "srgb_to_linear", "linear_to_srgb", "srgb_to_lab", "lab_to_srgb", "monk_albedos", "facial_skin_albedos",
           "skin_tone_modes", "mahalanobis"]
