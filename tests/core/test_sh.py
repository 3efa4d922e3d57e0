"""Spherical harmonics: reference values, orthonormality, Lambert integrals, rotations."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from momo_prt.core.render import sh
from momo_prt.core.render.params import SphericalHarmonicsLight


def sphere_quadrature(n_theta=16, n_phi=32, upper_only=False):
    """Gauss–Legendre in cos θ × uniform φ: exact for polynomials of degree < 2·n_theta."""
    lo = 0.0 if upper_only else -1.0
    x, w = np.polynomial.legendre.leggauss(n_theta)
    ct = 0.5 * (x + 1) * (1 - lo) + lo
    wt = 0.5 * (1 - lo) * w
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    CT, PH = np.meshgrid(ct, phi, indexing="ij")
    st = np.sqrt(1 - CT ** 2)
    d = np.stack([st * np.cos(PH), st * np.sin(PH), CT], -1).reshape(-1, 3)
    weights = (wt[:, None] * np.full(n_phi, 2 * np.pi / n_phi)[None, :]).ravel()
    return d, weights


def test_reference_values():
    n = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(sh.basis(n, 9), [0.2820948, 0.2611690, 0.3917535, 0.1305845, 0.1560784,
                                                0.4682350, 0.2928636, 0.2341175, -0.1170588], atol=1e-7)
    L = [[.5, .25, .125], [.125, .25, .5], [.25, .5, .125], [.5, .125, .25], [.1, .2, .3], [-.1, .05, 0],
         [.2, -.2, .1], [0, .1, -.1], [.05, .05, .05]]
    np.testing.assert_allclose(sh.lambert_shading(n, [0.8, 0.6, 0.4], L), [0.6961969, 0.4880561, 0.2368003],
                               atol=1e-7)
    np.testing.assert_allclose(sh.LAMBERT_KERNEL, [math.pi] + [2 * math.pi / 3] * 3 + [math.pi / 4] * 5)


def test_orthonormal_bands_0_to_4():
    d, w = sphere_quadrature()
    Y = sh.basis(d, 25)
    np.testing.assert_allclose((Y * w[:, None]).T @ Y, np.eye(25), atol=1e-12)


def test_directions_are_normalised():
    np.testing.assert_allclose(sh.basis([[0, 0, 5.0]], 25), sh.basis([[0, 0, 1.0]], 25))


@pytest.mark.parametrize("normal", [(0, 0, 1), (1, 0, 0), (0.3, -0.5, 0.8), (-0.2, -0.9, -0.1)])
def test_clamped_cosine_integral_of_each_basis_function(normal):
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    R = Rotation.align_vectors([n], [[0, 0, 1]])[0].as_matrix()   # z → n
    d, w = sphere_quadrature(24, 48, upper_only=True)              # hemisphere around +z
    d = d @ R.T
    cos = d @ n
    got = (sh.basis(d, 25) * (w * cos)[:, None]).sum(0)         # ∫ max(0, n·ω) Y_i(ω) dω
    np.testing.assert_allclose(got, sh.kernel(25) * sh.basis(n, 25), atol=1e-10)


def _random_rotation(seed):
    return Rotation.random(random_state=seed).as_matrix()


@pytest.mark.parametrize("bands", [1, 2, 3, 4])
def test_rotating_a_function_equals_evaluating_it_rotated(bands):
    n = sh.n_coefficients(bands)
    rng = np.random.default_rng(bands)
    c = rng.standard_normal(n)
    R = _random_rotation(bands)
    omega = rng.standard_normal((50, 3))
    omega /= np.linalg.norm(omega, axis=1, keepdims=True)
    rotated = sh.basis(omega, n) @ (sh.rotation_matrix(R, bands) @ c)
    direct = sh.basis(omega @ R, n) @ c          # f(Rᵀω)
    np.testing.assert_allclose(rotated, direct, atol=1e-11)


def test_rotation_composition_inverse_and_lobe():
    A, B = _random_rotation(1), _random_rotation(2)
    DA, DB = sh.rotation_matrix(A, 4), sh.rotation_matrix(B, 4)
    np.testing.assert_allclose(sh.rotation_matrix(A @ B, 4), DA @ DB, atol=1e-11)
    np.testing.assert_allclose(sh.rotation_matrix(A.T, 4), DA.T, atol=1e-11)
    np.testing.assert_allclose(DA @ DA.T, np.eye(25), atol=1e-11)
    # a lobe around +z rotated by A is the lobe around A·z
    lobe = sh.basis([0, 0, 1.0], 25)
    np.testing.assert_allclose(DA @ lobe, sh.basis(A @ [0, 0, 1.0], 25), atol=1e-11)


def test_light_presets():
    frontal = SphericalHarmonicsLight.frontal()
    assert frontal.bands == 1
    np.testing.assert_allclose(frontal.array[:, 0], [0.9027032, 0, 0.1954410, 0], atol=1e-7)
    np.testing.assert_allclose(sh.lambert_shading([0, 0, 1.0], [1, 1, 1], frontal.array), [1, 1, 1], atol=1e-12)
    np.testing.assert_allclose(sh.lambert_shading([1.0, 0, 0], [1, 1, 1], frontal.array), [0.8] * 3, atol=1e-12)
    amb = SphericalHarmonicsLight.ambient_white()
    np.testing.assert_allclose(amb.array, [[1.1283792] * 3], atol=1e-7)
    np.testing.assert_allclose(sh.lambert_shading([0.3, 0.1, -1.0], [0.2, 0.5, 0.9], amb.array), [0.2, 0.5, 0.9])
    two = frontal.with_number_of_bands(2)
    assert len(two.coefficients) == 9 and not two.array[4:].any()
    assert SphericalHarmonicsLight.zero(5).array.shape == (36, 3)
    assert frontal.with_number_of_bands(0).array.shape == (1, 3)
    with pytest.raises(Exception, match="not a square"):
        SphericalHarmonicsLight([[1, 1, 1], [0, 0, 0]])


def test_partial_bands_are_prefixes():
    d = np.random.default_rng(0).standard_normal((7, 3))
    full = sh.basis(d, 25)
    for n in (1, 2, 3, 5, 8, 10, 17, 24):
        np.testing.assert_array_equal(sh.basis(d, n), full[:, :n])
        rows = d.T / np.linalg.norm(d, axis=1)
        np.testing.assert_allclose(sh.basis_rows(rows, n), full[:, :n].T, atol=1e-12)
