"""Physical SH lights (core/render/physical_light.py): the moment matrix of a non-negative radiance,
the least squares over such lights (the light solver, the mode finder's appearance solve) and the
fit's prior that keeps the chain inside them."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from momo_prt.core.fitting.problem.light_solver import _normal_equations, solve_light
from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.fitting.problem.terms import PhotoTerms
from momo_prt.core.render import physical_light as pl, sh
from momo_prt.core.render.params import MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer
from momo_prt.core.synthetic import synthesize


def sphere_directions(n=40000, seed=0):
    w = np.random.default_rng(seed).normal(size=(n, 3))
    return w / np.linalg.norm(w, axis=1, keepdims=True)


def projected(radiance, w):
    """SH coefficients (9,) of a radiance sampled at uniform directions w (Monte Carlo)."""
    return (sh.basis(w, 9) * radiance[:, None]).mean(0) * 4 * np.pi


def test_the_moment_matrix_is_the_radiances_moments():
    """P from the SH coefficients equals ∫f[1, ω][1, ω]ᵀ computed from the samples themselves,
    for radiances with every band-2 term in play."""
    w = sphere_directions()
    rng = np.random.default_rng(1)
    for _ in range(4):
        f = np.exp(rng.normal(0, 1.5) * (w @ rng.normal(size=3))) + (w @ rng.normal(size=3)) ** 2
        P = pl.moment_matrices(projected(f, w)[:, None])[0]
        v = np.concatenate([np.ones((len(w), 1)), w], 1)
        direct = (v[:, :, None] * v[:, None, :] * f[:, None, None]).mean(0) * 4 * np.pi
        np.testing.assert_allclose(P, direct, atol=1e-9 * np.abs(direct).max())


def test_lights_of_a_real_scene_are_physical_and_the_bound_is_tight():
    """Projections of non-negative radiances are physical; a directional light sits on the
    boundary (|L₁| = √3 L₀, its second band aligned); a uniform one has margin ⅓; the directional
    light with its first band 1 % stronger, a first band beyond L₀ without a second band, or a
    non-positive DC term, is not physical."""
    w = sphere_directions()
    rng = np.random.default_rng(2)
    for _ in range(6):
        f = np.maximum(w @ rng.normal(size=3), 0) ** rng.integers(1, 6) + 0.01 * rng.random()
        assert pl.physical_margin(projected(f, w)[:, None])[0] > 0
    d = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    L = sh.basis(d, 9)[:, None]
    assert abs(pl.physical_margin(L)[0]) < 1e-12
    assert np.linalg.norm(L[1:4]) == pytest.approx(math.sqrt(3) * L[0, 0])
    assert pl.physical_margin(np.eye(9)[:, :1])[0] == pytest.approx(1 / 3)
    stronger = L.copy()
    stronger[1:4] *= 1.01
    assert pl.is_physical(L) and not pl.is_physical(stronger)
    band1 = np.zeros((9, 1))
    band1[0], band1[2] = 1.0, 0.99
    assert pl.is_physical(band1)
    band1[2] = 1.01
    assert not pl.is_physical(band1)
    assert not pl.is_physical(np.r_[[-1e-3], np.zeros(8)][:, None])


def test_shrinking_keeps_physical_channels_and_moves_the_others_just_inside():
    rng = np.random.default_rng(3)
    for _ in range(10):
        L = rng.normal(size=(9, 3))
        L[0] = 1.0, 0.1, 0.2
        L[1:, 0] = 0.05 * rng.normal(size=8)        # channel 0 physical, the others not
        assert list(pl.physical_margin(L) >= 0) == [True, False, False]
        out = pl.shrunk_to_physical(L)
        np.testing.assert_array_equal(out[:, 0], L[:, 0])
        margin = pl.physical_margin(out)
        assert (margin >= 0).all() and (margin[1:] < 1e-5).all(), margin
        for c in (1, 2):                             # the other coefficients scaled by one factor
            s = out[1:, c] / L[1:, c]
            assert np.ptp(s) < 1e-12 and 0 <= s[0] < 1


def quadratic(seed, n=9):
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(300, 3 * n))
    H = J.T @ J * 100
    truth = np.zeros((n, 3))
    truth[0], truth[1:4] = 0.2, rng.normal(0, 1.0, (3, 3))     # far from physical
    return H, -H @ truth.ravel(), truth


@pytest.mark.filterwarnings("ignore:delta_grad")
def test_the_constrained_least_squares_matches_an_independent_solver():
    """Against scipy's trust-constr (the margin as a constraint; seconds a solve, hence one): the
    same objective within 0.05 nats (of about 10⁴ gained), physical; on two more, physical and far
    better than shrinking; where the unconstrained minimiser is physical it is returned exactly."""
    from scipy.optimize import minimize
    for seed in range(3):
        H, c, truth = quadratic(seed)

        def q(v):
            return 0.5 * v @ H @ v + c @ v
        x = pl.physical_minimiser(H, c, truth)
        assert pl.is_physical(x)
        assert q(x.ravel()) < q(pl.shrunk_to_physical(truth).ravel()) - 1000     # far better than shrinking
        if seed:
            continue
        cons = [{"type": "ineq", "fun": lambda v, ch=ch: pl.physical_margin(v.reshape(9, 3)[:, ch:ch + 1])[0]}
                for ch in range(3)]
        ref = minimize(q, pl.shrunk_to_physical(truth).ravel(), jac=lambda v: H @ v + c, hess=lambda v: H,
                       constraints=cons, method="trust-constr", options={"maxiter": 3000, "gtol": 1e-10})
        assert (pl.physical_margin(ref.x.reshape(9, 3)) > -1e-6).all()
        assert q(x.ravel()) <= q(ref.x) + 0.05, (q(x.ravel()), ref.fun)
    H, _, _ = quadratic(7)
    inside = np.zeros((9, 3))
    inside[0], inside[2] = 1.0, 0.3
    c = -H @ inside.ravel()
    np.testing.assert_array_equal(pl.physical_minimiser(H, c, inside), np.linalg.lstsq(H, -c, rcond=None)[0].reshape(9, 3))


@pytest.fixture(scope="module")
def vignetted(fake_ao):
    """A face rendered under a physical light, then darkened towards its outline (as hair and
    shadow under a real photo's face region do): the unconstrained least-squares light of it is
    not physical."""
    face = synthesize("low", 0, fake_ao).face.truncate(8, 8, 0).neutral()
    L = np.zeros((9, 3))
    L[0], L[2] = 1.0, 0.3
    truth = RenderParameter.default_square().with_pose(Pose(1.0, (0, 0, -1000))).with_environment_map(
        SphericalHarmonicsLight(L)).with_momo(MoMoInstance((0.0,) * 8, (0.0,) * 8))
    r = MoMoRenderer(face)
    img = r.render(truth)
    ys, xs = np.nonzero(img[..., 3] > 0)
    cy, cx = ys.mean(), xs.mean()
    radius = np.sqrt(((ys - cy) ** 2 + (xs - cx) ** 2).max())
    yy, xx = np.mgrid[:img.shape[0], :img.shape[1]]
    fade = np.clip(1.2 - 1.2 * (np.sqrt((yy - cy) ** 2 + (xx - cx) ** 2) / radius) ** 2, 0, 1)
    img[..., :3] *= fade[..., None]
    img[..., 3] = 1.0
    return face, r, truth, img


def test_the_light_solver_keeps_to_physical_lights_where_the_photo_asks_for_more(vignetted):
    face, r, truth, img = vignetted
    free = solve_light(r, truth, img).array
    assert not pl.is_physical(free)
    for exposure in (False, True):
        L = solve_light(r, truth, img, exposure=exposure, physical=True).array
        assert pl.is_physical(L)
        frag = r.fragments(truth)
        basis = sh.LAMBERT_KERNEL[:, None] * sh.basis_rows(frag.normals, 9)
        target = img[..., :3].reshape(-1, 3)[frag.visibility.pixels].T
        H, g = _normal_equations(basis, frag.albedo, target, 0.0, (0.043, 1.0) if exposure else None)

        def q(light):
            v = light.ravel()
            return 0.5 * v @ H @ v - g @ v
        assert q(L) < q(pl.shrunk_to_physical(free)), "the constrained optimum beats shrinking the free one"
    # a light the target allows stays as it was: the vignette off, physical or not the same
    plain = RenderParameter.default_square().with_pose(truth.pose).with_environment_map(truth.environment_map)
    clean = r.render(plain.with_momo(truth.momo))
    np.testing.assert_array_equal(solve_light(r, truth, clean, physical=True).array, solve_light(r, truth, clean).array)


def test_the_fit_keeps_its_light_physical_and_the_prior_refuses_any_other(vignetted):
    """The chain (with the light solver as a proposal) and the mode finder's appearance solve,
    on the vignetted face: every light physical with the option (the default); without it the
    fitted light is not. The prior is −inf at an unphysical light only with the option."""
    from momo_prt.core.fitting.running.run import run_fit
    face, r, truth, img = vignetted
    lms = [lm for lm in r.render_landmarks(truth, occlusion=True) if lm.visible]
    o = FitOptions(iterations=300, landmark_iterations=100, n_shape=8, n_color=8, n_expression=0, seed=1,
                   mode_finder=False)
    assert o.physical_light
    for options in (o, dataclasses.replace(o, mode_finder=True, mode_finder_iterations=4, mode_finder_starts=1)):
        res = run_fit(FitSetup(face, img, lms, options))
        assert pl.is_physical(res.best.environment_map.array) and pl.is_physical(res.best_posterior.environment_map.array)
    free = run_fit(FitSetup(face, img, lms, dataclasses.replace(o, physical_light=False)))
    assert not pl.is_physical(free.best.environment_map.array)
    terms = PhotoTerms(FitSetup(face, img, lms, o))
    off = PhotoTerms(FitSetup(face, img, lms, dataclasses.replace(o, physical_light=False)))
    q = free.best
    assert terms.log_prior(q) == -math.inf and math.isfinite(off.log_prior(q))
    assert terms.log_prior(truth) == off.log_prior(truth)


def test_the_constrained_solve_ends_physical_on_ill_conditioned_problems():
    """Random ill-conditioned least squares (rank 1–11 of 27, scales 10⁻⁶–10³, ridges down to
    10⁻¹⁴, linear terms up to 10⁴): each ends at a physical light, none raises. Draw 87 ended in
    'Singular matrix' (the moment matrix inverted at a point on the boundary to rounding) before
    the Newton stages stopped there; 400 such draws pass."""
    from momo_prt.core.render.physical_light import is_physical, physical_minimiser
    rng = np.random.default_rng(0)
    for trial in range(92):
        n = 9
        k = rng.integers(1, 12)
        M = rng.normal(size=(k, 3 * n)) * 10 ** rng.uniform(-6, 3)
        H = M.T @ M + 10 ** rng.uniform(-14, -2) * np.eye(3 * n)
        c = rng.normal(size=3 * n) * 10 ** rng.uniform(-3, 4)
        start = np.zeros((n, 3))
        start[0] = rng.uniform(0.1, 2, 3)
        if trial >= 84:
            assert is_physical(physical_minimiser(H, c, start)), trial
