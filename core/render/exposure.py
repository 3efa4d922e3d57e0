"""The exposure of an SH light — the irradiance it gives a surface facing the camera — and the
fit's prior on it.

Without a prior, a brighter light under a darker albedo renders the same, and the colour prior
alone then decides the skin's brightness: every face drifts towards the colour model's mean, a
dark skin rendered as a pale albedo under a dim light (or a pale skin as a dark albedo under a
light that shines from the camera). Likewise a tinted light under an albedo of the opposite tint.

Exposure per channel c: e_c = Σᵢ Kᵢ Yᵢ(+z) L_{i,c} / (π Y₀₀) — the clamped-cosine irradiance of a
surface whose normal points at the camera (+z in the world frame; the camera looks along −z),
in units of the irradiance of a uniform light of DC coefficient 1 (so a DC-only light has e = l₀).
Linear in the light: e = wᵀL with :func:`exposure_weights`. Prior, on ē = the channels' mean
and the tint e_c − ē: ē ~ N(1, 0.3²) — a photo exposed so that a white surface lit from the
camera's side renders about white; the synthetic targets (DC 0.8–1.1, a first band of ±0.25:
exposures 0.6–1.4) inside 2σ; one stop of exposure either way (× 2 in light, about × 1.37 in the
sRGB values the fit compares) at about 1.2σ (σ 0.2 pulled a target of exposure 0.64 far enough,
through a colour model whose ridge is not exact, to cost 0.5 mm of shape) — and e_c − ē ~ N(0, 0.1²) — a white-balanced photo, ±10 % per channel.

The prior is on the exposure alone, not on the light's shape: a prior on the higher bands'
magnitude is not neutral along the albedo–light ridge (it prefers dim lights, hence bright
albedos). What keeps the light's shape real is :mod:`.physical_light` (the fit's ``physical_light``
option): the least-squares light of a real photo's face region (hair, shadow and background under
the mesh's outline) is otherwise unphysical — a DC term near 0 under first and second bands no
non-negative radiance has.
"""
from __future__ import annotations

import functools

import numpy as np

from . import sh

EXPOSURE_MEAN = 1.0
EXPOSURE_SDEV = 0.3
LIGHT_TINT_SDEV = 0.1
#: d(residuals)/d(e_R, e_G, e_B): the intensity's row, then the three tints'
EXPOSURE_JACOBIAN = np.vstack([np.full((1, 3), 1.0 / (3.0 * EXPOSURE_SDEV)),
                               (np.eye(3) - 1.0 / 3.0) / LIGHT_TINT_SDEV])


@functools.lru_cache(maxsize=8)
def exposure_weights(n: int) -> np.ndarray:
    """(n,) w with e = wᵀL for an SH light of ``n`` coefficients (bands beyond the kernel's: 0;
    computed once per n — the prior is evaluated on every chain iteration)."""
    k = np.zeros(n)
    m = min(n, sh.n_coefficients(sh.MAX_BANDS))
    k[:m] = sh.kernel(m) * sh.basis(np.array([0.0, 0.0, 1.0]), m)
    w = k / (np.pi * sh.Y00)
    w.flags.writeable = False
    return w


def exposure(light) -> np.ndarray:
    """(3,) the exposure of each channel of an SH light ``light`` ((n, 3) coefficients)."""
    L = np.asarray(light, np.float64)
    return exposure_weights(len(L)) @ L


@functools.lru_cache(maxsize=8)
def light_prior_rows(n: int):
    """(J (4, 3n), b): the prior's standardised residuals are r = J·vec(L) − b, vec the light (n, 3)
    raveled row-major — the exposure's intensity, then its three tints (read-only, once per n)."""
    J = np.einsum("rc,i->ric", EXPOSURE_JACOBIAN, exposure_weights(n)).reshape(len(EXPOSURE_JACOBIAN), 3 * n)
    b = EXPOSURE_JACOBIAN @ np.full(3, EXPOSURE_MEAN)
    J.flags.writeable = b.flags.writeable = False
    return J, b


def exposure_residuals(light) -> np.ndarray:
    """(4,) the prior's standardised residuals at ``light`` ((n, 3)): (ē − 1)/0.3, then (e_c − ē)/0.1."""
    L = np.asarray(light, np.float64)
    J, b = light_prior_rows(len(L))
    return J @ L.ravel() - b


def exposure_jacobian(n: int) -> np.ndarray:
    """d(residuals)/d(light raveled as (n, 3), row-major): :func:`light_prior_rows`' J."""
    return light_prior_rows(n)[0]


def exposure_log_prior(light) -> float:
    """Natural-log density (up to a constant) of the exposure prior at ``light``."""
    r = exposure_residuals(light)
    return float(-0.5 * (r * r).sum())


__all__ = ["EXPOSURE_MEAN", "EXPOSURE_SDEV", "LIGHT_TINT_SDEV", "EXPOSURE_JACOBIAN", "exposure_weights",
           "exposure", "light_prior_rows", "exposure_residuals", "exposure_jacobian", "exposure_log_prior"]
