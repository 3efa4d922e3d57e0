"""Where along the albedo–light ridge a state sits: the priors' choice.

A darker albedo under a brighter light renders the same, channel by channel
(:class:`core.fitting.mcmc.proposals.AlbedoRidge`): the photo cannot tell them apart, the
colour model's prior and the light's exposure prior (:mod:`core.render.exposure`)
can. After the first light solve — made with the colour model's mean albedo, so a dark skin
starts as a pale albedo under a dim, tinted light — and at the end, the state is moved to the
per-channel factors the priors prefer, and kept there if its whole posterior is higher (where a
model's scaled albedo leaves its colour span the move changes the rendering a little).
"""
from __future__ import annotations

import numpy as np

from ..mode.ridge import RIDGE_BOUND, prior_best_factors, ridge_log_prior


def moved_along_ridge(problem, state, z):
    """Every photo of ``state`` moved by the same factors e^z (the shared colour stays shared)."""
    ridge = problem.setups[0].albedo_ridge
    return problem.state_of([ridge.moved(q, z) for q in problem.photo_states(state)])


def prior_best_on_ridge(problem, state):
    """``state`` moved along the ridge to where the prior is highest (per-channel log factors,
    L-BFGS-B from 1), if that raises the whole posterior (landmarks + prior + image); else
    ``state``. Returns (state, log factors (3,))."""
    ridge, setup = problem.setups[0].albedo_ridge, problem.setups[0]
    z = prior_best_factors(ridge_log_prior(problem.log_prior, lambda z: moved_along_ridge(problem, state, z),
                                           ridge.albedo_along(problem.photo_states(state)[0], setup.renderer.model.colors)))
    if not z.any():
        return state, np.zeros(3)
    moved = moved_along_ridge(problem, state, z)

    def posterior(s):
        return problem.log_lm(s) + problem.log_prior(s) + problem.log_image(s)
    return (moved, z) if posterior(moved) > posterior(state) else (state, np.zeros(3))


__all__ = ["RIDGE_BOUND", "moved_along_ridge", "prior_best_factors", "prior_best_on_ridge"]
