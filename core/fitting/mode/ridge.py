"""Where the priors put a state along a direction the image cannot see: the albedo–light ridge (a
darker albedo under a brighter light renders the same, channel by channel:
:class:`core.fitting.mcmc.proposals.AlbedoRidge`), searched over its per-channel log factors.
Used by the mode finder's systems (each accepted step settled there) and, with a check of the
whole posterior, by the fit's pipeline (:mod:`core.fitting.problem.exposure`)."""
from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

#: log factors at most ±3 (≈ 20× either way) per channel
RIDGE_BOUND = 3.0


def prior_best_factors(log_prior_at, per_channel: bool = True) -> np.ndarray:
    """The per-channel log factors z (3,) at which ``log_prior_at(z)`` (the log prior of the state
    moved by e^z) is highest (L-BFGS-B from 0, within ±:data:`RIDGE_BOUND`; with ``per_channel``
    off one factor for every channel); zeros where that is not finite or does not move."""
    n = 3 if per_channel else 1
    res = minimize(lambda z: -log_prior_at(np.broadcast_to(z, (3,))), np.zeros(n), method="L-BFGS-B",
                   bounds=[(-RIDGE_BOUND, RIDGE_BOUND)] * n)
    z = np.broadcast_to(np.asarray(res.x, np.float64), (3,)).copy()
    return z if np.isfinite(res.fun) and np.abs(z).max() >= 1e-6 else np.zeros(3)


def ridge_log_prior(log_prior, moved, albedo_at):
    """z ↦ ``log_prior(moved(z), albedo_at(z))``: the log prior (a callable (state, its albedo)) of
    the state moved along the ridge by e^z, its albedo from ``albedo_at``
    (:meth:`core.fitting.mcmc.proposals.AlbedoRidge.albedo_along`: affine in e^z, not the colour
    model instanced again for each of the fifty or so z the search asks for)."""
    return lambda z: log_prior(moved(z), albedo_at(z))


__all__ = ["RIDGE_BOUND", "prior_best_factors", "ridge_log_prior"]
