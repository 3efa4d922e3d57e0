"""PRT transfer maths: analytic unoccluded transfer, Monte-Carlo estimate, shading identity."""
import numpy as np
import pytest

from momo_prt.core.render import sh
from momo_prt.core.prt import transfer as tr
from momo_prt.core.errors import MomoError


def _normals(n, seed=0):
    v = np.random.default_rng(seed).standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("bands", [1, 2, 3, 4, 5])
def test_unoccluded_monte_carlo_converges_to_analytic(bands):
    n = _normals(20)
    dirs = tr.sphere_directions(20000)
    mc = tr.transfer_from_visibility(n, dirs, np.ones((20, 20000), bool), bands)
    np.testing.assert_allclose(mc, tr.unoccluded_transfer(n, bands), atol=2e-3)


def test_unoccluded_prt_shading_equals_local_lambert():
    n = _normals(50, 1)
    albedo = np.random.default_rng(2).uniform(0, 1, (50, 3))
    L = np.random.default_rng(3).normal(0, 1, (9, 3))
    prt = tr.shade_vertices(tr.unoccluded_transfer(n, 3), albedo, L)
    np.testing.assert_allclose(prt, sh.lambert_shading(n, albedo, L), atol=1e-12)


def test_ambient_occlusion_of_half_visible_hemisphere():
    n = np.array([[0.0, 0.0, 1.0]])
    dirs = tr.sphere_directions(40000)
    vis = (dirs[:, 0] > 0)[None, :]               # a wall blocks the x < 0 half
    t = tr.transfer_from_visibility(n, dirs, vis, 3)
    assert tr.ambient_occlusion(t)[0] == pytest.approx(0.5, abs=2e-3)
    assert tr.ambient_occlusion(tr.unoccluded_transfer(n, 3))[0] == pytest.approx(1.0)
    # the visible half is x > 0: the l=1, m=+1 coefficient (∝ x) is positive, ∝ y vanishes
    assert t[0, 3] > 0.1 and abs(t[0, 1]) < 1e-3


@pytest.mark.parametrize("bad", [0, 6, 2.5, -1])
def test_bands_out_of_range(bad):
    with pytest.raises(MomoError, match="bands"):
        tr.unoccluded_transfer(_normals(2), bad)


@pytest.mark.parametrize("bad", [0, -5, 3.5])
def test_samples_must_be_positive(bad):
    with pytest.raises(MomoError, match="ray samples"):
        tr.sphere_directions(bad)
