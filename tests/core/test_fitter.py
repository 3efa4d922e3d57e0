"""The fitter: recovery on the synthetic face, determinism, mechanics, bad input."""
import math
import warnings

import numpy as np
import pytest

from momo_prt.core.fitting.mcmc import proposals as pr
from momo_prt.core.fitting.pipeline.fitter import fit_steps
from momo_prt.core.fitting.problem.landmark_model import LandmarkModel
from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.fitting.running.run import run_fit
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.files.landmarks import TLMSLandmark
from momo_prt.core.fitting.problem.metrics import ground_truth_errors
from momo_prt.core.render.params import ColorTransform, ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer
from momo_prt.core.synthetic import synthesize
from momo_prt.core.steps import drive

N = 10


@pytest.fixture(scope="module")
def face(fake_ao):
    return synthesize("low", 0, fake_ao).face


def make_target(face, seed=0, noise=0.01):
    rng = np.random.default_rng(seed)
    L = np.zeros((9, 3))
    L[0], L[1], L[3] = [1.0, 0.9, 0.8], [0.3, 0.25, 0.2], [-0.3, -0.25, -0.2]
    truth = RenderParameter.default_square().with_image_size(ImageSize(128, 128)).with_pose(
        Pose(1.0, (30, -20, -1000), roll=0.05, yaw=0.4, pitch=-0.1)).with_environment_map(
        SphericalHarmonicsLight(L)).with_momo(MoMoInstance(tuple(1.5 * rng.normal(0, 1, N)),
                                                           tuple(1.5 * rng.normal(0, 1, N))))
    r = MoMoRenderer(face.truncate(N, N))
    clean = r.render(truth)
    target = clean.copy()
    target[..., :3] += rng.normal(0, noise, target[..., :3].shape)
    bg = clean[..., 3] == 0
    target[bg, :3] = rng.uniform(0, 1, (bg.sum(), 3))       # a cluttered background
    target[..., 3] = 1.0
    m = ~bg
    floor = float(np.linalg.norm(target[m, :3] - clean[m, :3], axis=1).mean())
    return truth, target, r.render_landmarks(truth), floor


RECOVERY_SEEDS = (1, 2, 3)


@pytest.fixture(scope="module")
def recovery(face, in_two_processes):
    """Three fits (chain seeds 1–3, two at a time) of one target from the default square init
    with pose initialisation: per fit, the error ratios after/before. MH chains are chaotic — a
    different CPU's rounding gives another chain — so the thresholds apply to medians."""
    truth, target, lms, floor = make_target(face)
    init = RenderParameter.default_square().with_image_size(ImageSize(128, 128))
    r = MoMoRenderer(face.neutral().truncate(N, N))
    truth_albedo = r.model.colors(truth.momo.color)

    def one_fit(seed):
        opts = FitOptions(iterations=6000, n_shape=N, n_color=N, n_expression=0, seed=seed, landmark_iterations=500,
                          adapt_distance=False, with_focal_length=False)      # a neutral target: identity only
        res = run_fit(FitSetup(face, target, lms, opts, None, init))
        after = ground_truth_errors(r, res.best, truth, target)
        before = ground_truth_errors(r, res.init, truth, target)
        fitted = {l.name: l.point for l in r.render_landmarks(res.best)}
        row = {k: after[k] / before[k] for k in ("avgShapeError", "avgTextureError", "IlluminationError",
                                                  "PositionError")}
        row["landmarks_px"] = float(np.mean([np.hypot(*np.subtract(fitted[l.name], l.point)) for l in lms]))
        row["image_vs_noise"] = after["avgImageError"] / floor
        row["scaled_texture"] = (_scaled_texture_error(r.model.colors(res.best.momo.color), truth_albedo)
                                 / _scaled_texture_error(r.model.colors(), truth_albedo))
        return row
    rows = in_two_processes(one_fit, list(RECOVERY_SEEDS))
    return {k: float(np.median([row[k] for row in rows])) for k in rows[0]} | {"rows": rows}


@pytest.mark.slow
@pytest.mark.lane_b      # CI's lanes evened out (testing.md)
def test_recovery_on_the_synthetic_face(recovery):
    """Thresholds on the medians of three chains (measured here: landmarks 0.16–0.33 px,
    image 1.06–1.12× the noise floor, shape 0.46–0.82×, illumination 0.20–0.34×, position
    0.09×, raw texture 0.66–0.91×, texture up to the per-channel scale 0.18–0.21×)."""
    m = recovery
    assert m["landmarks_px"] < 1.5, m
    assert m["image_vs_noise"] < 1.5, m
    assert m["IlluminationError"] < 0.5, m
    assert m["PositionError"] < 0.3, m
    assert m["scaled_texture"] < 0.3, m
    # Shape detail below the pixel footprint of a 128² image and shading ambiguities leave
    # shape only partly determined by one image; the error still drops clearly.
    assert m["avgShapeError"] < 0.85, m
    # Albedo and light trade off per channel (s·albedo with L/s renders the same image) and,
    # as in the reference, nothing but the colour prior fixes s: the raw texture error falls
    # only as far as the target's overall albedo level agrees with the prior's — below its
    # init value, while the texture up to that scale (above) is recovered well.
    assert m["avgTextureError"] < 0.95, m


def _scaled_texture_error(albedo, truth):
    s = (albedo * truth).sum(0) / (albedo * albedo).sum(0)       # least-squares scale per channel
    return float(np.linalg.norm(albedo * s - truth, axis=1).mean())


def test_same_seed_same_trace_and_zero_iterations(face):
    truth, target, lms, _ = make_target(face, seed=3)
    init = RenderParameter.default_square().with_image_size(ImageSize(128, 128))
    opts = FitOptions(iterations=150, n_shape=N, n_color=N, seed=7, landmark_iterations=50, mode_finder=True,
                    mode_finder_iterations=8)        # (the trace's shape, not the search's end, is checked)
    trace = lambda: [(s.phase, s.proposal, s.accepted, s.log_image) for s in _steps(face, target, lms, init, opts)]  # noqa
    a, b = trace(), trace()
    phases = [s[0] for s in a]
    searched = phases.count("mode") + phases.count("sharpen")        # the mode finder and its sharpening
    assert a == b and len(a) == 5 + 50 + searched + 1 + 150 + phases.count("polish")
    assert phases[:6] == ["pose"] * 5 + ["landmarks"]
    assert phases.index("init") == 5 + 50 + searched and phases[-1] == "polish"   # mode finder, chain
    res = run_fit(FitSetup(face, target, lms, FitOptions(iterations=0, n_shape=N, n_color=N, landmark_iterations=0,
                                                  with_pose_initialization=False, with_shl_optimizer=False,
                                                  mode_finder=False), None, init))
    assert res.best.pose == init.pose and res.best.environment_map == init.environment_map


def _steps(face, target, lms, init, opts):
    out = []
    drive(fit_steps(FitSetup(face, target, lms, opts, None, init)), out.append)
    return out


def test_closing_the_generator_keeps_the_best_so_far(face):
    truth, target, lms, _ = make_target(face, seed=4)
    init = RenderParameter.default_square().with_image_size(ImageSize(128, 128))
    gen = fit_steps(FitSetup(face, target, lms, FitOptions(iterations=1000, n_shape=N, n_color=N, landmark_iterations=20), None, init))
    last = None
    for _ in range(200):
        last = next(gen)
    gen.close()
    assert last.phase == "image" and math.isfinite(last.best_log_image)
    assert last.best_log_image >= last.log_image


def test_landmark_input_handling(face):
    truth, target, lms, _ = make_target(face, seed=5)
    init = RenderParameter.default_square().with_image_size(ImageSize(128, 128))
    opts = FitOptions(iterations=5, n_shape=N, n_color=N, landmark_iterations=5)
    far = TLMSLandmark(lms[0].name, (900.0, 10.0), True)
    extra = [far] + lms[1:] + [TLMSLandmark("unknown.point", (10.0, 10.0), True),
                               TLMSLandmark("center.nose.tip", (0, 0), False)]
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = run_fit(FitSetup(face, target, extra, opts, None, init))
    assert any("unknown to the model" in str(x.message) for x in w)
    assert any("outside the image" in str(x.message) for x in w) and far.name not in res.landmark_names
    assert "unknown.point" not in res.landmark_names
    with pytest.raises(Exception, match="at least 4"):
        run_fit(FitSetup(face, target, lms[:3], opts, None, init))
    with pytest.raises(Exception, match="non-finite"):
        run_fit(FitSetup(face, target, lms[:5] + [TLMSLandmark(lms[5].name, (float("nan"), 1.0), True)], opts, None, init))


def test_target_of_another_size_and_greyscale(face):
    truth, target, lms, _ = make_target(face, seed=6)
    grey = np.repeat(target[..., :1], 3, axis=2)                  # (H, W, 3), no alpha
    init = RenderParameter.default_square()                        # 512², fitted to 128²
    res = run_fit(FitSetup(face, grey, lms, FitOptions(iterations=20, n_shape=N, n_color=N, landmark_iterations=10), None, init))
    assert (res.best.image_size.width, res.best.image_size.height) == (128, 128)


def test_image_centred_proposal_keeps_its_landmark(face):
    lm = LandmarkModel(face.truncate(N, N), ["left.eye.corner_outer"])
    p = RenderParameter.default_square().with_image_size(ImageSize(128, 128))
    prop = pr.ImageCentered(pr.GaussianRotation("yaw", 0.3), lambda q: lm.window(q)[0])
    q, ratio, name = prop.propose(p, np.random.default_rng(0))
    np.testing.assert_allclose(lm.window(q)[0], lm.window(p)[0], atol=1e-9)
    assert q.pose.yaw != p.pose.yaw and ratio == 0.0 and name == "rotation-yaw"


def test_reference_bug_flags():
    p = RenderParameter.default_square().with_color_transform(ColorTransform((1, 1, 1), 1.0, (0, 0, 0)))
    rng = np.random.default_rng(0)
    q, _, _ = pr.GaussianColorTransform(0.01, 0.01, 1e-4, reference_bugs=True).propose(p, rng)
    assert q.color_transform.gain == (1.0, 1.0, 1.0) and q.color_transform.color_contrast == 1.0
    assert q.color_transform.offset != (0.0, 0.0, 0.0)
    q, ratio, _ = pr.GaussianColorTransform(0.01, 0.01, 1e-4).propose(p, rng)
    assert q.color_transform.gain != (1.0, 1.0, 1.0) and ratio != 0.0
    pm = p.with_momo(MoMoInstance((1.0, -2.0, 0.5)))
    q, ratio, _ = pr.CaricatureCoefficients("shape", 0.2).propose(pm, np.random.default_rng(1))
    s = q.momo.shape[0] / pm.momo.shape[0]
    assert ratio == pytest.approx(-3 * math.log(s))
    _, ratio_ref, _ = pr.CaricatureCoefficients("shape", 0.2, reference_bugs=True).propose(pm, np.random.default_rng(1))
    assert ratio_ref == 0.0


@pytest.mark.parametrize("yaw", [-1.05, -0.5, 0.0, 0.5, 1.05])
def test_pose_initialisation_finds_faces_at_any_position_scale_and_yaw(face, yaw):
    from momo_prt.core.fitting.problem.landmark_model import prepare_landmarks
    from momo_prt.core.fitting.pipeline.pose_init import pose_initialization
    rng = np.random.default_rng(int(10 * yaw) + 20)
    work = face.truncate(N, N)
    truth = RenderParameter.default_square().with_image_size(ImageSize(200, 160)).with_pose(
        Pose(1.0, (rng.uniform(-120, 120), rng.uniform(-80, 80), rng.uniform(-1600, -700)), roll=rng.normal(0, 0.1),
             yaw=yaw, pitch=rng.normal(0, 0.15))).with_momo(MoMoInstance(tuple(rng.normal(0, 1, N))))
    r = MoMoRenderer(work)
    lms = r.render_landmarks(truth, occlusion=True)            # only the landmarks a detector would see
    names, xy, _ = prepare_landmarks(work, lms)
    init = RenderParameter.default_square().fit_to_image_size(200, 160)
    p = pose_initialization(LandmarkModel(work, names), xy, init, with_focal_length=True, adapt_distance=True)
    got = {l.name: l.point for l in MoMoRenderer(work).render_landmarks(p)}
    err = np.mean([np.hypot(*np.subtract(got[n], q)) for n, q in zip(names, xy)])
    assert err < 2.0, err
    assert abs(p.pose.yaw - yaw) < 0.2
