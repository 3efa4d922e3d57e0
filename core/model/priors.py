"""The focal length's weak log-normal prior, shared by the fit (pose initialisation, the shared
identity's landmark fit, sampling) and the Laplace check of its uncertainty (the mode finder's,
around the landmark stage's, standardises the same way: :func:`focal_z`); and the box both
landmark least squares keep the pose, focal factor and shape in. (The SH light's exposure prior
is :mod:`core.render.exposure`.)"""
from __future__ import annotations

import math

import numpy as np

# Landmarks alone hardly tell focal length from distance (a longer lens further away gives
# nearly the same points): without a prior the least squares creeps along that valley for
# hundreds of steps towards a telephoto lens metres away. σ = 0.5 in log focal length (a
# factor 1.65 either way of the init's) keeps the lens plausible; the image chain refines it.
FOCAL_LOG_SDEV = 0.5


def focal_z(focal_length: float, reference: float, sdev: float = FOCAL_LOG_SDEV) -> float:
    """The focal length's standardised log ratio to ``reference``: ln(f / f₀) / σ."""
    return math.log(focal_length / reference) / sdev


def focal_log_prior(focal_length: float, reference: float) -> float:
    """Log density (natural log, up to a constant, per unit of focal length) of the sampling
    phase's log-normal prior on the focal length: ln f ~ N(ln f₀, FOCAL_LOG_SDEV²) around the
    init's f₀. Without it the posterior is improper along the ridge where a longer lens further
    away gives the same image (the likelihood tends to the orthographic fit's, not to zero),
    and a tempered chain drifts metres away along it, dragging the shape with it."""
    z = focal_z(focal_length, reference)
    return -0.5 * z * z - math.log(focal_length)


SHAPE_BOUND = 5.0       # standard deviations: the landmark least squares' shape box
FOCAL_FACTOR_BOUND = 3.0  # the log focal factor's box (a factor e³ either way of the init's)


def pose_bounds(z: float, adapt_distance: bool, with_focal_length: bool):
    """(lower, upper) of a landmark least squares' pose parameters (yaw, pitch, roll in radians,
    translation x, y, z in mm, [log focal factor]): z below −1 mm (in front of the camera) where
    the distance is fitted, else held at ``z``."""
    z_lo, z_hi = (-np.inf, -1.0) if adapt_distance else (z - 1e-9, z + 1e-9)
    nf = 1 if with_focal_length else 0
    return ([-math.pi, -math.pi / 2, -math.pi, -np.inf, -np.inf, z_lo] + [-FOCAL_FACTOR_BOUND] * nf,
            [math.pi, math.pi / 2, math.pi, np.inf, np.inf, z_hi] + [FOCAL_FACTOR_BOUND] * nf)

