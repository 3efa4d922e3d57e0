"""The Cycles PRT bake: calibrated against analytic values, agrees with the BVH ray caster."""
import bpy
import numpy as np
import pytest

from momo_prt.blender import cycles_bake, raycast
from momo_prt.core.prt import transfer as tr
from momo_prt.core.model.mesh import vertex_normals
from momo_prt.core.files.model_io import read_model


def _sphere(n_lat=20, n_lon=40, radius=100.0):
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    LA, LO = np.meshgrid(lat, lon, indexing="ij")
    pts = np.stack([np.cos(LA) * np.cos(LO), np.cos(LA) * np.sin(LO), np.sin(LA)], -1).reshape(-1, 3)
    pts = np.vstack([pts, [[0, 0, -1], [0, 0, 1]]])
    idx = lambda i, j: i * n_lon + (j % n_lon)  # noqa: E731
    tris = [t for i in range(n_lat - 2) for j in range(n_lon)
            for t in ((idx(i, j), idx(i, j + 1), idx(i + 1, j + 1)), (idx(i, j), idx(i + 1, j + 1), idx(i + 1, j)))]
    s, n = len(pts) - 2, len(pts) - 1
    tris += [t for j in range(n_lon) for t in ((s, idx(0, j + 1), idx(0, j)), (n, idx(n_lat - 2, j), idx(n_lat - 2, j + 1)))]
    return pts * radius, np.array(tris)


def _datablock_counts():
    return tuple(len(c) for c in (bpy.data.objects, bpy.data.meshes, bpy.data.materials, bpy.data.worlds,
                                  bpy.data.scenes, bpy.data.images))


def test_environment_channels_hold_basis_functions():
    img = cycles_bake.basis_environment([4, 7, 8], 64, 32)
    j, i = 20, 10
    u, v = (i + 0.5) / 64, (j + 0.5) / 32
    phi, lat = (0.5 - u) * 2 * np.pi, (v - 0.5) * np.pi
    d = [np.cos(lat) * np.cos(phi), np.cos(lat) * np.sin(phi), np.sin(lat)]
    from momo_prt.core.render import sh
    np.testing.assert_allclose(img[j, i, :3], sh.basis(d, 9)[[4, 7, 8]], atol=1e-6)


def test_unoccluded_sphere_matches_analytic_transfer_bands_0_to_2():
    pts, tris = _sphere()
    n = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    before = _datablock_counts()
    engine = bpy.context.scene.render.engine
    t = cycles_bake.bake_transfer(pts, tris, samples=128, bands=3)
    expected = tr.unoccluded_transfer(n, 3)
    rms = np.sqrt(((t - expected) ** 2).mean(0))
    assert rms.max() < 0.015, rms
    # each band calibrated: the fitted scale of baked vs analytic is 1 (π, 2π/3, π/4 factors)
    for band in (slice(0, 1), slice(1, 4), slice(4, 9)):
        a, b = expected[:, band].ravel(), t[:, band].ravel()
        assert (a @ b) / (a @ a) == pytest.approx(1.0, abs=0.02)
    assert _datablock_counts() == before and bpy.context.scene.render.engine == engine


def test_cycles_and_bvh_agree_on_the_synthetic_face(synthetic_low):
    m = read_model(synthetic_low["deluminated"])
    pts, tris = m.points, m.triangles
    n = vertex_normals(pts, tris)
    cyc = cycles_bake.bake_transfer(pts, tris, samples=128, bands=3)
    bvh = raycast.bake_transfer(pts, tris, n, samples=400, bands=3)
    free = tr.unoccluded_transfer(n, 3)
    occluded = (free[:, 0] - bvh[:, 0]) > 0.1 * free[:, 0]
    assert occluded.sum() > 20
    # same shadowing where it matters (within Monte-Carlo noise and normal conventions)
    np.testing.assert_allclose(cyc[occluded, 0], bvh[occluded, 0], atol=0.12)
    assert np.corrcoef(free[occluded, 0] - cyc[occluded, 0], free[occluded, 0] - bvh[occluded, 0])[0, 1] > 0.9
    assert np.sqrt(((cyc - bvh) ** 2).mean()) < 0.05


def test_cancel_stops_and_cleans_up():
    pts, tris = _sphere(8, 16)
    before = _datablock_counts()
    with pytest.raises(raycast.Cancelled):
        cycles_bake.bake_transfer(pts, tris, samples=4, bands=3, cancel=lambda: True)
    assert _datablock_counts() == before


def test_bad_arguments():
    pts, tris = _sphere(6, 12)
    with pytest.raises(Exception, match="bands"):
        cycles_bake.bake_transfer(pts, tris, samples=4, bands=0)
    with pytest.raises(Exception, match="ray samples"):
        cycles_bake.bake_transfer(pts, tris, samples=0)


def test_bounces_add_interreflected_light_in_a_cup():
    # an open cylinder with a floor: with one bounce the floor also receives light off the walls
    a = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    pts = [[0.0, 0.0, 0.0]] + [[100 * np.cos(t), 100 * np.sin(t), z] for z in np.linspace(0, 100, 10) for t in a]
    pts = np.array(pts)
    ring = lambda r, j: 1 + r * 48 + (j % 48)  # noqa: E731
    tris = [(0, ring(0, j + 1), ring(0, j)) for j in range(48)]
    tris += [t for r in range(9) for j in range(48)
             for t in ((ring(r, j), ring(r, j + 1), ring(r + 1, j + 1)), (ring(r, j), ring(r + 1, j + 1), ring(r + 1, j)))]
    tris = np.array(tris)[:, ::-1]          # normals pointing into the cup
    direct = cycles_bake.bake_transfer(pts, tris, samples=256, bands=1)
    bounced = cycles_bake.bake_transfer(pts, tris, samples=256, bands=1, bounces=2, albedo=0.8)
    floor = 0
    assert bounced[floor, 0] > direct[floor, 0] * 1.05
    assert direct[floor, 0] == pytest.approx(0.5 * np.pi * 0.2820948, abs=0.06)   # sin²45° of the aperture


def test_degenerate_triangles_bake_to_finite_values():
    pts, tris = _sphere(8, 16)
    pts = np.vstack([pts, pts[:1]])                       # a duplicate vertex …
    tris = np.vstack([tris, [[0, 0, len(pts) - 1]]])       # … in a zero-area triangle
    n = vertex_normals(pts, tris)
    t = raycast.bake_transfer(pts, tris, n, samples=64, bands=3)
    assert np.isfinite(t).all()
    c = cycles_bake.bake_transfer(pts, tris, samples=8, bands=3)
    assert np.isfinite(c).all()
