"""Blendshape expression models (named, bounded weights: ICT's ARKit shapes, SFM's six): the
prior, the bounded proposals, and fits that recover a blendshape expression."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from momo_prt.core.fitting.problem import evaluators
from momo_prt.core.fitting.problem.terms import PhotoTerms
from momo_prt.core.fitting.mode.levenberg_marquardt import LevenbergMarquardt
from momo_prt.core.fitting.mode.photo_system import PhotoSystem
from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.fitting.mcmc.proposals import reflect_into_unit
from momo_prt.core.fitting.running.run import run_fit
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.model.morphable import PCAModel
from momo_prt.core.synthetic import synthesize
from momo_prt.core.render.params import MoMoInstance
from momo_prt.core.uncertainty.posterior import calibration_targets
from momo_prt.core.steps import drive


def test_blendshape_prior_is_a_normalised_density_on_the_unit_interval():
    w = np.linspace(0, 1, 2001)
    density = np.exp([evaluators.blendshape_log_prior([x]) for x in w])
    integral = float(((density[1:] + density[:-1]) / 2).sum() * (w[1] - w[0]))       # trapezoid rule
    assert integral == pytest.approx(1.0, abs=1e-6)
    assert evaluators.blendshape_log_prior([-1e-9]) == -math.inf == evaluators.blendshape_log_prior([1.0 + 1e-9])
    both = evaluators.prior_log_value([0.5], [0.1], [0.2, 0.3], blendshapes=True)
    assert both == pytest.approx(evaluators.prior_log_value([0.5], [0.1]) + evaluators.blendshape_log_prior([0.2, 0.3]))


def test_reflected_moves_stay_inside_and_keep_the_uniform_density():
    """A symmetric proposal keeps the uniform distribution stationary: pairs (a, b) with a uniform
    and b proposed from a are symmetric in distribution (detailed balance)."""
    assert np.allclose(reflect_into_unit(np.array([-0.3, 0.2, 1.4, 2.3, -1.9])), [0.3, 0.2, 0.6, 0.3, 0.1])
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 1, 400000)
    b = reflect_into_unit(a + rng.normal(0, 0.4, a.size))
    assert b.min() >= 0 and b.max() <= 1
    H, _, _ = np.histogram2d(a, b, bins=8, range=[[0, 1], [0, 1]])
    assert np.abs(H - H.T).max() < 5 * np.sqrt(H.max())
    hist, _ = np.histogram(b, bins=10, range=(0, 1))
    assert np.abs(hist / a.size - 0.1).max() < 0.003


@pytest.fixture(scope="module")
def blend_model(fake_ao):
    """The built-in face with its 8 expression modes turned into full-strength blendshapes
    (2 σ each), as a converted ICT or SFM model carries them."""
    m = synthesize("low", 0, fake_ao).face.truncate(10, 10, 8)
    e = m.expression
    deltas = np.asarray(e.basis, np.float64) * e.std * 2.0
    norms = np.linalg.norm(deltas, axis=0)
    names = ("smile", "frown", "jawOpen", "pucker", "browUp", "browDown", "squint", "puff")
    return replace(m, expression=PCAModel(e.mean, deltas / norms, norms ** 2, 0.0, "blendshapes", names))


def _target(model, weights):
    img, lms, truth = calibration_targets(model.neutral(), 1, 3)[0]
    from momo_prt.core.render.renderer import MoMoRenderer
    truth = truth.with_momo(MoMoInstance(truth.momo.shape, truth.momo.color, tuple(weights), truth.momo.model_uri))
    r = MoMoRenderer(model)
    img = r.render(truth)
    img[img[..., 3] == 0, :3] = [0.35, 0.4, 0.45]
    img[..., 3] = 1.0
    return np.round(img * 255) / 255, r.render_landmarks(truth), truth


@pytest.mark.slow
def test_a_fit_recovers_a_blendshape_expression_within_bounds(blend_model):
    truth_w = [0.8, 0, 0.6, 0, 0, 0, 0, 0]
    img, lms, truth = _target(blend_model, truth_w)
    setup = FitSetup(blend_model, img, lms, FitOptions(iterations=1500, n_shape=10, n_color=10, mode_finder=True,
                                                       mode_finder_iterations=15))
    assert setup.n_expression == 8 and setup.expression_kind == "blendshapes"     # all by default
    result = run_fit(setup)
    w = np.asarray(result.best.momo.expression)
    assert w.min() >= 0 and w.max() <= 1
    assert abs(w[0] - 0.8) < 0.3 and abs(w[2] - 0.6) < 0.3, w
    assert np.delete(w, [0, 2]).max() < 0.4, w


def test_the_mode_finder_keeps_weights_in_bounds_and_raises_the_posterior(blend_model):
    img, lms, truth = _target(blend_model, [0, 0, 0.9, 0, 0, 0.5, 0, 0])
    setup = FitSetup(blend_model, img, lms, FitOptions(iterations=0, n_shape=10, n_color=10))
    terms = PhotoTerms(setup)
    finder = LevenbergMarquardt(PhotoSystem(terms), 12)
    start = setup.initial_parameters
    previous = [sum(finder.system.values(start))]

    def check(step):
        w = np.asarray(step.params.momo.expression)
        assert w.min() >= 0 and w.max() <= 1
        assert step.log_posterior >= previous[-1]
        previous.append(step.log_posterior)
    mode, values = drive(finder.steps(start), check)
    assert math.isfinite(sum(values)) and sum(values) > sum(finder.system.values(start)) + 50


def test_the_transfer_model_of_a_blendshape_model_is_trained_on_weights_in_the_unit_interval(blend_model):
    """Its faces' weights are uniform in [0, 1] (where a fit can go), and an exactly linear 'bake'
    in (α, w) is recovered — the PRT renderer then shades a blendshape fit."""
    from momo_prt.core.prt.transfer_model import build, sample_betas
    w = sample_betas(8, 400, 0, blendshapes=True)
    assert w.min() >= 0 and w.max() <= 1 and abs(w.mean() - 0.5) < 0.02
    rng = np.random.default_rng(0)
    m = blend_model.truncate(3, 3, 8)
    N = m.n_vertices
    T0, T, E = rng.standard_normal((N, 9)), rng.standard_normal((3, N, 9)), rng.standard_normal((8, N, 9))
    W = np.hstack([m.shape.deltas[:, :3], m.expression.deltas])

    def linear_bake(points, triangles, normals):
        coef, *_ = np.linalg.lstsq(W, (points - m.shape_points()).ravel(), rcond=None)
        return T0 + np.einsum("k,knc->nc", coef[:3], T) + np.einsum("j,jnc->nc", coef[3:], E)
    tm = build(m, 3, 24, linear_bake, backend="analytic", seed=2, n_expression=8)
    np.testing.assert_allclose(tm.E, E, atol=1e-3)
    assert tm.held_out["transferRelRMS"] < 1e-4
