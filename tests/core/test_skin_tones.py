"""Skin tones of every person: the colour model for models without one reaches every Monk Skin
Tone within 2σ, and the exposure prior with its albedo–light ridge lets a fit reach a dark or a
light skin instead of the model's mean under a dimmed or brightened light."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from momo_prt.core.fitting.mcmc.proposals import AlbedoRidge
from momo_prt.core.fitting.problem.light_solver import solve_light
from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.fitting.running.run import FitRun
from momo_prt.core.render.exposure import EXPOSURE_JACOBIAN, exposure, exposure_jacobian, exposure_log_prior, exposure_residuals
from momo_prt.core.model.skin_tones import (FACIAL_SKIN_LAB, facial_skin_albedos, lab_to_srgb, mahalanobis,
                                            monk_albedos, skin_tone_modes, srgb_to_lab, srgb_to_linear)
from momo_prt.core.model.smooth_color import smooth_color_model
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer
from momo_prt.core.synthetic import cheek_coefficients, cheek_vertices, skin_tone_target, synthesize


@pytest.fixture(scope="module")
def skin_model(fake_ao):
    face = synthesize("low", 0, fake_ao).deluminated.truncate(10, 10, 0).neutral()
    return replace(face, color=smooth_color_model(face.points, face.triangles, 21))


def coefficients_of(color, albedo):
    """The standardised coefficients of a constant albedo (3,) on every vertex, and the residual."""
    n = len(color.mean) // 3
    d = np.tile(albedo, n) - color.mean
    B = np.asarray(color.basis)
    c = B.T @ d / np.sqrt(color.variance)
    return c, np.abs(d - B @ (c * np.sqrt(color.variance))).max()


def test_the_swatches_are_the_published_scale_linearised():
    a = monk_albedos()
    assert a.shape == (10, 3)
    assert (np.diff(a.mean(1)) <= 0.03).all()        # lightest first, darker down the scale (MST 3 ≈ MST 2)
    np.testing.assert_allclose(srgb_to_linear([0.0, 0.04045, 1.0]), [0.0, 0.04045 / 12.92, 1.0])
    np.testing.assert_allclose(a[0], np.array([0xf6, 0xed, 0xe4]) / 255)
    mean, V, var = skin_tone_modes()
    np.testing.assert_allclose(V.T @ V, np.eye(3), atol=1e-12)
    assert (np.diff(var) < 0).all()


def test_every_skin_tone_is_within_two_sigma_of_the_colour_prior(skin_model):
    """Each MST swatch, as a constant albedo on the whole face, lies in the model's span and at
    most 2σ (Mahalanobis over all its coefficients) from its mean; the previous model's mean
    brightness (σ 7.5 %) put the darkest skins tens of σ away."""
    color = skin_model.color
    for k, a in enumerate(monk_albedos()):
        c, residual = coefficients_of(color, a)
        assert residual < 1e-9, k          # constant fields: in the span exactly
        assert np.linalg.norm(c) <= 2.0, (k, np.linalg.norm(c))
    for a in facial_skin_albedos():             # measured facial skin, redder than the swatches
        c, residual = coefficients_of(color, a)
        assert residual < 1e-9 and np.linalg.norm(c) <= 2.0, (a, np.linalg.norm(c))
    assert mahalanobis(monk_albedos()).max() <= 1.72
    assert mahalanobis(facial_skin_albedos()).max() <= 1.74


def test_the_hue_of_measured_facial_skin_is_in_the_model_and_brighter_than_white_is_not_cheaper():
    """The swatches alone are nearly collinear (third σ 0.015): a ruddy face as a photo shows it
    (Grace Hopper's cheeks, sRGB 0.86, 0.54, 0.39: CIELAB a* 27) lay 6σ away and a white albedo
    brighter than white (its fit then: 1.37, 1.22, 1.08) only 3σ — the fit took the second under
    a dim red light. With the measured redness and yellowness spread the ruddy skin lies within
    2.5σ, no further than the white one plus 0.5σ (which the albedo bound excludes:
    test_the_albedo_bound_is_zero_inside_and_a_wall_outside); the CIELAB conversions round-trip."""
    ruddy, white = mahalanobis([(0.86, 0.54, 0.39), (1.37, 1.22, 1.08)])
    assert ruddy < 2.5 and white < 3.0 and ruddy - white < 0.5, (ruddy, white)
    # the swatches' own spread: what the model was before the hue
    a = monk_albedos()
    w = np.linalg.eigvalsh(np.cov(a.T))
    z = np.linalg.eigh(np.cov(a.T))[1].T @ (np.array([0.86, 0.54, 0.39]) - a.mean(0)) / np.sqrt(w * 1.21)
    assert np.linalg.norm(z) > 5.5
    np.testing.assert_allclose(lab_to_srgb(srgb_to_lab(a)), a, atol=1e-12)
    np.testing.assert_allclose(srgb_to_lab([1.0, 1.0, 1.0]), [100.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(srgb_to_lab([0.0, 0.0, 0.0]), [0.0, 0.0, 0.0], atol=1e-9)
    lab = srgb_to_lab(facial_skin_albedos())
    np.testing.assert_allclose(lab, FACIAL_SKIN_LAB, atol=1e-9)      # in gamut: exact
    mean, V, var = skin_tone_modes()
    assert (np.sqrt(var) > [0.5, 0.08, 0.04]).all()


def test_the_exposure_is_the_irradiance_facing_the_camera_and_its_prior_the_rows_it_claims():
    """e = the Lambert SH shading of a normal facing the camera (+z) / that of a DC-1 light, summed
    term by term; the residuals are linear in the light with the Jacobian given; zero at a white,
    DC-1 light."""
    rng = np.random.default_rng(3)
    L = np.zeros((9, 3))
    L[0] = [1.3, 1.1, 0.8]
    L[1:] = rng.normal(0, 0.2, (8, 3))
    from momo_prt.core.render import sh
    n = np.array([0.0, 0.0, 1.0])
    shade = (sh.LAMBERT_KERNEL[:, None] * sh.basis(n, 9)[:, None] * L).sum(0)
    unit = np.zeros((9, 3))
    unit[0] = 1.0
    np.testing.assert_allclose(exposure(L), shade / (sh.LAMBERT_KERNEL[0] * sh.Y00), rtol=1e-12)
    r = exposure_residuals(L)
    J = exposure_jacobian(9)
    np.testing.assert_allclose(r, J @ L.ravel() - EXPOSURE_JACOBIAN @ np.ones(3), atol=1e-12)
    np.testing.assert_allclose(r, EXPOSURE_JACOBIAN @ (exposure(L) - 1.0), atol=1e-12)
    assert exposure_log_prior(L) == pytest.approx(-0.5 * (r * r).sum())
    assert exposure_log_prior(unit) == 0.0
    np.testing.assert_allclose(exposure_residuals(unit * 1.2)[1:], 0.0, atol=1e-12)   # brighter, not tinted


def target(model, albedo, size=128):
    c, _ = coefficients_of(model.color, albedo)
    L = np.zeros((9, 3))
    L[0], L[1], L[3] = 1.0, 0.3, -0.3
    truth = RenderParameter.default_square().with_image_size(ImageSize(size, size)).with_pose(
        Pose(1.0, (0, 0, -950), yaw=0.3)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance(tuple(np.zeros(model.shape.rank)), tuple(c)))
    r = MoMoRenderer(model)
    img = r.render(truth)
    img = np.where(img[..., 3:] > 0, img, np.array([0.3, 0.35, 0.45, 1.0]))
    return img, r.render_landmarks(truth), truth


def test_the_ridge_keeps_the_rendering_and_scales_albedo_and_light(skin_model):
    img, lms, truth = target(skin_model, monk_albedos()[5])
    ridge = AlbedoRidge(skin_model.color)
    r = MoMoRenderer(skin_model)
    moved = ridge.moved(truth, np.log([1.3, 0.7, 1.2]))
    a, b = r.render(moved), r.render(truth)
    face = b[..., 3] > 0
    d = np.abs(a - b)[face][:, :3]
    assert d.max() < 1e-9                  # each spatial mode is one channel's: the scaled albedo is in the span
    np.testing.assert_allclose(moved.environment_map.array, truth.environment_map.array / [1.3, 0.7, 1.2])
    albedo = lambda p: r.colors(p.momo).reshape(-1, 3)      # noqa: E731
    np.testing.assert_allclose(albedo(moved), albedo(truth) * [1.3, 0.7, 1.2], atol=1e-9)


def test_the_light_solver_with_the_prior_still_recovers_the_true_light(skin_model):
    img, lms, truth = target(skin_model, monk_albedos()[4])
    r = MoMoRenderer(skin_model)
    free = solve_light(r, truth, img).array
    with_prior = solve_light(r, truth, img, exposure=True).array
    np.testing.assert_allclose(free, truth.environment_map.array, atol=1e-6)
    np.testing.assert_allclose(with_prior, truth.environment_map.array, atol=1e-3)   # thousands of pixels outweigh it


def fitted_albedo(model, p):
    return MoMoRenderer(model).colors(p.momo).reshape(-1, 3).mean(0)


@pytest.mark.parametrize("mst", [3, 6, 9])
def test_a_fit_reaches_light_and_dark_skin_with_the_exposure_prior(skin_model, mst):
    """A face of skin tone MST 3 / 6 / 9 (true light DC 1): with the exposure prior the fitted
    albedo is the skin's (within 0.02 + 15 % per channel of the face's mean albedo: a dark skin's
    pixels are hardly brighter than the pixel σ) and the light's DC term stays near 1; without it (the reference's posterior) the albedo stays near the model's mean (0.50,
    0.58, 0.50) and the light compensates."""
    img, lms, truth = target(skin_model, monk_albedos()[mst - 1])
    true = fitted_albedo(skin_model, truth)
    out = {}
    for with_prior in (True, False):
        o = FitOptions(iterations=600, landmark_iterations=200, n_shape=10, n_color=21, n_expression=0,
                       mode_finder=False, exposure_prior=with_prior)
        run = FitRun(FitSetup(skin_model, img, lms, o))
        run.run()
        out[with_prior] = (fitted_albedo(skin_model, run.best), run.best.environment_map.array[0])
    albedo, l0 = out[True]
    assert (np.abs(albedo - true) < 0.02 + 0.15 * true).all(), (albedo, true)
    assert np.abs(l0 - 1.0).max() < 0.25
    off, l0_off = out[False]
    assert np.abs(off / true - 1).max() > 0.3          # the test can fail: without the prior it does
    assert np.abs(l0_off - 1.0).max() > 0.3


def test_the_albedo_bound_is_zero_inside_and_a_wall_outside(skin_model):
    """The albedo's physical bound: exactly 0 for albedos in [0, 1] (fits that stay inside are
    unchanged bit for bit), −½ Σ (excess / 0.01)² outside, in the one-photo posterior's prior and
    not with ``reference_bugs``."""
    from momo_prt.core.fitting.problem.evaluators import ALBEDO_BOUND_SDEV, albedo_bound_log_value
    from momo_prt.core.fitting.problem.photos import OnePhoto
    assert albedo_bound_log_value(np.full((5, 3), 0.5)) == 0.0
    assert albedo_bound_log_value(np.array([[0.0, 1.0, 0.3]])) == 0.0
    a = np.array([[1.05, 0.5, -0.02], [0.2, 1.0, 0.9]])
    expected = -0.5 * ((0.05 / ALBEDO_BOUND_SDEV) ** 2 + (0.02 / ALBEDO_BOUND_SDEV) ** 2)
    assert albedo_bound_log_value(a) == pytest.approx(expected, rel=1e-12)
    img, lms, truth = target(skin_model, monk_albedos()[4])
    o = FitOptions(iterations=10, landmark_iterations=10, n_shape=10, n_color=21, n_expression=0, mode_finder=False)
    problem = OnePhoto(FitSetup(skin_model, img, lms, o))
    inside = problem.log_prior(truth)
    assert problem.terms.log_albedo_bound(truth) == 0.0
    r = MoMoRenderer(skin_model)
    c, _ = coefficients_of(skin_model.color, np.array([1.2, 1.0, 0.9]))        # brighter than white
    white = truth.with_momo(truth.momo.copy_with(color=tuple(c)))
    n = skin_model.n_vertices
    bound = problem.terms.log_albedo_bound(white)
    assert bound == pytest.approx(-0.5 * n * (0.2 / ALBEDO_BOUND_SDEV) ** 2, rel=1e-6)
    assert np.abs(r.colors(white.momo).reshape(-1, 3) - [1.2, 1.0, 0.9]).max() < 1e-9
    assert problem.log_prior(white) < inside - 1e4
    ref = OnePhoto(FitSetup(skin_model, img, lms, replace(o, reference_bugs=True)))
    assert ref.terms.log_albedo_bound(white) == 0.0


@pytest.fixture(scope="module")
def built_in(fake_ao):
    """The built-in face as ``synth --skin-tones`` writes it (its true albedo), and its cheeks' vertices."""
    return synthesize("low", 0, fake_ao, skin_tones=True).deluminated, cheek_vertices("low")


def test_the_built_in_face_reaches_every_skin_tone_on_its_cheeks_within_two_sigma(built_in, fake_ao):
    """The built-in face's colour model holds the skin-tone modes (the same Monk-scale model,
    times its mean albedo's pattern): every MST swatch and every
    measured facial centroid, as the cheeks' mean albedo, lies within 2σ (coefficients of least
    norm; measured 1.90σ at most, MST 1). The default model (``skin_tones=False``: a 7.5 %
    brightness mode) put MST 1 13σ and MST 10 9σ away — the check can fail."""
    face, cheeks = built_in
    for name, albedos in (("MST", monk_albedos()), ("facial", facial_skin_albedos())):
        d = [np.linalg.norm(cheek_coefficients(face.color, cheeks, a)) for a in albedos]
        assert max(d) <= 2.0, (name, np.round(d, 2))
    old = synthesize("low", 0, fake_ao, skin_tones=False).deluminated
    d = [np.linalg.norm(cheek_coefficients(old.color, cheeks, a)) for a in monk_albedos()]
    assert min(d[:5]) > 5.0 and d[-1] > 5.0, np.round(d, 2)
    albedo = np.asarray(face.color.mean).reshape(-1, 3)
    np.testing.assert_allclose(albedo[cheeks].mean(0), [0.714, 0.554, 0.488], atol=2e-3)   # the skin model's mean, redder cheeks
    assert face.color.variance[0] > 100 * face.color.variance[3]                           # the skin tones lead


def fit_cheeks(face, cheeks, albedo, n_color=10):
    """A default chain's fit (600 iterations) of ``face`` whose cheeks have the mean ``albedo``
    under a light of DC 1: (the true cheek albedo, the fitted one, the fitted light's DC term)."""
    model = face.truncate(10, n_color, 0).neutral()
    img, lms, truth = skin_tone_target(model, cheeks, albedo)
    r = MoMoRenderer(model)
    cheek = lambda p: r.colors(p.momo).reshape(-1, 3)[cheeks].mean(0)      # noqa: E731
    o = FitOptions(iterations=600, landmark_iterations=200, n_shape=10, n_color=n_color, n_expression=0,
                   mode_finder=False)
    run = FitRun(FitSetup(model, img, lms, o))
    run.run()
    return cheek(truth), cheek(run.best), run.best.environment_map.array[0]


@pytest.mark.parametrize("mst", [2, 9])
def test_the_built_in_face_fits_light_and_dark_skin_under_the_true_light(built_in, fake_ao, mst):
    """A built-in face of skin tone MST 2 / 9 on its cheeks (true light DC 1), the chain alone (the
    default for one photo), 30 colour modes, ``synth --skin-tones``: the cheek albedo is the truth's within 0.03 + 15 % per
    channel and the light's DC term within 0.15 of 1 (measured: MST 9 0.28, 0.21, 0.18 for 0.23,
    0.19, 0.16, DC 0.87; MST 2 DC 1.04–1.11) — the chain's albedo–light move is exact on it. The
    default model (no move: its mean's pattern is not in its first modes) fitted MST 9 as 0.57,
    0.41, 0.35 under a light of DC 0.51–0.54 and MST 2 as 0.67, 0.49, 0.45 under 1.51–1.66 — the
    check can fail."""
    face, cheeks = built_in
    true, fitted, l0 = fit_cheeks(face, cheeks, monk_albedos()[mst - 1], 30)
    print("MST", mst, "true", true, "fitted", fitted, "light DC", l0)
    np.testing.assert_allclose(true, monk_albedos()[mst - 1], atol=1e-6)
    assert (np.abs(fitted - true) < 0.03 + 0.15 * true).all(), (fitted, true)
    assert np.abs(l0 - 1.0).max() < 0.15, l0
    old = synthesize("low", 0, fake_ao, skin_tones=False).deluminated
    true, fitted, l0 = fit_cheeks(old, cheeks, monk_albedos()[mst - 1], 30)
    assert np.abs(l0 - 1.0).max() > 0.3 and (np.abs(fitted - true) > 0.15 * true).any(), (fitted, true, l0)


def test_the_skin_tones_span_survives_occlusion_delumination_and_the_model_file(fake_ao, tmp_path):
    """The built-in face's first three colour modes hold its mean albedo scaled per channel (the
    chain's albedo–light move is exact at 3 modes and more), in ``face.h5`` (colours ⊙ AO) and
    ``face_deluminated.h5`` as written (float32), and in the model ``Deluminate Model`` learns
    from ``face.h5`` (the "expected" method keeps the block); a plain re-diagonalisation loses
    it (the check can fail), and the default colour model never had it below all 40 modes."""
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.model.albedo_span import scaled_mean_rank
    from momo_prt.core.model.transfer_model import LinearTransferModel, model_fingerprint
    from momo_prt.core.prt.delumination import deluminate
    from momo_prt.core.render import sh
    from momo_prt.core.synthetic import occluded_color_model, write_synthetic
    paths = write_synthetic(tmp_path, "low", 0, fake_ao, skin_tones=True)
    face, delum = read_model(paths["face"]), read_model(paths["deluminated"])
    ao = np.random.default_rng(8).uniform(0.5, 1.0, face.n_vertices)
    T0 = (ao * np.pi * sh.Y00)[:, None]
    tm = LinearTransferModel(T0, np.zeros((1, face.n_vertices, 1)), 1, model_fingerprint(face, 1))
    learnt = deluminate(face, tm)
    for name, m in (("face.h5", face), ("face_deluminated.h5", delum), ("deluminated", learnt)):
        assert scaled_mean_rank(m.color.mean, m.color.basis) == 3, name
        assert all(AlbedoRidge(m.truncate(10, k, 0).color).exact for k in (3, 10, 40)), name
        assert not AlbedoRidge(m.truncate(10, 2, 0).color).exact, name
    plain = occluded_color_model(delum.color, ao)                 # no leading block: mixed by the SVD
    assert scaled_mean_rank(plain.mean, plain.basis) != 3
    old = synthesize("low", 0, fake_ao, skin_tones=False).deluminated
    assert scaled_mean_rank(old.color.mean, old.color.basis) in (None, 40)


def test_the_skin_tone_colour_model_leads_with_its_skin_tones_and_keeps_the_rest_in_range(fake_ao):
    """Orthonormal modes, variances largest first, the three skin-tone modes leading. Their
    Gaussian reaches past [0, 1] (the fit's albedo bound holds the albedo there; synthetic targets
    draw from the prior restricted to it); every later mode stays in [0, 1] at ±3σ, and prior draws
    (clipped at 3σ) leave it on few vertices (measured 9.6 % on average at the medium level: the
    sclera and the skin at the scale's light end); a bounded draw never does."""
    from momo_prt.core.synthetic import synthesize as synth
    face = synth("low", 0, fake_ao, skin_tones=True).deluminated
    c = face.color
    U = np.asarray(c.basis)
    np.testing.assert_allclose(U.T @ U, np.eye(c.rank), atol=1e-9)
    assert np.all(np.diff(c.variance) <= 0) and c.variance[2] > 10 * c.variance[3]
    for k in range(3, c.rank):
        for sign in (-3.0, 3.0):
            x = c.mean + sign * c.std[k] * U[:, k]
            assert 0.0 <= x.min() and x.max() <= 1.0, (k, sign)
    rng = np.random.default_rng(0)
    samples = [face.colors(np.clip(rng.standard_normal(c.rank), -3, 3)) for _ in range(20)]
    outside = np.mean([((s < 0) | (s > 1)).mean() for s in samples])
    assert 0.0 < outside < 0.15, outside
    bounded = [face.colors(c.sample_coefficients(rng, (0.0, 1.0))) for _ in range(20)]
    assert all(0.0 <= b.min() and b.max() <= 1.0 for b in bounded)
    assert face.sample(rng).color.shape == (c.rank,) and 0.0 <= face.colors(face.sample(rng).color).min()


def test_the_mode_finder_settles_a_state_along_the_exact_ridge_where_the_priors_are_highest(fake_ao):
    """``PhotoSystem.settled``: on the skin-tone built-in face (its ridge exact for every channel
    alike) a state moved off along the ridge is moved back — the same rendering (to rounding, where it is not clipped at 1),
    a higher log prior, the
    light's exposure nearer 1; on the default model (its ridge inexact below 40 modes) there is no
    such move (None), and the Levenberg–Marquardt driver keeps a settled state only if the
    posterior rises (``levenberg_marquardt.settled``)."""
    from momo_prt.core.fitting.mode.levenberg_marquardt import settled
    from momo_prt.core.fitting.mode.photo_system import PhotoSystem
    from momo_prt.core.fitting.problem.terms import PhotoTerms
    from momo_prt.core.render.exposure import exposure
    from momo_prt.core.uncertainty.posterior import calibration_targets
    for skin in (True, False):
        model = synthesize("low", 0, fake_ao, skin_tones=skin).face.truncate(10, 10, 0).neutral()
        img, lms, truth = calibration_targets(model, 1, 7)[0]
        system = PhotoSystem(PhotoTerms(FitSetup(model, img, lms, FitOptions(iterations=0, n_shape=10, n_color=10,
                                                                            n_expression=0))))
        if not skin:
            assert system.settled(truth) is None
            continue
        ridge = AlbedoRidge(model.color)
        assert ridge.exact and not ridge.per_channel        # every channel alike: its other modes are not one channel's
        off = ridge.moved(truth, np.log(0.65))              # a darker albedo under a 1.5× light
        q = system.settled(off)
        r = MoMoRenderer(model)
        a, b = r.render(q), r.render(off)
        unclipped = (a[..., :3] < 0.999) & (b[..., :3] < 0.999)          # the rendering clips at 1
        assert unclipped.mean() > 0.9 and np.abs(a - b)[..., :3][unclipped].max() < 1e-9
        assert system.terms.log_prior(q) > system.terms.log_prior(off)
        assert abs(exposure(q.environment_map.array).mean() - 1) < abs(exposure(off.environment_map.array).mean() - 1)
        vals = system.values(off)
        state, v, value = settled(system, off, vals, sum(vals))
        assert value == sum(v)
        assert state is q or sum(v) > sum(vals)
        assert sum(v) >= sum(vals)


def test_the_tint_step_gives_the_light_its_colour_back_and_keeps_the_rendering(skin_model):
    """``tint_best_on_ridge``: a state whose albedo took a tint its light gives back (per-channel
    factors 1.35, 0.9, 0.82 — brightness kept) renders as the truth does, so only the priors can
    tell them apart: the step moves it back to a nearly white light (each tint residual within 1σ
    from 3.0, −1.1, −2.0) at the same rendering and brightness, the posterior higher."""
    from momo_prt.core.fitting.problem.exposure import TINT_BASIS, tint_best_on_ridge
    from momo_prt.core.fitting.problem.photos import problem_of
    img, lms, truth = target(skin_model, monk_albedos()[5])
    ridge = AlbedoRidge(skin_model.color)
    z = np.log([1.35, 0.9, 0.82])
    z -= z.mean()
    np.testing.assert_allclose(TINT_BASIS.T @ TINT_BASIS, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(TINT_BASIS.sum(0), 0.0, atol=1e-12)
    off = ridge.moved(truth, z)
    problem = problem_of(FitSetup(skin_model, img, lms, FitOptions(iterations=0, n_shape=10, n_color=21, n_expression=0)))
    start = problem.state_of([off])
    moved, dz = tint_best_on_ridge(problem, start)
    q = problem.photo_states(moved)[0]
    assert abs(dz.sum()) < 1e-12
    r = MoMoRenderer(skin_model)
    face = r.render(off)[..., 3] > 0
    assert np.abs(r.render(q) - r.render(off))[face].max() < 1e-9
    before, after = exposure_residuals(off.environment_map.array), exposure_residuals(q.environment_map.array)
    assert np.abs(before[1:]).max() > 1.9 and np.abs(after[1:]).max() < 1.0, (before, after)
    np.testing.assert_allclose(np.log(exposure(q.environment_map.array)).mean(),
                               np.log(exposure(off.environment_map.array)).mean(), atol=1e-9)
    post = lambda s: problem.log_prior(s) + problem.log_image(s)      # noqa: E731
    assert post(moved) > post(start)
    again, dz2 = tint_best_on_ridge(problem, moved)     # at the best already: no move
    assert np.abs(dz2).max() < 0.05


@pytest.mark.parametrize("skin", [True, False])
def test_a_fit_result_has_its_tint_chosen_by_the_posterior(fake_ao, skin):
    """The fit engine makes the tint's step on its result: from a start under a tinted light (the
    light solve and the landmark stage off, two chain iterations: nothing else moves it far), the
    result sits where the posterior's tint is highest — a further step gains next to nothing — on
    the skin-tone face (an exact ridge: the priors alone decide, and bring the light back to nearly
    white) and on the default face (its PCA colour model's ridge inexact: the image takes part; with
    the priors' move alone a further step gained 47 nats, z up to 0.17; the moves compose only
    nearly there, hence a few nats left)."""
    from momo_prt.core.fitting.problem.exposure import tint_best_on_ridge
    from momo_prt.core.fitting.problem.photos import problem_of
    from momo_prt.core.uncertainty.posterior import calibration_targets
    model = synthesize("low", 0, fake_ao, skin_tones=skin).face.truncate(10, 10, 0).neutral()
    img, lms, truth = calibration_targets(model, 1, 7)[0]
    z = np.log([1.35, 0.9, 0.82] if skin else [1.12, 0.97, 0.93])     # the PCA model's colour inside its box
    off = AlbedoRidge(model.color).moved(truth, z - z.mean())
    o = FitOptions(iterations=2, n_shape=10, n_color=10, n_expression=0, with_pose_initialization=False,
                   with_shl_optimizer=False, image_evidence=False, mode_finder=False, seed=3)
    setup = FitSetup(model, img, lms, o, None, off)
    result = FitRun(setup).run()
    problem = problem_of(setup)
    post = lambda s: problem.log_prior(s) + problem.log_image(s)      # noqa: E731
    for best in (result.best, result.best_posterior):
        state = problem.state_of([setup.to_fitting_image(best)])
        again, dz = tint_best_on_ridge(problem, state)
        gain, tol = (0.5, 0.02) if skin else (5.0, 0.06)
        assert post(again) - post(state) < gain and np.abs(dz).max() < tol, (skin, dz)
        if skin:
            assert np.abs(exposure_residuals(best.environment_map.array)[1:]).max() < 1.5
    assert np.abs(exposure_residuals(off.environment_map.array)[1:]).max() > (1.9 if skin else 1.2)
