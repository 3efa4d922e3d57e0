"""Posterior samples — the tempered chain against a closed-form posterior, the engine's
sampling phase (determinism, the fit unchanged, bounded memory), summaries, split-R̂, samples.h5."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from momo_prt.core.uncertainty import posterior as un
from momo_prt.core.fitting.problem import evaluators as ev
from momo_prt.core.fitting.mcmc import proposals as pr
from momo_prt.core.fitting.problem.landmark_model import LandmarkModel
from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.fitting.mcmc.chain import mh_chain
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.fitting.pipeline.fitter import fit_steps
from momo_prt.core.fitting.running.run import run_fit
from momo_prt.core.render.params import Camera, ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer
from momo_prt.core.synthetic import synthesize
from momo_prt.core.steps import drive


@pytest.fixture(scope="module")
def face(fake_ao):
    return synthesize("low", 0, fake_ao).face.truncate(10, 10, 0).neutral()


def _target(face, size=64, yaw=0.3, seed=0):
    rng = np.random.default_rng(seed)
    L = np.zeros((9, 3))
    L[0], L[1], L[3] = [1.0, 0.95, 0.9], [0.3, 0.3, 0.3], [-0.2, -0.2, -0.2]
    truth = RenderParameter.default_square().with_image_size(ImageSize(size, size)).with_pose(
        Pose(1.0, (10, -5, -1000), yaw=yaw)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance(tuple(rng.normal(0, 1, 10)), tuple(rng.normal(0, 1, 10))))
    r = MoMoRenderer(face)
    img = r.render(truth)
    img[img[..., 3] == 0, :3] = [0.35, 0.4, 0.45]
    img[..., 3] = 1.0
    return img, r.render_landmarks(truth), truth


def _orthographic_landmark_case(face, K=3, sigma=4.0):
    """Landmarks of K shape coefficients at a fixed orthographic pose (linear in α), noisy target,
    and the closed-form posterior N(μ, Σ) of N(0, I) prior × landmark likelihood."""
    model = face.truncate(K, 1, 0)
    names = list(model.landmarks)[:12]
    lm = LandmarkModel(model, names)
    base = RenderParameter.default_square().with_image_size(ImageSize(200, 200)).with_camera(
        Camera(50.0, (0.0, 0.0), (36.0, 24.0), 10.0, 1e6, True)).with_pose(Pose(1.0, (0, 0, -1000), yaw=0.2))

    def window(alpha):
        return lm.window(base.with_momo(MoMoInstance(tuple(alpha), (0.0,))))[:, :2].ravel()
    x0 = window(np.zeros(K))
    A = np.stack([window(np.eye(K)[k]) - x0 for k in range(K)], 1)
    target = (x0 + A @ np.array([1.0, -0.5, 0.3][:K]) + np.random.default_rng(3).normal(0, sigma, x0.size)).reshape(-1, 2)
    cov = np.linalg.inv(A.T @ A / sigma ** 2 + np.eye(K))
    mu = cov @ A.T @ (target.ravel() - x0) / sigma ** 2
    return model, lm, base, window, A, x0, target, mu, cov


@pytest.mark.slow
def test_the_tempered_chain_samples_a_closed_form_gaussian_posterior(face):
    """Landmark-only fit of 3 shape coefficients at a fixed orthographic pose: landmarks are linear
    in α, so N(0, I) prior × Gaussian landmark likelihood is Gaussian with Σ = (AᵀA/σ² + I)⁻¹,
    μ = Σ Aᵀ(t − x₀)/σ². The chain (the engine's shape proposals, adapted during burn-in) must
    reproduce μ within 4 Monte-Carlo standard errors (batch means) and Σ's diagonal within 15 %."""
    K, sigma = 3, 4.0
    model, lm, base, window, A, x0, target, mu, cov = _orthographic_landmark_case(face, K, sigma)
    np.testing.assert_allclose(window([0.3, -0.2, 0.5]), x0 + A @ [0.3, -0.2, 0.5], atol=1e-9)   # linear

    def log_lm(p):
        return ev.landmarks_log_value(lm.window(p)[:, :2], target, sigma)

    def log_prior(p):
        return ev.prior_log_value(p.momo.shape, (), ())
    start = base.with_momo(MoMoInstance((0.0,) * K, (0.0,)))
    burn, total, every = 2000, 42000, 10
    rng = np.random.default_rng(0)
    chain = mh_chain(start, (log_lm(start), log_prior(start)), [(log_lm, 1.0), (log_prior, 1.0)],
                           pr.coefficient_mixture("shape"), total, burn, rng)
    kept = np.array([p.momo.shape for j, _, _, p, _ in chain if j > burn and (j - burn) % every == 0])
    assert len(kept) == (total - burn) // every
    batches = kept.reshape(20, -1, K).mean(1)
    se = batches.std(0, ddof=1) / np.sqrt(len(batches))
    assert np.all(np.abs(kept.mean(0) - mu) < 4 * se + 1e-3), (kept.mean(0), mu, se)
    np.testing.assert_allclose(np.diag(np.cov(kept.T)), np.diag(cov), rtol=0.15)


def test_the_conditional_shape_move_is_exact_where_the_landmarks_are_linear(face):
    """Orthographic camera: the landmark-conditional Gaussian equals the closed-form posterior, so
    the pCN move leaves it invariant with every proposal accepted, and its samples have the
    closed form's mean and covariance."""
    from momo_prt.core.fitting.mcmc.adaptive import ConditionalCoefficients, landmark_conditional
    sigma = 4.0
    model, lm, base, window, A, x0, target, mu, cov = _orthographic_landmark_case(face, sigma=sigma)
    start = base.with_momo(MoMoInstance((0.0,) * 3, (0.0,)))
    g_mu, g_P = landmark_conditional(lm, target, sigma)(start)
    np.testing.assert_allclose(g_mu, mu, atol=1e-9)
    np.testing.assert_allclose(np.linalg.inv(g_P), cov, rtol=1e-9)

    def log_lm(p):
        return ev.landmarks_log_value(lm.window(p)[:, :2], target, sigma)

    def log_prior(p):
        return ev.prior_log_value(p.momo.shape, (), ())
    move = ConditionalCoefficients("shape", landmark_conditional(lm, target, sigma), beta=0.9)
    stats = {}
    chain = mh_chain(start, (log_lm(start), log_prior(start)), [(log_lm, 1.0), (log_prior, 1.0)], move,
                           6000, 1000, np.random.default_rng(0), stats, [move], stages=[(0, 1)])
    kept = np.array([p.momo.shape for j, _, _, p, _ in chain if j > 1000])
    assert stats["conditional-shape"][0] == stats["conditional-shape"][1] == 6000
    assert move.beta > 0.99                         # everything accepted: β adapted towards an independent draw
    assert np.all(np.abs(kept.mean(0) - mu) < 4 * np.sqrt(np.diag(cov) / len(kept))), (kept.mean(0), mu)
    np.testing.assert_allclose(np.cov(kept.T), cov, rtol=0.1, atol=0.02 * np.abs(cov).max())


def test_the_carried_shape_returns_with_the_reverse_pose_move_and_its_jacobian_is_right(face):
    """Perspective camera, a deterministic yaw step: the carry map is undone by the opposite step,
    and its log-Jacobian equals log|det ∂α'/∂α| by finite differences."""
    from momo_prt.core.fitting.mcmc.adaptive import CarryCoefficients, ConditionalCoefficients, landmark_conditional
    model = face.truncate(6, 1, 0)
    img, lms, truth = _target(face, size=128)
    names = [lm_.name for lm_ in lms if lm_.name in model.landmarks]
    lm = LandmarkModel(model, names)
    target = np.array([lm_.point for lm_ in lms if lm_.name in model.landmarks])

    class Yaw:
        def __init__(self, d):
            self.d = d

        def propose(self, p, rng):
            return p.with_pose(p.pose.with_rotation(yaw=p.pose.yaw + self.d)), 0.0, "yaw"
    cond = ConditionalCoefficients("shape", landmark_conditional(lm, target, 2.0))
    p = truth.with_momo(MoMoInstance(tuple(np.random.default_rng(4).normal(0, 1, 6)), (0.0,)))
    q, ratio, name = CarryCoefficients(Yaw(0.05), "shape", cond).propose(p, None)
    assert name == "carry-shape" and q.pose.yaw == pytest.approx(p.pose.yaw + 0.05)
    assert not np.allclose(q.momo.shape, p.momo.shape)           # the shape moved with the head
    back, ratio_back, _ = CarryCoefficients(Yaw(-0.05), "shape", cond).propose(q, None)
    np.testing.assert_allclose(back.momo.shape, p.momo.shape, atol=1e-9)
    assert ratio_back == pytest.approx(-ratio, abs=1e-9)

    def mapped(a):
        return np.array(CarryCoefficients(Yaw(0.05), "shape", cond).propose(
            p.with_momo(p.momo.copy_with(shape=tuple(a))), None)[0].momo.shape)
    a0, h = np.array(p.momo.shape), 1e-5
    J = np.stack([(mapped(a0 + h * e) - mapped(a0 - h * e)) / (2 * h) for e in np.eye(6)], 1)
    assert -ratio == pytest.approx(np.log(abs(np.linalg.det(J))), abs=1e-6)


def _options(**kw):
    return FitOptions(**{"iterations": 150, "landmark_iterations": 50, "n_shape": 10, "n_color": 10,
                         "n_expression": 0, "seed": 2, "samples": 20, "sample_every": 5, "sample_burn_in": 100, **kw})


def test_samples_are_deterministic_and_leave_the_fit_unchanged(face):
    img, lms, _ = _target(face)
    a = run_fit(FitSetup(face, img, lms, _options()))
    b = run_fit(FitSetup(face, img, lms, _options()))
    none = run_fit(FitSetup(face, img, lms, _options(samples=0)))
    assert len(a.samples) == 20 and [s.iteration for s in a.samples] == list(range(105, 201, 5))
    assert [s.params for s in a.samples] == [s.params for s in b.samples]
    assert a.best == none.best and none.samples == []
    # tempered: the chain moves far more than at the raw likelihood (2×, not more: at T = 1 the
    # dolly moves still carry the shape along the perspective ridge; 0.35 vs 0.13 in a wheel tier)
    raw = run_fit(FitSetup(face, img, lms, _options(sample_effective_pixels=None)))
    spread = lambda r: np.std([s.params.momo.shape for s in r.samples], axis=0).mean()   # noqa: E731
    assert spread(a) > 2 * spread(raw), (spread(a), spread(raw))


def _live_parameters():
    """How many RenderParameter objects are alive (what a sampler's memory grows with)."""
    import gc
    gc.collect()
    return sum(isinstance(o, RenderParameter) for o in gc.get_objects())


@pytest.mark.slow
def test_memory_stays_bounded_by_the_number_of_samples(face):
    """2,000 sampling iterations keep 20 samples: between iteration 500 and 2,000 the live
    parameter sets grow by the 15 samples kept in between (plus a few), not by the 1,500 states
    seen — the second, shorter run, which holds every state, shows that the check can fail."""
    img, lms, _ = _target(face, size=32)

    def run(o, keep_all=False, at=(1000, 4000)):
        marks, kept = {}, []
        def look(step):
            if keep_all:
                kept.append(step.current)                 # what an unbounded sampler would hold
            if step.phase == "sample" and step.iteration in at:
                marks[step.iteration] = _live_parameters()
        return drive(fit_steps(FitSetup(face, img, lms, o)), look), marks
    o = _options(samples=20, sample_every=100, sample_burn_in=0, iterations=0, landmark_iterations=0)
    result, marks = run(o, at=(500, 2000))
    assert len(result.samples) == 20
    assert marks[2000] - marks[500] <= 15 + 10, marks
    _, unbounded = run(dataclasses.replace(o, samples=8), keep_all=True, at=(300, 800))
    assert unbounded[800] - unbounded[300] > 250, unbounded


def test_summaries_equal_a_direct_computation(face):
    rng = np.random.default_rng(1)
    _, _, truth = _target(face)
    params = [truth.with_momo(truth.momo.copy_with(shape=tuple(rng.normal(0, 1, 10)), color=tuple(rng.normal(0, 1, 10))))
              .with_pose(Pose(1.0, tuple(np.array(truth.pose.translation) + rng.normal(0, 30, 3)),
                              yaw=truth.pose.yaw + rng.normal(0, 0.05), pitch=rng.normal(0, 0.05), roll=rng.normal(0, 0.05)))
              for _ in range(30)]
    s = un.summarise(face, truth, [params[:15], params[15:]])
    pts = np.array([face.shape_points(p.momo.shape) for p in params])
    col = np.array([face.colors(p.momo.color) for p in params])
    # placed frame, directly: camera-frame points (the full model-view transform) less their
    # centroid, rotated back by the best's model-view rotation, at the best's centroid
    from momo_prt.core.render import projection as pj
    best_pts = face.shape_points(truth.momo.shape)
    back = np.linalg.inv(pj.model_view(truth)[:3, :3])
    placed = []
    for p, x in zip(params, pts):
        mv = pj.model_view(p)
        cam = x @ mv[:3, :3].T + mv[:3, 3]
        placed.append((cam - cam.mean(0)) @ back.T + best_pts.mean(0))
    placed = np.array(placed)
    np.testing.assert_allclose(s.axis_std, placed.std(0, ddof=1), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(s.position_std, np.sqrt((placed.var(0, ddof=1)).sum(1)), rtol=1e-7)
    np.testing.assert_allclose(s.mean_points, placed.mean(0), atol=1e-8)
    np.testing.assert_allclose(s.model_axis_std, pts.std(0, ddof=1), rtol=1e-9)
    np.testing.assert_allclose(s.model_position_std, np.sqrt((pts.var(0, ddof=1)).sum(1)), rtol=1e-9)
    np.testing.assert_allclose(s.model_mean_points, pts.mean(0), atol=1e-9)
    np.testing.assert_allclose(s.albedo_std, np.sqrt(col.var(0, ddof=1).mean(1)), rtol=1e-9)
    assert s.n_samples == 30 and s.depth_std.shape == (face.n_vertices,)
    # the best itself is unchanged by the placing
    np.testing.assert_allclose(un.placed_points(best_pts, truth.pose, truth.pose, best_pts), best_pts, atol=1e-9)
    # the posterior mean's coefficients are the samples' mean
    np.testing.assert_allclose(s.mean_params.momo.shape, np.mean([p.momo.shape for p in params], 0), atol=1e-12)
    c = un.calibration(face, s, params[0])
    assert 0.0 <= c["coverage"] <= 1.0 and -1.0 <= c["rank_correlation"] <= 1.0
    assert 0.0 <= c["model_frame"]["coverage"] <= 1.0


def test_the_placed_frame_ignores_where_the_face_is_and_sees_how_it_is_turned(face):
    """Samples that differ only in translation have no placed spread; samples that differ only
    in rotation have no model-frame spread, and their placed spread grows with the distance
    from the turn's axis through the centroid."""
    _, _, truth = _target(face)
    rng = np.random.default_rng(2)
    moved = [truth.with_pose(dataclasses.replace(truth.pose, translation=tuple(
        np.array(truth.pose.translation) + rng.normal(0, 50, 3)))) for _ in range(10)]
    s = un.summarise(face, truth, [moved])
    assert s.position_std.max() < 1e-9 and s.model_position_std.max() < 1e-9
    turned = [truth.with_pose(dataclasses.replace(truth.pose, yaw=truth.pose.yaw + d))
              for d in rng.normal(0, 0.02, 10)]
    s = un.summarise(face, truth, [turned])
    assert s.model_position_std.max() < 1e-9
    x = face.shape_points(truth.momo.shape)
    r = np.linalg.norm((x - x.mean(0))[:, [0, 2]], axis=1)      # distance from the vertical axis (yaw)
    np.testing.assert_allclose(s.position_std, r * np.std([p.pose.yaw for p in turned], ddof=1), rtol=0.01,
                               atol=1e-3)


def test_split_rhat_is_one_for_mixed_chains_and_large_for_stuck_ones():
    rng = np.random.default_rng(0)
    mixed = rng.normal(0, 1, (4, 400))
    assert abs(un.split_rhat(mixed) - 1.0) < 0.02
    stuck = mixed + np.array([0.0, 0.0, 3.0, 3.0])[:, None]
    assert un.split_rhat(stuck) > 1.5
    drifting = [np.linspace(0, 5, 400) + rng.normal(0, 0.1, 400)]     # one chain, not stationary
    assert un.split_rhat(drifting) > 1.1
    assert np.isnan(un.split_rhat([[1.0, 2.0, 3.0]]))


def test_samples_file_round_trip(face, tmp_path):
    img, lms, _ = _target(face)
    r = run_fit(FitSetup(face, img, lms, _options()))
    path = tmp_path / "samples.h5"
    un.write_samples(path, [r.samples, r.samples[:5]], {"temperature": 4.0, "seeds": np.array([2, 3])})
    back = un.read_samples(path)
    assert back["params"][:20] == [s.params for s in r.samples]
    assert list(back["chain"]) == [0] * 20 + [1] * 5
    np.testing.assert_array_equal(back["shape"][3], r.samples[3].params.momo.shape)
    assert back["pose"].shape == (25, 7) and back["light"].shape == (25, 9, 3)
    assert back["attrs"]["temperature"] == 4.0 and list(back["attrs"]["seeds"]) == [2, 3]
    with pytest.raises(un.UncertaintyError, match="not a samples file"):
        un.read_samples(tmp_path / "missing.h5")
    with pytest.raises(un.UncertaintyError, match="no samples"):
        un.write_samples(tmp_path / "empty.h5", [[]])


def test_heat_maps_draw_the_face_and_a_labelled_colour_bar(face):
    _, _, truth = _target(face, size=128)
    r = MoMoRenderer(face)
    img = un.heat_maps(r, truth, [("mm", np.linspace(0, 3, face.n_vertices)), ("", np.zeros(face.n_vertices))])
    assert img.shape[2] == 3 and img.shape[1] == 2 * 256 + 6 and img.shape[0] == 256 + 40
    bar = img[256 + 4:256 + 16, 8:248]
    assert np.allclose(bar[:, 0], un.colormap(0.0)) and np.allclose(bar[:, -1], un.colormap(1.0))
    assert (img[256 + 22:256 + 32] == 1.0).all(2).any()          # the labels are drawn (white)


def test_the_second_view_turns_to_the_side_the_camera_saw_least(face):
    _, _, truth = _target(face)                       # yaw 0.3: the subject's left seen less
    assert un.other_side(truth).pose.yaw == pytest.approx(-0.6)
    turned = truth.with_pose(truth.pose.copy_with(yaw=-0.8))
    assert un.other_side(turned).pose.yaw == pytest.approx(0.8)
    assert un.other_side(truth.with_pose(truth.pose.copy_with(yaw=0.0))).pose.yaw == pytest.approx(-0.6)
    assert un.other_side(truth).pose.translation == truth.pose.translation and un.other_side(truth).momo == truth.momo
    # the vertices the fitted view hides are mostly seen in the other one
    r = MoMoRenderer(face)
    far = ~r.vertex_visibility(truth.with_pose(truth.pose.copy_with(yaw=0.6)))
    assert r.vertex_visibility(truth.with_pose(truth.pose.copy_with(yaw=0.6)).with_pose(
        un.other_side(truth.with_pose(truth.pose.copy_with(yaw=0.6))).pose))[far].mean() > 0.6


def test_options_chains_seeds():
    from momo_prt.core.fitting.running.parallel_chains import chain_seeds
    assert chain_seeds(5, 3) == [5, 6, 7]
    o = dataclasses.replace(_options(), seed=6)
    assert o.seed == 6


def test_block_vectors_round_trip_and_invalid_blocks_are_rejected(face):
    from momo_prt.core.fitting.mcmc.adaptive import BlockProposal, block_units, block_vector, with_block
    _, _, truth = _target(face)
    for block in ("geometry", "appearance"):
        x = block_vector(block, truth)
        assert len(block_units(block, truth)) == x.size
        assert with_block(block, truth, x) == truth
        y = x + 0.01
        np.testing.assert_allclose(block_vector(block, with_block(block, truth, y)), y, atol=1e-12)
    x = block_vector("geometry", truth)
    units = block_units("geometry", truth)
    behind = x.copy()
    behind[units.index("depth")] = 100.0                       # the face behind the camera
    assert with_block("geometry", truth, behind) is None
    move = BlockProposal("geometry", truth, frozen={"depth", "focal"})
    q, ratio, name = move.propose(truth, np.random.default_rng(0))
    assert name == "adaptive-geometry" and ratio == 0.0 and q != truth
    assert q.pose.translation[2] == truth.pose.translation[2] and q.camera.focal_length == truth.camera.focal_length


def test_effective_sample_size_of_independent_and_autocorrelated_chains():
    rng = np.random.default_rng(5)
    iid = rng.normal(0, 1, (2, 2000))
    assert un.effective_sample_size(iid) == pytest.approx(4000, rel=0.15)
    phi, x = 0.9, np.zeros(20000)
    e = rng.normal(0, 1, x.size)
    for t in range(1, x.size):
        x[t] = phi * x[t - 1] + e[t]
    assert un.effective_sample_size([x]) == pytest.approx(x.size * (1 - phi) / (1 + phi), rel=0.25)
    assert un.effective_sample_size([np.ones(10)]) == 10 and np.isnan(un.effective_sample_size([[1.0, 2.0]]))


def test_the_laplace_posterior_of_a_landmark_only_shape_fit_is_the_closed_form(face):
    """core.uncertainty.laplace with the pose fixed and no image term, against the closed-form posterior of
    the orthographic landmark case: per-vertex std √diag(B Σ Bᵀ) with B the shape basis."""
    from momo_prt.core.uncertainty.laplace import laplace_position_std
    model, lm, base, window, A, x0, target, mu, cov = _orthographic_landmark_case(face, K=3, sigma=4.0)
    p = base.with_momo(MoMoInstance(tuple(mu), (0.0,)))
    std = laplace_position_std(MoMoRenderer(model), p, lm.names, [None], with_pose=False, lm_sdev=4.0)[None]
    B = np.stack([model.shape_points(np.eye(3)[k]) - model.shape_points(np.zeros(3)) for k in range(3)], 2)
    expected = np.sqrt(np.einsum("vik,kl,vil->v", B, cov, B))
    np.testing.assert_allclose(std["model"], expected, rtol=1e-3)
    assert std["placed"].shape == expected.shape


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_at_the_truth_the_posterior_leaves_the_far_side_more_open_where_the_face_is_placed(face, seed):
    """The posterior linearised at the truth of a yaw-0.6 target (core.uncertainty.laplace: shape, angles,
    translation and focal length free, the image at the default 8 effective pixels) — what a
    perfectly mixing sampler would show. In the placed frame the hidden vertices' median std
    exceeds the seen ones' by more than 5 % (measured 10–19 %); in the model frame it does *not*
    (0.94–0.97): there the pose's spread, compensated by the shape, lands on the seen side. This
    is why the summaries are placed (core/uncertainty/posterior.py)."""
    from momo_prt.core.uncertainty.laplace import laplace_position_std
    img, lms, truth, seen = un.far_side_target(face, seed)
    o = FitOptions()
    std = laplace_position_std(MoMoRenderer(face), truth, [lm.name for lm in lms if lm.visible],
                               [o.sample_effective_pixels], pixel_sdev=o.pixel_sdev,
                               lm_sdev=o.lm_sdev)[o.sample_effective_pixels]

    def far_over_near(v):
        return np.median(v[~seen]) / np.median(v[seen])
    placed, model_frame = far_over_near(std["placed"]), far_over_near(std["model"])
    assert placed > 1.05 and model_frame < 1.0, (placed, model_frame)


@pytest.mark.slow
@pytest.mark.lane_b      # CI's lanes evened out (testing.md)
def test_with_the_default_sampling_the_far_side_is_more_uncertain_than_the_near_side(face, in_two_processes):
    """The far-side check: yaw 0.6, the default sampling (8 effective pixels, 100 samples
    every 20th), the landmarks a detector would see. The hidden vertices' median position std
    (placed frame) exceeds the seen ones' by more than 5 %, on each of three targets; measured
    (fit seeds 1–3, default and one BLAS thread, 15 fits): 11–24 %; the depth std 10–41 %."""
    o = FitOptions(iterations=1000, landmark_iterations=300, n_shape=10, n_color=10, n_expression=0, seed=1,
                   samples=100, sample_every=20)

    def far_over_near(seed):
        img, lms, truth, seen = un.far_side_target(face, seed)
        res = run_fit(FitSetup(face, img, lms, o))
        s = un.summarise(face, res.best, [res.samples])
        return np.median(s.position_std[~seen]) / np.median(s.position_std[seen])
    ratios = in_two_processes(far_over_near, [0, 1, 2])
    assert min(ratios) > 1.05, ratios


@pytest.mark.slow
@pytest.mark.lane_b          # the longest test: CI runs it in lane B (./run)
def test_the_default_temperature_covers_held_out_targets_about_as_often_as_nominal(face, in_two_processes):
    """The calibration, on 12 held-out targets (``calibration_targets(face, 12, 200)``;
    the default effective pixels were chosen on seed 100's): with the default sampling settings
    the mean 2σ coverage of the true vertex coordinates (placed frame) lies within 0.1 of nominal
    (0.954), in [0.85, 1.0]. The fits run two at a time. Measured: 0.938 (per fit 0.47–1.0; in the model frame 0.928); started with
    ``OPENBLAS_NUM_THREADS=1`` the chains take other paths: 0.937 (0.77–1.0; model frame
    0.868). A few fits end off along the perspective ridge (docs/results.md). The raw
    likelihood, same targets, covers far less (0.01–0.02) — the check can fail. The chain alone, as
    the calibration was chosen (after the mode finder, which reaches these in-model targets' truth
    to 0.1 mm, even the raw likelihood's samples cover it: 0.97)."""
    o = FitOptions(iterations=1000, landmark_iterations=300, n_shape=10, n_color=10, n_expression=0, seed=1,
                   samples=100, sample_every=20, mode_finder=False)
    assert o.sample_effective_pixels == 8.0 and o.sample_burn_in == 2000
    raw_options = dataclasses.replace(o, sample_effective_pixels=None)
    targets = un.calibration_targets(face, 12, 200)

    def coverage(job):
        options, (img, lms, truth) = job
        res = run_fit(FitSetup(face, img, lms, options))
        return un.calibration(face, un.summarise(face, res.best, [res.samples]), truth)["coverage"]
    *calibrated, raw = in_two_processes(coverage, [(o, t) for t in targets] + [(raw_options, targets[0])])
    assert 0.85 <= np.mean(calibrated) <= 1.0, calibrated
    assert raw < 0.5, raw


@pytest.mark.slow
@pytest.mark.parametrize("reference_bugs", [False, True])
def test_distance_and_dolly_moves_sample_a_known_density_over_distance_and_focal_length(reference_bugs):
    """The distance move (focal length compensating) and the sampling phase's dolly move are
    translations in (d, f/d) and (ln d, ln f), not in (d, f) (the dolly also jumps to a focal
    length drawn from a log-normal of its own, here wider than the density's and off-centre); with their
    Jacobians in the transition ratio, an MH chain of them (plus the focal-length move) samples a density given
    over (distance, focal length): here d ~ N(1000, 250²) mm, ln f ~ N(ln 7.5, 0.3²). Without the
    distance move's Jacobian (scalismo-faces, ``reference_bugs``) the chain samples the density
    times 1/d: the mean distance comes out short (≈ σ²/d = 62 mm with that move alone), which the check sees."""
    from momo_prt.core.fitting.mcmc.adaptive import LogDolly
    from momo_prt.core.fitting.mcmc.mh import Mixture, accept

    def log_density(p):
        d = p.view.translation[2] - p.pose.translation[2]
        f = p.camera.focal_length
        return -0.5 * ((d - 1000.0) / 250.0) ** 2 - 0.5 * (math.log(f / 7.5) / 0.3) ** 2 - math.log(f)
    moves = Mixture([(1.0, pr.GaussianDistance(200.0, reference_bugs)), (1.0, pr.FocalLength(0.2)), (1.0, LogDolly(0.15, prior=(math.log(7.5) + 0.3, 0.5), independent=0.9))])
    rng = np.random.default_rng(5)
    p = RenderParameter.default_square()
    cur = log_density(p)
    d, lf = [], []
    for i in range(150000):
        q, ratio, _ = moves.propose(p, rng)
        new = log_density(q) if np.isfinite(ratio) else -math.inf
        if accept(new, cur, ratio, rng):
            p, cur = q, new
        if i >= 2000 and i % 5 == 0:
            d.append(p.view.translation[2] - p.pose.translation[2])
            lf.append(math.log(p.camera.focal_length))
    d, lf = np.array(d), np.array(lf)
    err_d = 250.0 / math.sqrt(un.effective_sample_size([d]))
    if reference_bugs:
        assert np.mean(d) < 1000.0 - 4 * err_d, (np.mean(d), err_d)
        return
    assert abs(np.mean(d) - 1000.0) < 4 * err_d and np.std(d) == pytest.approx(250.0, rel=0.1), (np.mean(d), err_d)
    assert abs(np.mean(lf) - math.log(7.5)) < 4 * 0.3 / math.sqrt(un.effective_sample_size([lf]))
    assert np.std(lf) == pytest.approx(0.3, rel=0.1)


def test_the_focal_prior_is_the_log_normal_density_per_unit_focal_length():
    """The sampling phase's focal prior: ln f ~ N(ln f₀, 0.5²) as a density over f (what the
    moves' transition ratios are written for), i.e. scipy's log-normal up to a constant."""
    from scipy import stats
    from momo_prt.core.model.priors import FOCAL_LOG_SDEV, focal_log_prior
    f = np.array([2.0, 5.0, 7.5, 12.0, 40.0])
    ours = np.array([focal_log_prior(x, 7.5) for x in f])
    ref = stats.lognorm(s=FOCAL_LOG_SDEV, scale=7.5).logpdf(f)
    assert np.allclose(ours - ours[2], ref - ref[2], atol=1e-12)


def test_a_fixed_focal_length_stays_fixed_under_the_distance_moves():
    """With the focal length not fitted, the pose proposals' distance moves only move the face
    (scalismo-faces' compensateScaling = false); fitted, they change it (a dolly zoom)."""
    rng = np.random.default_rng(2)
    for fitted in (False, True):
        prop = pr.pose_proposal(lambda name: (lambda q: (0.0, 0.0)), adapt_distance=True, fit_focal_length=fitted)
        p = RenderParameter.default_square()
        focals, distances = set(), set()
        for _ in range(300):
            p, _, _ = prop.propose(p, rng)
            focals.add(p.camera.focal_length)
            distances.add(p.pose.translation[2])
        assert len(distances) > 50
        assert (focals == {7.5}) != fitted, (fitted, len(focals))
