"""Linear transfer model and PRT renderer."""
import numpy as np
import pytest

from momo_prt.core.render import sh
from momo_prt.core.prt import transfer as tr
from momo_prt.core.render import projection as pj
from momo_prt.core.model.mesh import vertex_normals
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer, PRTRenderer
from momo_prt.core.synthetic import synthesize
from momo_prt.core.files.transfer_model_io import read_transfer_model, write_transfer_model
from momo_prt.core.model.transfer_model import LinearTransferModel, TransferModelError, model_fingerprint
from momo_prt.core.prt.transfer_model import build, fit_linear


@pytest.fixture(scope="module")
def face(fake_ao):
    return synthesize("low", 0, fake_ao).deluminated


def local_bake(points, triangles, normals):
    """An occlusion-free 'bake': the analytic transfer of the instance's own normals."""
    return tr.unoccluded_transfer(normals, 3)


@pytest.fixture(scope="module")
def unoccluded_tm(face):
    return build(face, 4, 12, local_bake, bands=3, samples=900, backend="analytic", seed=1)


def test_fit_linear_recovers_an_exactly_linear_model():
    rng = np.random.default_rng(0)
    T0, T = rng.standard_normal((30, 9)), rng.standard_normal((5, 30, 9))
    A = rng.standard_normal((12, 5))
    Y = T0 + np.einsum("mk,knc->mnc", A, T)
    f0, f = fit_linear(A, Y)
    np.testing.assert_allclose(f0, T0, atol=1e-10)
    np.testing.assert_allclose(f, T, atol=1e-10)
    _, fr = fit_linear(A, Y, ridge=100.0)
    assert np.abs(fr).sum() < np.abs(f).sum()          # ridge shrinks the slopes


def test_build_reports_small_held_out_error_and_resumes_from_cache(face, tmp_path):
    calls = []

    def counting(points, triangles, normals):
        calls.append(1)
        return local_bake(points, triangles, normals)
    tm = build(face, 4, 12, counting, cache_dir=tmp_path, backend="analytic", seed=2, n_held_out=3)
    assert len(calls) == 15 and tm.held_out["samples"] == 3
    assert tm.held_out["transferRelRMS"] < 0.05 and tm.held_out["shadingRelRMS"] < 0.05
    build(face, 4, 12, counting, cache_dir=tmp_path, backend="analytic", seed=2, n_held_out=3)
    assert len(calls) == 15                              # everything came from the cache


def test_cancel_keeps_finished_bakes_and_writes_nothing_else(face, tmp_path):
    state = {"n": 0}

    def cancel():
        state["n"] += 1
        return state["n"] > 3
    with pytest.raises(TransferModelError, match="cancelled"):
        build(face, 4, 12, local_bake, cache_dir=tmp_path / "cache", backend="analytic", cancel=cancel)
    files = sorted(p.name for p in (tmp_path / "cache").iterdir())
    assert len(files) == 3 and all(f.endswith(".npy") for f in files)


def test_bad_build_arguments(face):
    with pytest.raises(TransferModelError, match="at least K\\+J\\+1"):
        build(face, 10, 5, local_bake)
    with pytest.raises(Exception, match="bands"):
        build(face, 2, 5, local_bake, bands=7)


def test_hdf5_round_trip_and_fingerprint_checks(face, unoccluded_tm, tmp_path, fake_ao):
    path = tmp_path / "tm.h5"
    write_transfer_model(unoccluded_tm, path)
    back = read_transfer_model(path)
    np.testing.assert_array_equal(back.T0, unoccluded_tm.T0)
    np.testing.assert_array_equal(back.T, unoccluded_tm.T)
    assert (back.bands, back.n_components, back.backend, back.fingerprint) == (3, 4, "analytic",
                                                                               unoccluded_tm.fingerprint)
    assert back.held_out == pytest.approx(unoccluded_tm.held_out)
    back.check_model(face)
    back.check_model(face.truncate(20, 10))               # more components kept: same first K
    other = synthesize("low", 5, fake_ao).deluminated      # another seed: other generic modes
    with pytest.raises(TransferModelError, match="fingerprint"):
        back.check_model(other)
    with pytest.raises(TransferModelError, match="vertices"):
        back.check_model(synthesize("medium", 0, fake_ao).deluminated)
    assert model_fingerprint(face, 4) != model_fingerprint(face, 3)


def test_unoccluded_prt_equals_local_shading_per_vertex(face):
    n_model = vertex_normals(face.points, face.triangles)
    exact = LinearTransferModel(tr.unoccluded_transfer(n_model, 3), np.zeros((1, face.n_vertices, 9)), 3,
                                model_fingerprint(face, 1))
    p = RenderParameter.default_square().with_pose(Pose(1.0, (0, 0, -1000), 0.1, 0.4, -0.2)).with_environment_map(
        SphericalHarmonicsLight(np.random.default_rng(4).normal(0, 0.4, (9, 3)) + np.r_[[[1.0] * 3], np.zeros((8, 3))]))
    prt = PRTRenderer(face, exact)
    rad = prt.vertex_radiance(p)
    n_world = n_model @ pj.pose_rotation(p.pose).T
    local = sh.lambert_shading(n_world, face.colors(), p.environment_map.array)
    np.testing.assert_allclose(rad, local, atol=1e-12)


def test_unoccluded_prt_image_close_to_local_image(face, unoccluded_tm):
    p = RenderParameter.default_square().with_image_size(ImageSize(96, 96)).with_pose(
        Pose(1.0, (0, 0, -1000), yaw=0.3))
    a = PRTRenderer(face, unoccluded_tm).render(p)
    b = MoMoRenderer(face).render(p)
    np.testing.assert_array_equal(a[..., 3], b[..., 3])
    m = a[..., 3] == 1
    assert np.abs(a[m, :3] - b[m, :3]).mean() < 0.01     # Gouraud vs per-pixel normals only


def test_rotating_head_and_light_together_leaves_prt_shading_unchanged(face):
    rng = np.random.default_rng(5)
    tm = LinearTransferModel(rng.normal(0, 0.3, (face.n_vertices, 9)), rng.normal(0, 0.05, (3, face.n_vertices, 9)),
                             3, model_fingerprint(face, 3))
    L = rng.normal(0, 1, (9, 3))
    p1 = RenderParameter.default_square().with_pose(Pose(1.0, (0, 0, -1000), 0.1, 0.2, 0.3)).with_environment_map(
        SphericalHarmonicsLight(L)).with_momo(MoMoInstance((0.5, -1.0, 0.2)))
    R2 = pj.euler_xyz(0.4, -0.7, 0.25)
    R = R2 @ pj.pose_rotation(p1.pose)
    pitch, yaw, roll = pj.decompose_xyz(R)
    p2 = p1.with_pose(Pose(1.0, (0, 0, -1000), roll, yaw, pitch)).with_environment_map(
        SphericalHarmonicsLight(sh.rotation_matrix(R2, 2) @ L))
    r = PRTRenderer(face, tm)
    np.testing.assert_allclose(r.vertex_radiance(p1), r.vertex_radiance(p2), atol=1e-10)


def test_prt_reshade_uses_cached_visibility(face, unoccluded_tm):
    r = PRTRenderer(face, unoccluded_tm)
    p = RenderParameter.default_square().with_image_size(ImageSize(64, 64))
    r.render(p)
    vis = r.visibility(p)
    p2 = p.with_environment_map(SphericalHarmonicsLight.ambient_white().with_number_of_bands(2))
    np.testing.assert_array_equal(r.render(p2), PRTRenderer(face, unoccluded_tm).render(p2))
    assert r.visibility(p2) is vis


def test_delumination_inverts_a_known_occlusion(face):
    """Colours darkened by a shape-independent AO are recovered exactly in expectation."""
    from dataclasses import replace
    from momo_prt.core.prt.delumination import deluminate, principal_angles
    from momo_prt.core.synthetic import occluded_color_model
    rng = np.random.default_rng(8)
    ao = rng.uniform(0.5, 1.0, face.n_vertices)
    t0 = ao * np.pi * sh.Y00                              # constant transfer whose AO is `ao`
    T0 = np.zeros((face.n_vertices, 1))
    T0[:, 0] = t0
    tm = LinearTransferModel(T0, np.zeros((1, face.n_vertices, 1)), 1, model_fingerprint(face, 1))
    dark = replace(face, color=occluded_color_model(face.color, ao))
    got = deluminate(dark, tm, n_samples=2000, seed=1, method="sampled")
    np.testing.assert_allclose(got.color.mean, face.color.mean, rtol=0.02, atol=2e-3)
    angles = principal_angles(np.asarray(got.color.basis)[:, :3], np.asarray(face.color.basis)[:, :3])
    assert np.degrees(angles).max() < 5
    exact = deluminate(dark, tm)                          # the default: the expected shape's occlusion
    np.testing.assert_allclose(exact.color.mean, face.color.mean, rtol=1e-6)
    angles = principal_angles(np.asarray(exact.color.basis)[:, :10], np.asarray(face.color.basis)[:, :10])
    assert np.degrees(angles).max() < 0.1
    np.testing.assert_allclose(exact.color.variance[:10], face.color.variance[:10], rtol=0.02)
    np.testing.assert_allclose(principal_angles(np.eye(5)[:, :2], np.eye(5)[:, :2]), 0.0, atol=1e-7)
    with pytest.raises(Exception, match="more colour samples"):
        deluminate(dark, tm, n_samples=5, method="sampled")
    with pytest.raises(Exception, match="method"):
        deluminate(dark, tm, method="guess")


def test_expected_delumination_is_the_exact_affine_model_of_a_shape_dependent_occlusion(face):
    """With occlusion that varies with shape, "expected" divides by the mean shape's AO:
    mean μ/AO₀ and covariance D·Σ·D (D = diag(1/AO₀)), up to the float32 basis."""
    from momo_prt.core.prt.delumination import deluminate
    rng = np.random.default_rng(3)
    small = face.truncate(4, 6)
    T0 = np.zeros((small.n_vertices, 1))
    ao0 = rng.uniform(0.6, 1.0, small.n_vertices)
    T0[:, 0] = ao0 * np.pi * sh.Y00
    T = rng.normal(0, 0.05, (4, small.n_vertices, 1))      # AO changes with the shape
    tm = LinearTransferModel(T0, T, 1, model_fingerprint(small, 4))
    got = deluminate(small, tm)
    d = np.repeat(1 / ao0, 3)
    np.testing.assert_allclose(got.color.mean, small.color.mean * d, rtol=1e-9)
    B = np.asarray(small.color.basis, np.float64) * small.color.std
    cov_expected = (B * d[:, None]) @ (B * d[:, None]).T
    G = np.asarray(got.color.basis, np.float64) * got.color.std
    np.testing.assert_allclose(G @ G.T, cov_expected, atol=1e-5 * np.abs(cov_expected).max())
    assert got.color.rank == small.color.rank and got.shape is small.shape


def test_a_damaged_bake_cache_entry_is_named_and_baked_again(face, tmp_path):
    """NaN, an out-of-range value, another shape and a truncated file in the cache: each named in a
    note and baked again, so the model stays equal to an uncached build; a bake of NaN is refused."""
    ref = build(face, 4, 12, local_bake, cache_dir=tmp_path, backend="analytic", seed=2, n_held_out=3)
    files = sorted(tmp_path.glob("*.npy"))
    np.save(files[0], np.full((face.n_vertices, 9), np.nan, np.float32))
    np.save(files[1], np.full((face.n_vertices, 9), 1e30, np.float32))
    np.save(files[2], np.zeros((7, 9), np.float32))
    files[3].write_bytes(files[3].read_bytes()[:50])
    orphan = tmp_path / f".{files[4].name}.999999999.ab12.tmp"                  # a killed build's half bake
    orphan.write_bytes(b"half")
    with pytest.warns(UserWarning) as notes:
        again = build(face, 4, 12, local_bake, cache_dir=tmp_path, backend="analytic", seed=2, n_held_out=3)
    said = [str(n.message) for n in notes]
    assert len(said) == 4 and all("bake cache entry" in s and "baked again" in s for s in said)
    assert any("NaN or Inf" in s for s in said) and any("at most 4π" in s for s in said)
    assert any("shape (7, 9)" in s for s in said) and any("cannot be read" in s for s in said)
    np.testing.assert_array_equal(again.T, ref.T)
    assert not orphan.exists()
    with pytest.raises(TransferModelError, match="sampled face 0: the bake gave NaN or Inf"):
        build(face, 4, 12, lambda p, t, n: np.full((len(p), 9), np.nan), backend="nan", seed=5)


def test_a_model_or_transfer_model_of_nan_is_never_written(face, unoccluded_tm, tmp_path):
    import dataclasses
    from momo_prt.core.errors import ModelFileError
    from momo_prt.core.files.model_io import write_model
    bad = dataclasses.replace(unoccluded_tm, T=unoccluded_tm.T.copy())
    bad.T[0, 0, 0] = np.nan
    with pytest.raises(TransferModelError, match=r"tm.h5: transfer/T: NaN or Inf .* \(not written\)"):
        write_transfer_model(bad, tmp_path / "tm.h5")
    basis = face.color.basis.copy()
    basis[0, 0] = np.inf
    with pytest.raises(ModelFileError, match="m.h5: color/model/pcaBasis: NaN or Inf"):
        write_model(dataclasses.replace(face, color=dataclasses.replace(face.color, basis=basis)), tmp_path / "m.h5")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_build_in_forked_processes_equals_the_build_in_this_one(face, tmp_path):
    """``jobs=2``: the same faces baked in two forked children (each handed the baker by its pool's
    initializer), the same cache files, the same model bit for bit."""
    here = build(face, 4, 12, local_bake, backend="analytic", seed=3, cache_dir=tmp_path / "a")
    forked = build(face, 4, 12, local_bake, backend="analytic", seed=3, cache_dir=tmp_path / "b", jobs=2)
    for name in ("T0", "T", "E"):
        np.testing.assert_array_equal(getattr(forked, name), getattr(here, name))
    assert forked.held_out == here.held_out
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == sorted(p.name for p in (tmp_path / "b").iterdir())
