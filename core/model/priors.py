"""The focal length's weak log-normal prior, shared by the fit (pose initialisation, joint landmark
fit, sampling) and the Laplace check of its uncertainty."""
from __future__ import annotations

import math

# Landmarks alone hardly tell focal length from distance (a longer lens further away gives
# nearly the same points): without a prior the least squares creeps along that valley for
# hundreds of steps towards a telephoto lens metres away. σ = 0.5 in log focal length (a
# factor 1.65 either way of the init's) keeps the lens plausible; the image chain refines it.
FOCAL_LOG_SDEV = 0.5


def focal_log_prior(focal_length: float, reference: float) -> float:
    """Log density (natural log, up to a constant, per unit of focal length) of the sampling
    phase's log-normal prior on the focal length: ln f ~ N(ln f₀, FOCAL_LOG_SDEV²) around the
    init's f₀. Without it the posterior is improper along the ridge where a longer lens further
    away gives the same image (the likelihood tends to the orthographic fit's, not to zero),
    and a tempered chain drifts metres away along it, dragging the shape with it."""
    z = math.log(focal_length / reference) / FOCAL_LOG_SDEV
    return -0.5 * z * z - math.log(focal_length)
