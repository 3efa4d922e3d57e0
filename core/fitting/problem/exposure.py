"""Where along the albedo–light ridge a state sits: the priors' choice, and the tint's.

A darker albedo under a brighter light renders the same, channel by channel
(:class:`core.fitting.mcmc.proposals.AlbedoRidge`): the photo cannot tell them apart, the
colour model's prior and the light's exposure prior (:mod:`core.render.exposure`)
can. After the first light solve — made with the colour model's mean albedo, so a dark skin
starts as a pale albedo under a dim, tinted light — and at the end, the state is moved to the
per-channel factors the priors prefer, and kept there if its whole posterior is higher (where a
model's scaled albedo leaves its colour span the move changes the rendering a little).

The ridge's *tint* — the light's colour against the albedo's, the factors' brightness kept
(log factors summing to zero) — is then chosen by the whole posterior (:func:`tint_best_on_ridge`).
Nothing else moves it: the chain's ridge move scales every channel alike, the mode finder counts
the image at 1/T on a real photo (where a tint that gains a few thousand nats of image is a
few nats of its objective), and the priors' best factors are rejected whole where the ridge is not
exact for the image (the fixed colours of rendered eyes and teeth change with the light). Left
there, a photo's skin tone is split into a grey-green albedo under a red light (Grace Hopper with
ICT-FaceKit, the defaults: albedo 0.69, 0.71, 0.62 on the cheeks under an exposure of 1.47, 0.90,
0.83; with the tint's step 0.89, 0.68, 0.49 under 1.13, 0.94, 1.03 — her photo's skin 0.86, 0.54,
0.39 —, the geometry the same). The brightness stays where the fit and the priors put it: there the eyes' and
teeth's fixed albedos would decide the skin's lightness alone.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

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


#: the tint's grid (log factor units: 0.1 %, far below a colour difference anyone sees)
TINT_STEP = 1e-3
#: an orthonormal basis (3, 2) of the log factors that sum to zero: the ridge's tint, brightness kept
TINT_BASIS = np.array([[1.0, -1.0, 0.0], [1.0, 1.0, -2.0]]).T / np.array([np.sqrt(2.0), np.sqrt(6.0)])


def tint_best_on_ridge(problem, state):
    """``state`` moved along the ridge's tint (log factors z, Σz = 0, within ±:data:`RIDGE_BOUND`) to
    where the log posterior (prior + image; the landmarks do not change) is highest: L-BFGS-B from
    no move over :data:`TINT_BASIS`' two coordinates, rounded to :data:`TINT_STEP`; ``state`` where
    no move raises it. The image is counted in full, as every appearance move of the chain counts
    it. Returns (state, z (3,))."""
    def posterior(s):
        return problem.log_prior(s) + problem.log_image(s)
    base = posterior(state)
    if not np.isfinite(base):
        return state, np.zeros(3)

    def loss(u):
        v = posterior(moved_along_ridge(problem, state, TINT_BASIS @ u)) - base
        return -v if np.isfinite(v) else 1e30
    res = minimize(loss, np.zeros(2), method="L-BFGS-B", bounds=[(-RIDGE_BOUND, RIDGE_BOUND)] * 2)
    # to TINT_STEP in the coordinates: the optimiser's finite differences end a rounding's width
    # apart on different machines (numpy 1 and 2), the grid makes them the same move
    u = np.round(res.x / TINT_STEP) * TINT_STEP
    z = TINT_BASIS @ u
    if not u.any() or loss(u) >= 0.0:
        return state, np.zeros(3)
    return moved_along_ridge(problem, state, z), z


__all__ = ["RIDGE_BOUND", "TINT_BASIS", "TINT_STEP", "moved_along_ridge", "prior_best_factors", "prior_best_on_ridge",
           "tint_best_on_ridge"]
