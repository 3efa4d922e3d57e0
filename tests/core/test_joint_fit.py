"""Several photos of one person fitted jointly (core/fitting/problem/photos.py, mode/photos_system.py):
one identity, per-photo views; moves of the identity on every photo, per-photo moves on one; the
mode finder over several photos; the joint fit against single-view fits of the same face."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from momo_prt.core.fitting.problem.photos import PhotosProposal, SeveralPhotos
from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.fitting.running.run import run_fit
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.render.params import MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer

YAWS = (-0.6, 0.0, 0.6)


@pytest.fixture(scope="module")
def face(fake_ao):
    from momo_prt.core.synthetic import synthesize
    return synthesize("low", 0, fake_ao).face.neutral()


def views(model, seed, options, sizes=((128, 128),) * 3, n=12):
    """The same random face (seeded) from the three yaws, each under its own random grey light;
    returns (setups, the true shape coefficients, the true parameters)."""
    rng = np.random.default_rng(seed)
    shape, color = tuple(rng.normal(0, 1, n)), tuple(rng.normal(0, 1, n))
    r = MoMoRenderer(model)
    setups, truths = [], []
    for yaw, size in zip(YAWS, sizes):
        L = np.zeros((9, 3))
        L[0], L[1:4] = 1.0, rng.normal(0, 0.3, (3, 1))
        p = RenderParameter.default_square().fit_to_image_size(*size).with_pose(
            Pose(1.0, (0, 0, -1000), yaw=yaw, pitch=float(rng.normal(0, 0.05)))).with_environment_map(
            SphericalHarmonicsLight(L)).with_momo(MoMoInstance(shape, color))
        img = r.render(p)
        img[img[..., 3] == 0, :3] = 0.4
        img[..., 3] = 1.0
        lms = [lm for lm in r.render_landmarks(p, occlusion=True) if lm.visible]
        setups.append(FitSetup(model, img, lms, options))
        truths.append(p)
    return setups, shape, truths


def shape_error(model, fitted, truth):
    """Mean vertex distance (mm) of the shapes, and of the cheeks (|x| > 20 mm) apart."""
    a, b = model.instance(fitted).points, model.instance(truth).points
    d = np.linalg.norm(a - b, axis=1)
    return float(d.mean()), float(d[b[:, 0] > 20].mean()), float(d[b[:, 0] < -20].mean())


def test_identity_moves_reach_every_photo_and_a_photos_move_costs_one_render(face):
    opts = FitOptions(iterations=10, landmark_iterations=10, n_shape=8, n_color=8)
    setups, _, truths = views(face, 0, opts)
    terms = SeveralPhotos(setups)
    state = tuple(s.initial_parameters for s in setups)
    calls = [0] * 3
    for k, s in enumerate(setups):
        inner = s.renderer.face_pixels

        def counted(q, k=k, inner=inner):
            calls[k] += 1
            return inner(q)
        s.renderer.face_pixels = counted
    terms.log_image(state)
    assert calls == [1, 1, 1]

    class Only:                                # a proposal that moves one block, as the mixture's leaves do
        def __init__(self, move):
            self.move = move

        def propose(self, q, rng):
            return self.move(q), 0.0, "only"
    shape_move = PhotosProposal([Only(lambda q: q.with_momo(q.momo.copy_with(shape=(0.5,) * 8)))] * 3)
    moved, _, name = shape_move.propose(state, np.random.default_rng(0))
    assert name == "identity:only" and all(q.momo.shape == (0.5,) * 8 for q in moved)
    assert all(q.pose == p.pose for q, p in zip(moved, state))
    pose_move = PhotosProposal([Only(lambda q: q.with_pose(q.pose.with_rotation(yaw=0.3)))] * 3)
    moved, _, name = pose_move.propose(state, np.random.default_rng(1))
    changed = [k for k in range(3) if moved[k] is not state[k]]
    assert name == "only" and len(changed) == 1 and moved[changed[0]].pose.yaw == 0.3
    terms.log_image(moved)
    assert sorted(calls) == [1, 1, 2]           # the other photos' values came from the cache
    # the prior counts the identity once, each photo's light (its exposure prior) once
    from momo_prt.core.fitting.problem.evaluators import prior_log_value
    from momo_prt.core.render.exposure import exposure_log_prior
    assert terms.log_prior(state) == pytest.approx(prior_log_value(state[0].momo.shape, state[0].momo.color)
                                                   + sum(exposure_log_prior(q.environment_map.array) for q in state))
    with pytest.raises(ValueError, match="at least two"):
        SeveralPhotos(setups[:1])
    with pytest.raises(ValueError, match="one set of fit options"):
        SeveralPhotos([setups[0], FitSetup(face, setups[1].target, setups[1].landmarks, FitOptions(seed=3))])


def test_a_photo_the_identity_cannot_explain_is_named(face):
    opts = FitOptions(n_shape=8, n_color=8)
    setups, _, truths = views(face, 1, opts, n=8)
    joint = SeveralPhotos(setups)
    best = tuple(s.to_fitting_image(t) for s, t in zip(setups, truths))
    assert joint.inconsistent(best) == []
    off = list(best)
    off[2] = off[2].with_pose(off[2].pose.with_translation((40.0, 0.0, -1000.0)))      # ~ 10 px off
    assert joint.inconsistent(tuple(off)) == [2]


@pytest.mark.slow
@pytest.mark.lane_b      # CI's lanes evened out (testing.md)
def test_three_views_jointly_beat_the_best_single_view(face):
    """Seeds 100–102: the median shape error of the joint fit (mode finder, one start, 100
    iterations per photo) is clearly below the median of each face's best single-view fit, on the
    whole face and on each cheek. Measured: 0.26, 0.36, 0.31 of it (the same with two starts and
    300 iterations)."""
    opts = FitOptions(iterations=100, landmark_iterations=100, n_shape=12, n_color=12, seed=1, mode_finder=True,
                      mode_finder_starts=1)
    joint_errors, single_errors = [], []
    warnings.simplefilter("ignore")
    for seed in (100, 101, 102):
        setups, truth, _ = views(face, seed, opts)
        singles = [shape_error(face, run_fit(s).best.momo.shape, truth) for s in setups]
        single_errors.append(min(singles))
        result = run_fit(setups)
        assert len({q.momo.shape for q in result.best}) == 1                 # one identity
        joint_errors.append(shape_error(face, result.best[0].momo.shape, truth))
    print("single (best view)", single_errors, "\njoint", joint_errors)
    joint_med, single_med = np.median(joint_errors, axis=0), np.median(single_errors, axis=0)
    assert (joint_med < 0.8 * single_med).all(), (joint_med, single_med)


@pytest.mark.slow
@pytest.mark.lane_b      # CI's lanes evened out (testing.md)
def test_the_joint_posterior_pins_the_shape_down_more_than_one_photo(face):
    """Posterior samples (default temperature) of the frontal photo alone and of the three views
    jointly, seed 100: the shape's spread (model frame, the identity alone) is narrower jointly,
    most of all on the sides the frontal photo sees worst."""
    from momo_prt.core.uncertainty import posterior
    opts = FitOptions(iterations=200, landmark_iterations=200, n_shape=12, n_color=12, seed=1, mode_finder=True,
                      samples=40, sample_every=5, sample_burn_in=300)
    warnings.simplefilter("ignore")
    setups, truth, _ = views(face, 100, opts)
    single = run_fit(setups[1])
    joint = run_fit(setups)
    assert len(joint.samples) == 40 and len({s.params[0].momo.shape for s in joint.samples}) > 5
    one = posterior.summarise(face, single.best, [single.samples])
    both = posterior.summarise(face, joint.best[1], [[s.params[1] for s in joint.samples]])
    a, b = one.model_position_std, both.model_position_std
    x = face.shape_points()[:, 0]
    sides = np.abs(x) > 30
    print("median std one photo", np.median(a), "three", np.median(b), "sides", np.median(a[sides]), np.median(b[sides]))
    assert np.median(b) < 0.8 * np.median(a) and np.median(b[sides]) < 0.8 * np.median(a[sides])


def test_a_photo_explained_closely_is_sharpened_one_with_noise_is_not(face):
    """SeveralPhotos.sharpened, per photo as one photo's sharpening: at the truth the noise-free
    photos get their residual σ̂ (≥ the floor), a photo with σ 0.05 sensor noise keeps the fit's σ;
    with none explained closely there is nothing to sharpen."""
    from momo_prt.core.fitting.problem.terms import SHARPEN_FLOOR
    opts = FitOptions(n_shape=8, n_color=8)
    setups, _, truths = views(face, 1, opts, n=8)
    noisy = setups[2].target.copy()
    noisy[..., :3] = np.clip(noisy[..., :3] + np.random.default_rng(0).normal(0, 0.05, noisy[..., :3].shape), 0, 1)
    setups[2] = FitSetup(face, noisy, setups[2].landmarks, opts)
    terms = SeveralPhotos(setups)
    truth = tuple(s.to_fitting_image(t) for s, t in zip(setups, truths))
    sharp = terms.sharpened(truth)
    sigmas = [t.pixel_sdev for t in sharp.photos]
    assert sigmas[0] == sigmas[1] == SHARPEN_FLOOR and sigmas[2] == opts.pixel_sdev
    assert sharp.photos[2] is terms.photos[2]
    assert sharp.log_image(truth) > terms.log_image(truth)
    assert SeveralPhotos([setups[2], setups[2]]).sharpened((truth[2], truth[2])) is None


def test_the_mode_finders_auto_is_decided_by_the_options_for_one_photo_and_several(face):
    """None (auto): on with the image evidence (the default) and for several photos, off for one
    photo with every pixel independent — where every way in gets its options (FitOptions.resolved,
    through the problem); a value given is kept; the chain's default length follows (after the
    mode finder 500 for one photo and 2,000 a photo for several, 10,000 without; a length given is
    kept)."""
    from momo_prt.core.fitting.problem.photos import problem_of
    assert FitOptions().mode_finder is None
    assert FitOptions().resolved(1).mode_finder is True and FitOptions().resolved(2).mode_finder is True
    independent = FitOptions(image_evidence=False)
    assert independent.resolved(1).mode_finder is False and independent.resolved(2).mode_finder is True
    assert FitOptions(mode_finder=False).resolved(3).mode_finder is False
    assert FitOptions(mode_finder=True).resolved(1).mode_finder is True
    setups, _, _ = views(face, 0, FitOptions(n_shape=8, n_color=8))
    assert problem_of(setups).options.mode_finder is True and problem_of(setups).options.chain_iterations == 2000
    assert problem_of(setups[0]).options.mode_finder is True and problem_of(setups[:1]).options.chain_iterations == 500
    assert FitOptions(iterations=2000).resolved(1).chain_iterations == 2000
    setups, _, _ = views(face, 0, independent)
    assert problem_of(setups[0]).options.mode_finder is False and problem_of(setups[:1]).options.chain_iterations == 10000
