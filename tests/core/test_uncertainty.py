"""Issue 17: posterior samples — the tempered chain against a closed-form posterior, the engine's
sampling phase (determinism, the fit unchanged, bounded memory), summaries, split-R̂, samples.h5."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from momo_prt.core import uncertainty as un
from momo_prt.core.fitting import evaluators as ev
from momo_prt.core.fitting import proposals as pr
from momo_prt.core.fitting.fitter import LandmarkModel
from momo_prt.core.fitting.options import FitOptions
from momo_prt.core.fitting.sampling import tempered_chain
from momo_prt.core.fitting.setup import FitSetup
from momo_prt.core.params import Camera, ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.renderer import MoMoRenderer
from momo_prt.core.synthetic import synthesize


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


@pytest.mark.slow
def test_the_tempered_chain_samples_a_closed_form_gaussian_posterior(face):
    """Landmark-only fit of 3 shape coefficients at a fixed orthographic pose: landmarks are linear
    in α, so N(0, I) prior × Gaussian landmark likelihood is Gaussian with Σ = (AᵀA/σ² + I)⁻¹,
    μ = Σ Aᵀ(t − x₀)/σ². The chain (the engine's shape proposals, adapted during burn-in) must
    reproduce μ within 4 Monte-Carlo standard errors (batch means) and Σ's diagonal within 15 %."""
    K, sigma = 3, 4.0
    model = face.truncate(K, 1, 0)
    names = list(model.landmarks)[:12]
    lm = LandmarkModel(model, names)
    base = RenderParameter.default_square().with_image_size(ImageSize(200, 200)).with_camera(
        Camera(50.0, (0.0, 0.0), (36.0, 24.0), 10.0, 1e6, True)).with_pose(Pose(1.0, (0, 0, -1000), yaw=0.2))

    def window(alpha):
        return lm.window(base.with_momo(MoMoInstance(tuple(alpha), (0.0,))))[:, :2].ravel()
    x0 = window(np.zeros(K))
    A = np.stack([window(np.eye(K)[k]) - x0 for k in range(K)], 1)
    np.testing.assert_allclose(window([0.3, -0.2, 0.5]), x0 + A @ [0.3, -0.2, 0.5], atol=1e-9)   # linear
    target = (x0 + A @ np.array([1.0, -0.5, 0.3]) + np.random.default_rng(3).normal(0, sigma, x0.size)).reshape(-1, 2)
    cov = np.linalg.inv(A.T @ A / sigma ** 2 + np.eye(K))
    mu = cov @ A.T @ (target.ravel() - x0) / sigma ** 2

    def log_lm(p):
        return ev.landmarks_log_value(lm.window(p)[:, :2], target, sigma)

    def log_prior(p):
        return ev.prior_log_value(p.momo.shape, (), ())
    start = base.with_momo(MoMoInstance((0.0,) * K, (0.0,)))
    burn, total, every = 2000, 42000, 10
    rng = np.random.default_rng(0)
    chain = tempered_chain(start, (log_lm(start), log_prior(start)), [(log_lm, 1.0), (log_prior, 1.0)],
                           pr.coefficient_mixture("shape"), total, burn, rng)
    kept = np.array([p.momo.shape for j, _, _, p, _ in chain if j > burn and (j - burn) % every == 0])
    assert len(kept) == (total - burn) // every
    batches = kept.reshape(20, -1, K).mean(1)
    se = batches.std(0, ddof=1) / np.sqrt(len(batches))
    assert np.all(np.abs(kept.mean(0) - mu) < 4 * se + 1e-3), (kept.mean(0), mu, se)
    np.testing.assert_allclose(np.diag(np.cov(kept.T)), np.diag(cov), rtol=0.15)


def _options(**kw):
    return FitOptions(**{"iterations": 150, "landmark_iterations": 50, "n_shape": 10, "n_color": 10,
                         "n_expression": 0, "seed": 2, "samples": 20, "sample_every": 5, "sample_burn_in": 100, **kw})


def test_samples_are_deterministic_and_leave_the_fit_unchanged(face):
    img, lms, _ = _target(face)
    a = FitSetup(face, img, lms, _options()).run()
    b = FitSetup(face, img, lms, _options()).run()
    none = FitSetup(face, img, lms, _options(samples=0)).run()
    assert len(a.samples) == 20 and [s.iteration for s in a.samples] == list(range(105, 201, 5))
    assert [s.params for s in a.samples] == [s.params for s in b.samples]
    assert a.best == none.best and none.samples == []
    # tempered: the chain moves far more than at the raw likelihood
    raw = FitSetup(face, img, lms, _options(sample_effective_pixels=None)).run()
    spread = lambda r: np.std([s.params.momo.shape for s in r.samples], axis=0).mean()   # noqa: E731
    assert spread(a) > 3 * spread(raw), (spread(a), spread(raw))


def _live_parameters():
    """How many RenderParameter objects are alive (what a sampler's memory grows with)."""
    import gc
    gc.collect()
    return sum(isinstance(o, RenderParameter) for o in gc.get_objects())


@pytest.mark.slow
def test_memory_stays_bounded_by_the_number_of_samples(face):
    """10,000 sampling iterations keep 50 samples: between iteration 2,000 and 10,000 the live
    parameter sets grow by the 40 samples kept in between (plus a few), not by the 8,000 states
    seen — the second run, which holds every state, shows that the check can fail."""
    img, lms, _ = _target(face, size=32)

    def run(o, keep_all=False):
        marks, kept = {}, []
        gen = FitSetup(face, img, lms, o).steps()
        while True:
            try:
                step = next(gen)
            except StopIteration as stop:
                return stop.value, marks
            if keep_all:
                kept.append(step.current)                 # what an unbounded sampler would hold
            if step.phase == "sample" and step.iteration in (2000, 10000):
                marks[step.iteration] = _live_parameters()
    o = _options(samples=50, sample_every=200, sample_burn_in=0, iterations=0, landmark_iterations=0)
    result, marks = run(o)
    assert len(result.samples) == 50
    assert marks[10000] - marks[2000] <= 40 + 10, marks
    _, unbounded = run(o, keep_all=True)
    assert unbounded[10000] - unbounded[2000] > 1000, unbounded


def test_summaries_equal_a_direct_computation(face):
    rng = np.random.default_rng(1)
    _, _, truth = _target(face)
    params = [truth.with_momo(truth.momo.copy_with(shape=tuple(rng.normal(0, 1, 10)), color=tuple(rng.normal(0, 1, 10))))
              for _ in range(30)]
    s = un.summarise(face, truth, [params[:15], params[15:]])
    pts = np.array([face.shape_points(p.momo.shape) for p in params])
    col = np.array([face.colors(p.momo.color) for p in params])
    np.testing.assert_allclose(s.axis_std, pts.std(0, ddof=1), rtol=1e-9)
    np.testing.assert_allclose(s.position_std, np.sqrt((pts.var(0, ddof=1)).sum(1)), rtol=1e-9)
    np.testing.assert_allclose(s.albedo_std, np.sqrt(col.var(0, ddof=1).mean(1)), rtol=1e-9)
    np.testing.assert_allclose(s.mean_points, pts.mean(0), atol=1e-9)
    assert s.n_samples == 30 and s.depth_std.shape == (face.n_vertices,)
    # the posterior mean's coefficients are the samples' mean
    np.testing.assert_allclose(s.mean_params.momo.shape, np.mean([p.momo.shape for p in params], 0), atol=1e-12)
    c = un.calibration(face, s, params[0])
    assert 0.0 <= c["coverage"] <= 1.0 and -1.0 <= c["rank_correlation"] <= 1.0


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
    r = FitSetup(face, img, lms, _options()).run()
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


def test_options_chains_seeds():
    from momo_prt.core.fitting.chains import chain_seeds
    assert chain_seeds(5, 3) == [5, 6, 7]
    o = dataclasses.replace(_options(), seed=6)
    assert o.seed == 6
