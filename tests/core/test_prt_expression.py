"""The transfer model over shape *and* expression: t = T₀ + Σ αₖTₖ + Σ βⱼEⱼ, the schema's E
block (version-1 files still read), held-out prediction, and the PRT renderer with expressions."""
from __future__ import annotations

import h5py
import numpy as np
import pytest

from momo_prt.core.prt import transfer as tr
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer, PRTRenderer
from momo_prt.core.synthetic import synthesize
from momo_prt.core.files.transfer_model_io import read_transfer_model, write_transfer_model
from momo_prt.core.model.transfer_model import TransferModelError
from momo_prt.core.prt.transfer_model import build, sample_alphas, sample_betas


@pytest.fixture(scope="module")
def face(fake_ao):
    return synthesize("low", 0, fake_ao).deluminated


def local_bake(points, triangles, normals):
    return tr.unoccluded_transfer(normals, 3)


def test_an_exactly_linear_transfer_over_shape_and_expression_is_recovered(face):
    """A synthetic 'bake' that is linear in (α, β): the fit must give back T and E exactly."""
    rng = np.random.default_rng(0)
    N = face.n_vertices
    T0, T, E = rng.standard_normal((N, 9)), rng.standard_normal((3, N, 9)), rng.standard_normal((2, N, 9))
    shape_basis = np.asarray(face.shape.basis[:, :3], np.float64) * face.shape.std[:3]
    expr_basis = np.asarray(face.expression.basis[:, :2], np.float64) * face.expression.std[:2]

    def linear_bake(points, triangles, normals):      # recover (α, β) from the points, then map linearly
        d = (points - face.shape_points()).ravel()
        coef, *_ = np.linalg.lstsq(np.hstack([shape_basis, expr_basis]), d, rcond=None)
        return T0 + np.einsum("k,knc->nc", coef[:3], T) + np.einsum("j,jnc->nc", coef[3:], E)
    tm = build(face, 3, 10, linear_bake, backend="analytic", seed=4, n_expression=2)
    assert tm.n_components == 3 and tm.n_expression_components == 2
    np.testing.assert_allclose(tm.T, T, atol=1e-3)
    np.testing.assert_allclose(tm.E, E, atol=1e-3)
    assert tm.held_out["transferRelRMS"] < 1e-4


def test_schema_round_trip_and_version_1_files(face, tmp_path):
    tm = build(face, 2, 8, local_bake, backend="analytic", seed=1, n_expression=3)
    path = tmp_path / "tm.h5"
    write_transfer_model(tm, path)
    back = read_transfer_model(path)
    np.testing.assert_array_equal(back.E, tm.E)
    with h5py.File(path, "r") as f:
        assert f["transfer/version"][()] == 2 and f["metadata"].attrs["expressionComponents"] == 3
    back.check_model(face)
    back.check_model(face.neutral())                  # the neutral face: the transfer at β = 0
    back.check_model(face.truncate(10, 10, 2))        # fewer expression coefficients: fine
    assert back.expression_fingerprint and read_transfer_model(path).expression_fingerprint == tm.expression_fingerprint
    from dataclasses import replace
    other = replace(face, expression=replace(face.expression, basis=np.asarray(face.expression.basis)[:, ::-1]))
    with pytest.raises(TransferModelError, match="expression fingerprint"):
        back.check_model(other)
    old = build(face, 2, 8, local_bake, backend="analytic", seed=1)
    v1 = tmp_path / "v1.h5"
    write_transfer_model(old, v1)
    with h5py.File(v1, "a") as f:               # what version 1 wrote: no E, no expressionComponents
        del f["transfer/E"]
        del f["metadata"].attrs["expressionComponents"]
        f["transfer/version"][()] = 1
    read = read_transfer_model(v1)
    assert read.n_expression_components == 0 and read.E.shape == (0,) + read.T0.shape
    np.testing.assert_array_equal(read.predict([0.5, -1.0], [1.0, 2.0]), old.predict([0.5, -1.0]))


def test_held_out_faces_with_expressions_are_predicted_as_well_as_reported(face, require):
    """Occlusion baked with Embree (K = 3 shape, J = 3 expression components, 24 faces): fresh
    faces (α, β) are predicted within the held-out error the build reports (1.5× slack for
    the sample of 4)."""
    try:
        from momo_prt.core.prt.rays import embree_transfer
        import embreex  # noqa: F401
    except ImportError:
        embree_transfer = None
    require(embree_transfer is not None, "embreex is not installed")
    bake = lambda p, t, n: embree_transfer(p, t, n, 256, 3)     # noqa: E731
    tm = build(face, 3, 24, bake, backend="embree", seed=0, n_expression=3, n_held_out=4)
    alphas, betas = sample_alphas(3, 4, 99) * 1.0, sample_betas(3, 4, 99)
    num = den = 0.0
    for a, b in zip(alphas, betas):
        pts = face.shape_points(a, b)
        from momo_prt.core.model.mesh import vertex_normals
        t = bake(pts, face.triangles, vertex_normals(pts, face.triangles))
        num += float(((tm.predict(a, b) - t) ** 2).sum())
        den += float((t ** 2).sum())
    fresh = np.sqrt(num / den)
    assert fresh <= 1.5 * tm.held_out["transferRelRMS"] + 1e-3, (fresh, tm.held_out)
    # and the expression slopes matter: ignoring β predicts worse
    num0 = sum(float(((tm.predict(a) - bake(face.shape_points(a, b), face.triangles,
                                               vertex_normals(face.shape_points(a, b), face.triangles))) ** 2).sum())
               for a, b in zip(alphas, betas))
    assert np.sqrt(num0 / den) > 1.2 * fresh


def test_prt_rendering_with_expressions_equals_local_shading_without_occlusion(face):
    tm = build(face, 4, 12, local_bake, backend="analytic", seed=1, n_expression=4)
    L = np.zeros((9, 3))
    L[0], L[1], L[3] = [1.0, 0.9, 0.8], [0.3, 0.25, 0.2], [-0.3, -0.2, -0.1]
    p = RenderParameter.default_square().with_image_size(ImageSize(96, 96)).with_pose(
        Pose(1.0, (0, 0, -1000), yaw=0.3)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance((0.5, -0.5, 0.3, 0.0), (), (1.5, 0.0, 1.0, 0.0)))
    a = PRTRenderer(face, tm).render(p)
    b = MoMoRenderer(face).render(p)
    m = (a[..., 3] == 1) & (b[..., 3] == 1)
    assert m.sum() > 1000
    d = np.abs(a[m, :3] - b[m, :3])
    print(f"\nPRT vs local, unoccluded, with expressions: median {np.median(d):.4f}, 99th {np.percentile(d, 99):.4f}")
    # the linear model of the (non-linear) unoccluded transfer: equal up to its linearisation
    assert np.median(d) < 0.005 and np.percentile(d, 99) < 0.1      # measured 0.0003, 0.064
    # and at the coefficients it was linearised at (the mean) exactly the local shading
    p0 = p.with_momo(MoMoInstance((), (), ()))
    a0, b0 = PRTRenderer(face, tm).render(p0), MoMoRenderer(face).render(p0)
    m0 = (a0[..., 3] == 1) & (b0[..., 3] == 1)
    assert np.median(np.abs(a0[m0, :3] - b0[m0, :3])) < np.median(d)
