"""Fitting foundations: evaluators, MH mechanics, SH light solver."""
import math

import numpy as np
import pytest

from momo_prt.core.render import sh
from momo_prt.core.fitting.problem import evaluators as ev
from momo_prt.core.fitting.problem.light_solver import inverse_color_transform, solve_light
from momo_prt.core.fitting.mcmc.mh import Mixture, accept
from momo_prt.core.render.params import ColorTransform, ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer, PRTRenderer, apply_color_transform
from momo_prt.core.synthetic import synthesize
from momo_prt.core.model.transfer_model import LinearTransferModel, model_fingerprint


@pytest.fixture(scope="module")
def face(fake_ao):
    return synthesize("low", 0, fake_ao).deluminated


def test_landmark_gaussian_matches_the_reference_test():
    s = 1.5
    got = ev.landmarks_log_value([[2 * s, 0.0]], [[0.0, 0.0]], s)
    assert got == pytest.approx(-math.log(2 * math.pi) - 2 * math.log(s) - 2.0)


def test_prior_and_pixel_norms():
    assert ev.prior_log_value([1.0, -1.0], [0.0]) == pytest.approx(-1.5 * math.log(2 * math.pi) - 1.0)
    assert ev.prior_log_value([], []) == 0.0
    s = 0.043
    assert ev.gaussian_pixel_norm(s, reference_bugs=True) == pytest.approx(-math.log(2 * math.pi) - 3 * math.log(s))
    assert ev.gaussian_pixel_norm(s) == pytest.approx(-1.5 * math.log(2 * math.pi) - 3 * math.log(s))


def test_histogram_background_bins_and_density():
    img = np.zeros((2, 2, 4))
    img[..., 3] = 1
    img[0, 0, :3] = 1.0          # bin 24 (clamped)
    img[0, 1, :3] = 0.04         # 0.04·25 = 1 → bin 1
    img[1, 0, :3] = 0.0399       # bin 0
    img[1, 1, :3] = 0.0
    bg = ev.HistogramBackground(img)
    assert list(bg.index(img[..., :3].reshape(-1, 3))) == [24 * 651, 651, 0, 0]
    np.testing.assert_allclose(bg.log_value(np.array([[0.0, 0, 0]])), math.log(0.5) + 3 * math.log(25))


def test_image_likelihood_counts_face_pixels_only():
    rng = np.random.default_rng(0)
    target = np.concatenate([rng.uniform(0, 1, (6, 5, 3)), np.ones((6, 5, 1))], -1)
    e = ev.ImageEvaluator(target, 0.05)
    render = np.zeros((6, 5, 4))
    assert e.log_value(render) == -math.inf
    render[2:4, 1:3] = target[2:4, 1:3]
    expected = (e.norm - e.background.reshape(6, 5)[2:4, 1:3]).sum()
    assert e.log_value(render) == pytest.approx(expected)
    pix = np.array([2 * 5 + 1, 2 * 5 + 2, 3 * 5 + 1, 3 * 5 + 2])
    assert e.log_value_fragments(pix, target.reshape(-1, 4)[pix, :3].T) == pytest.approx(expected)


def test_mh_acceptance_rate_of_a_worse_proposal():
    rng = np.random.default_rng(1)
    delta = 0.7
    rate = np.mean([accept(-delta, 0.0, 0.0, rng) for _ in range(40000)])
    assert rate == pytest.approx(math.exp(-delta), abs=0.01)
    assert accept(1.0, 0.0, 0.0, rng) and not accept(-math.inf, 0.0, 0.0, rng)
    with pytest.raises(ValueError):
        accept(0.0, 0.0, float("nan"), rng)


def test_mixture_selection_frequencies():
    class P:
        def __init__(self, name):
            self.name = name
    m = Mixture([(1.0, P("a")), (3.0, P("b")), (0.0, P("never")), (4.0, P("c"))])
    rng = np.random.default_rng(2)
    picks = [m.select(rng).name for _ in range(40000)]
    for name, w in (("a", 1 / 8), ("b", 3 / 8), ("c", 4 / 8)):
        assert picks.count(name) / len(picks) == pytest.approx(w, abs=0.01)
    assert "never" not in picks


def _light():
    L = np.zeros((9, 3))
    L[0], L[1], L[2], L[3], L[6] = [1.0, 0.9, 0.8], [0.3, 0.2, 0.1], [0.2, 0.2, 0.3], [-0.25, 0.0, 0.1], [0.1, 0.05, 0]
    return SphericalHarmonicsLight(L)


def _params():
    return RenderParameter.default_square().with_image_size(ImageSize(96, 96)).with_pose(
        Pose(1.0, (0, 0, -1000), roll=0.1, yaw=0.4, pitch=-0.1)).with_momo(MoMoInstance((0.5, -0.3), (0.4,)))


def test_light_solver_recovers_a_known_light_local(face):
    r = MoMoRenderer(face)
    ct = ColorTransform((1.1, 0.95, 1.0), 0.9, (0.02, 0.0, -0.01))
    truth = _params().with_environment_map(_light()).with_color_transform(ct)
    target = r.render(truth)
    start = truth.with_environment_map(SphericalHarmonicsLight.frontal().with_number_of_bands(2))
    got = solve_light(r, start, target)
    np.testing.assert_allclose(got.array, truth.environment_map.array, atol=1e-8)
    sub = solve_light(r, start, target, n_samples=100, rng=np.random.default_rng(0))
    np.testing.assert_allclose(sub.array, truth.environment_map.array, atol=1e-6)


def test_light_solver_recovers_a_known_light_prt(face):
    rng = np.random.default_rng(3)
    T0 = sh.kernel(9)[None] * sh.basis(rng.standard_normal((face.n_vertices, 3)), 9) * rng.uniform(0.5, 1, (face.n_vertices, 1))
    tm = LinearTransferModel(T0, rng.normal(0, 0.02, (2, face.n_vertices, 9)), 3, model_fingerprint(face, 2))
    r = PRTRenderer(face, tm)
    truth = _params().with_environment_map(_light())
    target = r.render(truth)
    got = solve_light(r, truth.with_environment_map(SphericalHarmonicsLight.zero(2)), target)
    np.testing.assert_allclose(got.array, truth.environment_map.array, atol=1e-8)


def test_robust_light_solver_ignores_outlier_pixels(face):
    r = MoMoRenderer(face)
    truth = _params().with_environment_map(_light())
    target = r.render(truth).copy()
    vis = r.visibility(truth)
    bad = np.random.default_rng(4).choice(vis.pixels, vis.count // 10, replace=False)
    target.reshape(-1, 4)[bad, :3] = [0.05, 0.03, 0.02]          # "hair" inside the face
    plain = solve_light(r, truth, target)
    robust = solve_light(r, truth, target, robust=0.2)
    err = lambda L: np.abs(L.array - truth.environment_map.array).max()  # noqa: E731
    assert err(robust) < 0.5 * err(plain)


def test_inverse_color_transform_round_trip():
    ct = ColorTransform((1.2, 0.8, 1.05), 0.7, (0.03, -0.02, 0.01))
    x = np.random.default_rng(5).uniform(0, 1, (3, 20))
    np.testing.assert_allclose(inverse_color_transform(ct, apply_color_transform(ct, x)), x, atol=1e-12)
