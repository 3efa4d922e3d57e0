"""The mode finder: its Jacobians against finite differences, block by block (local and PRT,
perspective and orthographic, with expressions, turned heads with silhouette pixels), and the
search itself (never lowers the posterior; with it off the fit is the reference's chain: test_fit_digest.py)."""
from __future__ import annotations

import numpy as np
import pytest

from momo_prt.core.fitting.problem.terms import PhotoTerms
from momo_prt.core.fitting.mode.levenberg_marquardt import LevenbergMarquardt
from momo_prt.core.fitting.mode.photo_system import PhotoSystem
from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.fitting.running.run import FitRun
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.synthetic import synthesize
from momo_prt.core.model.transfer_model import LinearTransferModel, model_fingerprint
from momo_prt.core.fitting.mode import jacobian as jac
from momo_prt.core.render.params import (ColorTransform, ImageSize, MoMoInstance, Pose, RenderParameter,
                                         SphericalHarmonicsLight)
from momo_prt.core.render.renderer import MoMoRenderer, PRTRenderer
from momo_prt.core.uncertainty.posterior import calibration_targets
from momo_prt.core.steps import drive


@pytest.fixture(scope="module")
def face(fake_ao):
    return synthesize("low", 0, fake_ao).face.truncate(6, 5, 3)


def _params(rng, yaw, orthographic, n_light=9):
    L = rng.normal(0, 0.3, (n_light, 3))
    L[0] += 1.5
    p = RenderParameter.default_square().with_image_size(ImageSize(96, 96)).with_pose(
        Pose(1.0, (20, -10, -900), roll=0.1, yaw=yaw, pitch=-0.1)).with_environment_map(
        SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance(tuple(rng.normal(0, 1, 6)), tuple(rng.normal(0, 1, 5)), tuple(rng.normal(0, 0.5, 3))))
    if orthographic:
        p = p.with_camera(p.camera.copy_with(orthographic=True, sensor_size=(225.0, 225.0)))
    return p.with_color_transform(ColorTransform((1.1, 0.9, 1.0), 0.8, (0.01, 0.0, 0.02)))


def _renderer(face, kind, rng):
    if kind == "local":
        return MoMoRenderer(face)
    tm = LinearTransferModel(rng.normal(0, 0.3, (face.n_vertices, 16)), rng.normal(0, 0.05, (4, face.n_vertices, 16)),
                             3, model_fingerprint(face, 4), E=rng.normal(0, 0.05, (2, face.n_vertices, 16)))
    return PRTRenderer(face, tm)


@pytest.mark.parametrize("kind", ["local", "prt"])
@pytest.mark.parametrize("orthographic", [False, True])
@pytest.mark.parametrize("yaw", [0.2, 1.1])
def test_pixel_jacobian_matches_finite_differences_for_every_block(face, kind, orthographic, yaw):
    rng = np.random.default_rng(int(yaw * 10) + 2 * orthographic + (kind == "prt"))
    r = _renderer(face, kind, rng)
    p = _params(rng, yaw, orthographic, 9 if kind == "local" else 16)
    blocks = jac.blocks_for(r, p)
    vis = r.visibility(p)
    lin = jac.linearise_pixels(r, p, blocks, vis)
    pixels, rgb = r.face_pixels(p)
    # at the state itself the fixed-visibility colours are the renderer's
    np.testing.assert_array_equal(lin.pixels, pixels)
    np.testing.assert_allclose(lin.rgb, rgb, atol=1e-12)
    # silhouette pixels (a background 4-neighbour) are among those checked
    mask = vis.mask()
    edge = mask & ~(np.roll(mask, 1, 0) & np.roll(mask, -1, 0) & np.roll(mask, 1, 1) & np.roll(mask, -1, 1))
    assert edge.sum() > 50
    h = 1e-6
    for name, sl in blocks.slices.items():
        for i in range(sl.start, sl.stop):
            d = np.zeros(blocks.size)
            d[i] = h
            fd = (jac.render_fixed(r, blocks.apply(p, d), vis) - jac.render_fixed(r, blocks.apply(p, -d), vis)) / (2 * h)
            scale = np.abs(fd).max()
            # every parameter moves the image, except the depth under an orthographic camera
            assert scale > 0 or (orthographic and name == "translation" and i == sl.stop - 1), (name, i)
            assert np.abs(lin.jacobian[:, :, i] - fd).max() <= 2e-5 * scale + 1e-12, (name, i - sl.start)


def test_landmark_jacobian_matches_finite_differences(face):
    from momo_prt.core.fitting.problem.landmark_model import LandmarkModel
    rng = np.random.default_rng(3)
    r = MoMoRenderer(face)
    p = _params(rng, 0.4, False)
    lm = LandmarkModel(face, list(face.landmarks)[:10])
    blocks = jac.blocks_for(r, p)
    win, J = jac.landmark_linearisation(lm, p, blocks)
    np.testing.assert_allclose(win, lm.window(p), atol=1e-9)
    h = 1e-6
    for i in range(blocks.geometry.stop):
        d = np.zeros(blocks.size)
        d[i] = h
        fd = (lm.window(blocks.apply(p, d)) - lm.window(blocks.apply(p, -d))) / (2 * h)
        np.testing.assert_allclose(J[:, :, i], fd, atol=1e-5 * max(1.0, np.abs(fd).max()))


@pytest.fixture(scope="module")
def model(fake_ao):
    return synthesize("low", 0, fake_ao).face.truncate(10, 10, 0).neutral()


@pytest.fixture(scope="module")
def targets(model):
    return [(np.round(img * 255) / 255, lms, truth) for img, lms, truth in calibration_targets(model, 2, 7)]


def test_mode_finder_never_lowers_the_posterior(model, targets):
    img, lms, truth = targets[1]
    setup = FitSetup(model, img, lms, FitOptions(iterations=0, n_shape=10, n_color=10, n_expression=0))
    terms = PhotoTerms(setup)
    finder = LevenbergMarquardt(PhotoSystem(terms), 15)
    start = setup.initial_parameters
    previous = sum(finder.system.values(start))
    seen = []

    def check(step):
        assert step.log_posterior >= (seen[-1].log_posterior if seen else previous)
        seen.append(step)
    mode, values = drive(finder.steps(start), check)
    accepted, previous = sum(s.accepted for s in seen), seen[-1].log_posterior
    assert accepted >= 3
    assert sum(values) == pytest.approx(previous, abs=1e-9)
    assert previous > sum(finder.system.values(start)) + 100


def test_the_truth_of_a_noise_free_target_is_a_mode(model, targets):
    """Started at the truth (8-bit target: the truth is not exactly the mode) the search stays."""
    from momo_prt.core.fitting.problem.metrics import ground_truth_errors
    for img, lms, truth in targets:
        setup = FitSetup(model, img, lms, FitOptions(iterations=0, n_shape=10, n_color=10, n_expression=0))
        finder = LevenbergMarquardt(PhotoSystem(PhotoTerms(setup)), 20)
        mode, values = drive(finder.steps(truth))
        assert 0 <= sum(values) - sum(finder.system.values(truth)) < 2.0
        assert ground_truth_errors(setup.renderer, mode, truth, img)["avgShapeError"] < 0.1


@pytest.mark.slow
def test_the_fit_with_the_mode_finder_reaches_the_truths_image_error_and_shape(model, targets):
    """From the landmarks alone (no chain), on two noise-free in-model targets: image error within
    1.2× the truth's (8-bit rounding) and shape error within the issue's aim, 0.35 mm — which the
    sharpening gives (without it these fits end 0.7–0.9 mm off along the flat posterior); the
    reference chain alone (10,000 iterations) stays at about 2× the truth's (docs/results.md)."""
    from momo_prt.core.fitting.problem.metrics import ground_truth_errors
    from momo_prt.core.fitting.running.progress import step_text
    unsharpened = []
    for img, lms, truth in targets:
        errors = {}
        for sharpen in (True, False):
            setup = FitSetup(model, img, lms, FitOptions(iterations=0, n_shape=10, n_color=10, n_expression=0,
                                                         mode_finder=True, mode_finder_sharpen=sharpen))
            run = FitRun(setup)
            steps = list(run.steps())
            phases = [step.phase for step in steps]
            assert "mode" in phases and "polish" not in phases and ("sharpen" in phases) == sharpen
            seconds = run.summary()["phase_seconds"]       # each stage's wall time, no other
            assert set(seconds) == set(phases) and all(t >= 0 for t in seconds.values())
            assert sum(seconds.values()) <= run.summary()["seconds"] + 0.01
            if sharpen:         # after the search; its own label and count in the status line
                first = phases.index("sharpen")
                assert "mode" not in phases[first:] and steps[first].iteration == 1
                assert step_text(steps[first]).startswith("mode finder (sharpened) · log posterior")
            errors[sharpen] = ground_truth_errors(setup.renderer, run.result.best, truth, img)
        ideal = ground_truth_errors(setup.renderer, truth, truth, img)
        assert errors[True]["avgImageError"] <= 1.2 * ideal["avgImageError"]
        assert errors[True]["avgShapeError"] < 0.35
        unsharpened.append(errors[False]["avgShapeError"])
    assert max(unsharpened) > 0.35


@pytest.mark.slow
def test_sharpening_leaves_a_fit_the_model_does_not_explain_closely_alone(model, targets):
    """A target with sensor noise (σ 0.05 per channel) leaves the mode's residual σ̂ near the pixel σ:
    no sharpened search, the same steps and result as with sharpening off."""
    from momo_prt.core.fitting.problem.terms import PhotoTerms, residual_sdev
    img, lms, truth = targets[0]
    noisy = img.copy()
    noisy[..., :3] = np.clip(img[..., :3] + np.random.default_rng(3).normal(0, 0.05, img[..., :3].shape), 0, 1)
    results = {}
    for sharpen in (True, False):
        setup = FitSetup(model, noisy, lms, FitOptions(iterations=0, n_shape=10, n_color=10, n_expression=0,
                                                       mode_finder=True, mode_finder_sharpen=sharpen))
        run = FitRun(setup)
        results[sharpen] = ([(s.iteration, s.log_image) for s in run.steps()], run.result.best)
    assert results[True] == results[False]
    assert residual_sdev(PhotoTerms(setup), results[True][1]) >= 0.7 * 0.043


def test_the_residual_sdev_of_the_truth_is_the_targets_rounding(model, targets):
    from momo_prt.core.fitting.problem.terms import PhotoTerms, residual_sdev
    img, lms, truth = targets[0]
    terms = PhotoTerms(FitSetup(model, img, lms, FitOptions(iterations=0, n_shape=10, n_color=10, n_expression=0)))
    assert 0.0005 < residual_sdev(terms, truth) < 1 / 255          # 8 bits: uniform ±½/255 → 0.0011
    assert terms.sharpened(0.01).image_evaluator.sigma == 0.01
    assert terms.sharpened(0.01).log_image(truth) > terms.log_image(truth)


def test_a_state_that_renders_nothing_ends_the_search_without_an_error(model, targets):
    img, lms, _ = targets[0]
    setup = FitSetup(model, img, lms, FitOptions(iterations=0, n_shape=10, n_color=10, n_expression=0))
    start = setup.initial_parameters
    away = start.with_pose(start.pose.with_translation((5000.0, 0.0, -1000.0)))      # beside the image
    assert setup.renderer.visibility(away).count == 0
    steps = LevenbergMarquardt(PhotoSystem(PhotoTerms(setup)), 5).steps(away)
    with pytest.raises(StopIteration) as stop:
        next(steps)
    mode, values = stop.value.value
    assert mode == away and values[2] == -np.inf


def test_holding_the_distance_leaves_the_camera_where_the_landmarks_put_it(model, targets):
    """With ``mode_finder_hold_distance`` the mode search moves neither the distance nor the focal
    length (they are not among its blocks) but still raises the posterior; without, it moves them."""
    from momo_prt.core.fitting.mode.photo_system import blocks_of
    img, lms, truth = targets[0]
    held = {}
    for hold in (True, False):
        o = FitOptions(iterations=0, landmark_iterations=200, n_shape=10, n_color=10, n_expression=0,
                       mode_finder=True, mode_finder_hold_distance=hold)
        setup = FitSetup(model, img, lms, o)
        sl = blocks_of(setup, setup.initial_parameters).slices
        sizes = (sl["translation"].stop - sl["translation"].start, sl["focal"].stop - sl["focal"].start)
        assert sizes == ((2, 0) if hold else (3, 1)), sizes          # x, y only; no focal length
        run = FitRun(setup)
        after_landmarks = None
        for step in run.steps():
            if step.phase == "landmarks":
                after_landmarks = step.best
        best = run.result.best
        held[hold] = (best.camera.focal_length, best.view.translation[2] - best.pose.translation[2])
        before = (after_landmarks.camera.focal_length,
                  after_landmarks.view.translation[2] - after_landmarks.pose.translation[2])
        if hold:
            assert held[hold] == pytest.approx(before, rel=1e-12)
        else:
            assert held[hold] != pytest.approx(before, rel=1e-6)
