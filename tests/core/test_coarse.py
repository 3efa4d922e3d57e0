"""The mode finder's coarse stage (:mod:`core.fitting.problem.coarse`): the photo at half size,
states moved between the sizes exactly, the landmark term kept, the image term near the full
size's, the search at half size first and its steps shown as the fitting image's states."""
from __future__ import annotations

import numpy as np
import pytest

from momo_prt.core.fitting.problem.coarse import halving_crop
from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.fitting.problem.photos import OnePhoto, SeveralPhotos
from momo_prt.core.fitting.problem.segmentation import Segmentation
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.fitting.running.run import FitRun
from momo_prt.core.synthetic import synthesize
from momo_prt.core.uncertainty.posterior import calibration_targets

OPTIONS = dict(n_shape=10, n_color=10, n_expression=0)


@pytest.fixture(scope="module")
def model(fake_ao):
    return synthesize("low", 0, fake_ao).face.truncate(10, 10, 0).neutral()


@pytest.fixture(scope="module")
def target(model):
    img, lms, truth = calibration_targets(model, 1, 7)[0]
    return np.round(img * 255) / 255, lms, truth


def test_states_move_between_the_sizes_exactly_and_the_landmark_term_is_kept(model, target):
    img, lms, truth = target
    problem = OnePhoto(FitSetup(model, img, lms, FitOptions(iterations=0, **OPTIONS)))
    stage = problem.coarse()
    small = stage.down(truth)
    assert (small.image_size.width, small.image_size.height) == (64, 64)
    back = stage.up(small)
    assert back.image_size == truth.image_size and back.pose == truth.pose and back.momo == truth.momo
    np.testing.assert_allclose(back.camera.sensor_size, truth.camera.sensor_size, rtol=1e-12)
    np.testing.assert_allclose(back.camera.principal_point, truth.camera.principal_point, atol=1e-12)
    # the landmarks' coordinates and σ halve together: the same nats (up to the constant normaliser)
    moved = truth.with_pose(truth.pose.copy_with(yaw=truth.pose.yaw + 0.05))
    assert stage.problem.log_lm(small) - stage.problem.log_lm(stage.down(moved)) == pytest.approx(
        problem.log_lm(truth) - problem.log_lm(moved), rel=1e-9)
    assert stage.problem.log_prior(small) == problem.log_prior(truth)
    # the coarse rendering is the full one's 2×2 means (inside the face: the outline's pixels differ)
    full = problem.setup.renderer.render(truth)
    half = stage.problem.setup.renderer.render(small)
    means = full.reshape(64, 2, 64, 2, 4).mean((1, 3))
    inside = (means[..., 3] == 1) & (half[..., 3] == 1)
    assert inside.sum() > 1000
    assert np.median(np.abs(half[inside, :3] - means[inside, :3])) < 0.01
    # each coarse pixel weighs 4: the image term near the full size's
    assert stage.problem.log_image(small) == pytest.approx(problem.log_image(truth), rel=0.1)


def test_a_segmentation_carries_over_as_four_times_the_mean_weight(model, target):
    img, lms, truth = target
    problem = OnePhoto(FitSetup(model, img, lms, FitOptions(iterations=0, **OPTIONS)))
    p = np.random.default_rng(2).uniform(0, 1, (128, 128))
    region = np.zeros((128, 128), bool)
    region[30:100, 20:90] = True
    seg = Segmentation(p, region)
    stage = OnePhoto(problem.setup, problem.terms.with_segmentation(seg)).coarse()
    w = stage.problem.terms.image_evaluator.weights.reshape(64, 64)
    np.testing.assert_allclose(w, seg.weights.reshape(64, 2, 64, 2).sum((1, 3)))


def test_the_mode_finder_searches_at_half_size_first(model, target):
    img, lms, truth = target
    totals = {}
    for coarse in (True, False):
        o = FitOptions(iterations=0, mode_finder=True, mode_finder_coarse=coarse, mode_finder_sharpen=False,
                       mode_finder_starts=2, **OPTIONS)
        setup = FitSetup(model, img, lms, o)
        steps = [s for s in FitRun(setup).steps() if s.phase == "mode"]
        totals[coarse] = {s.total for s in steps}
        # the steps' states are the fitting image's at both sizes, counted on across the stages
        assert all((s.current.image_size.width, s.best.image_size.width) == (128, 128) for s in steps)
        assert [s.iteration for s in steps] == sorted(s.iteration for s in steps)
    n = FitOptions().mode_finder_iterations
    assert totals == {True: {3 * n}, False: {2 * n}}


def test_small_images_and_several_photos(model, target):
    img, lms, truth = target
    assert halving_crop(95, 200) is None and halving_crop(96, 96) is not None
    small = OnePhoto(FitSetup(model, img[::2, ::2], [l.__class__(l.name, tuple(np.asarray(l.point) / 2), l.visible)
                                                     for l in lms], FitOptions(iterations=0, **OPTIONS)))
    assert small.coarse() is None
    setups = [FitSetup(model, img, lms, FitOptions(iterations=0, **OPTIONS)) for _ in range(2)]
    both = SeveralPhotos(setups)
    stage = both.coarse()
    state = (truth, truth)
    down = stage.down(state)
    assert [q.image_size.width for q in down] == [64, 64]
    moved = (truth, truth.with_pose(truth.pose.copy_with(yaw=truth.pose.yaw + 0.05)))
    assert stage.problem.log_lm(down) - stage.problem.log_lm(stage.down(moved)) == pytest.approx(
        both.log_lm(state) - both.log_lm(moved), rel=1e-9)
    assert [q.image_size.width for q in stage.up(down)] == [128, 128]


@pytest.mark.slow
def test_a_fit_with_the_coarse_stage_reaches_the_truth_on_a_target_the_model_explains(model, target):
    """From the landmarks alone (no chain) with the coarse stage: the shape within the mode
    finder's aim, 0.35 mm (bench/mode_finder.py: the median 0.09 mm either way)."""
    from momo_prt.core.fitting.problem.metrics import ground_truth_errors
    img, lms, truth = target
    setup = FitSetup(model, img, lms, FitOptions(iterations=0, mode_finder=True, mode_finder_coarse=True, **OPTIONS))
    run = FitRun(setup)
    steps = list(run.steps())
    assert any(s.phase == "mode" and s.total == 3 * setup.options.mode_finder_iterations for s in steps)
    assert ground_truth_errors(setup.renderer, run.result.best, truth, img)["avgShapeError"] < 0.35
