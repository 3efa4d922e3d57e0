"""BVH ambient occlusion against analytic values, and the real synthetic face occlusion."""
import numpy as np
import pytest

from momo_prt.blender.raycast import ambient_occlusion, sphere_directions
from momo_prt.core.model.mesh import vertex_normals
from momo_prt.core.files.model_io import read_model


def _uv_sphere(n_lat=24, n_lon=48):
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    LA, LO = np.meshgrid(lat, lon, indexing="ij")
    pts = np.stack([np.cos(LA) * np.cos(LO), np.cos(LA) * np.sin(LO), np.sin(LA)], -1).reshape(-1, 3)
    pts = np.vstack([pts, [[0, 0, -1], [0, 0, 1]]])
    tris = []
    idx = lambda i, j: i * n_lon + (j % n_lon)  # noqa: E731
    for i in range(n_lat - 2):
        for j in range(n_lon):
            tris += [(idx(i, j), idx(i, j + 1), idx(i + 1, j + 1)), (idx(i, j), idx(i + 1, j + 1), idx(i + 1, j))]
    s, n = len(pts) - 2, len(pts) - 1
    for j in range(n_lon):
        tris += [(s, idx(0, j + 1), idx(0, j)), (n, idx(n_lat - 2, j), idx(n_lat - 2, j + 1))]
    return pts, np.array(tris)


def _cup(radius, depth, segments=96, rings=24):
    """An open cylinder of ``radius`` and ``depth`` with a floor; normals point inside."""
    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    pts = [[0.0, 0.0, 0.0]]
    for z in np.linspace(0, depth, rings):
        pts += [[radius * np.cos(t), radius * np.sin(t), z] for t in a]
    pts = np.array(pts)
    ring = lambda r, j: 1 + r * segments + (j % segments)  # noqa: E731
    tris = [(0, ring(0, j + 1), ring(0, j)) for j in range(segments)]
    for r in range(rings - 1):
        for j in range(segments):
            tris += [(ring(r, j), ring(r, j + 1), ring(r + 1, j + 1)), (ring(r, j), ring(r + 1, j + 1), ring(r + 1, j))]
    return pts, np.array(tris)


def test_directions_are_uniform():
    d = sphere_directions(900)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    np.testing.assert_allclose(d.mean(0), 0.0, atol=2e-3)
    np.testing.assert_allclose(d.T @ d / 900, np.eye(3) / 3, atol=2e-3)


def test_convex_sphere_is_unoccluded():
    pts, tris = _uv_sphere()
    n = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    ao = ambient_occlusion(pts, tris, n, n_directions=400)
    np.testing.assert_allclose(ao, 1.0, atol=0.02)


@pytest.mark.parametrize("depth", [0.5, 1.0, 2.0])
def test_floor_of_a_cup_matches_the_analytic_aperture(depth):
    # cosine-weighted visibility through a circular aperture of half-angle β: sin²β = a²/(a²+h²)
    pts, tris = _cup(1.0, depth)
    normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1))     # only the floor centre (vertex 0) is used
    ao = ambient_occlusion(pts, tris, normals, n_directions=4000, vertices=[0])
    assert ao.shape == (1,)
    assert ao[0] == pytest.approx(1.0 / (1.0 + depth ** 2), abs=0.02)


def test_synthetic_face_is_darker_in_its_concavities(synthetic_low):
    face, delum = read_model(synthetic_low["face"]), read_model(synthetic_low["deluminated"])
    ao = face.color.mean.reshape(-1, 3)[:, 1] / delum.color.mean.reshape(-1, 3)[:, 1]
    L = face.landmarks
    assert ao[L["center.front.trichion"].vertex] > 0.97
    for name in ("left.eye.corner_inner", "right.eye.bottom", "center.nose.attachement_to_philtrum"):
        assert ao[L[name].vertex] < 0.9, name
    assert 0.5 < ao.min() < 0.85 and ao.max() <= 1.0
    np.testing.assert_allclose(face.color.mean.reshape(-1, 3) / ao[:, None], delum.color.mean.reshape(-1, 3),
                               rtol=1e-5)
    assert np.isfinite(vertex_normals(face.points, face.triangles)).all()


def test_bvh_transfer_of_a_convex_sphere_equals_local_shading_transfer():
    from momo_prt.blender.raycast import bake_transfer
    from momo_prt.core.prt import transfer as tr
    pts, tris = _uv_sphere(16, 32)
    n = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    t = bake_transfer(pts, tris, n, samples=900, bands=3)
    np.testing.assert_allclose(t, tr.unoccluded_transfer(n, 3), atol=0.03)


def test_bvh_transfer_at_the_floor_of_a_cup_matches_the_analytic_cone():
    import math
    from momo_prt.blender.raycast import visibility
    from momo_prt.core.render import sh
    from momo_prt.core.prt import transfer as tr
    pts, tris = _cup(1.0, 1.0)
    normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    dirs = tr.sphere_directions(6000)
    vis = visibility(pts, tris, normals, dirs, vertices=[0])
    t = tr.transfer_from_visibility(normals[:1], dirs, vis, 3)[0]
    beta = math.atan(1.0)                                   # aperture half-angle: tan β = a/h
    np.testing.assert_allclose(t[0], sh.Y00 * math.pi * math.sin(beta) ** 2, atol=0.01)
    np.testing.assert_allclose(t[2], sh.N1 * 2 * math.pi * (1 - math.cos(beta) ** 3) / 3, atol=0.01)
    np.testing.assert_allclose(t[[1, 3, 4, 5, 7, 8]], 0.0, atol=0.01)   # rotational symmetry


def test_parallel_loop_bake_equals_serial_and_batched():
    from momo_prt.blender.raycast import bake_transfer
    pts, tris = _cup(1.0, 1.0, segments=24, rings=6)
    n = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    serial = bake_transfer(pts, tris, n, 100, 3, method="loop")
    # same visibility; the transfer sum may differ in the last bit between two BLAS calls
    np.testing.assert_allclose(bake_transfer(pts, tris, n, 100, 3, jobs=2, method="loop"), serial, rtol=0,
                               atol=1e-12)
    # (the other methods are compared on the face below: this cup's wall rays start in the
    # wall planes, a degenerate case where the triangle tests of the kernels differ)


def _embree_or_fail(require):
    from momo_prt.core.prt import embree as embree_raycast
    require(embree_raycast.available(), "the embreex wheel is not installed")


@pytest.mark.parametrize("method", ["batch", "embree"])
def test_batched_ray_casts_equal_per_ray_bvh_casts_on_the_face(synthetic_low, monkeypatch, method, require):
    """Embree and the Geometry Nodes batch give the same answer as mathutils'
    BVHTree.ray_cast for every ray of the face, over several batches, and leave the
    scene as it was."""
    import bpy
    from momo_prt.blender import raycast
    if method == "embree":
        _embree_or_fail(require)
    face = read_model(synthetic_low["deluminated"])
    n = vertex_normals(face.points, face.triangles)
    dirs = sphere_directions(200)
    before = {k: len(getattr(bpy.data, k)) for k in ("objects", "meshes", "node_groups", "collections", "scenes")}
    scene_objects = set(bpy.context.scene.objects.keys())
    monkeypatch.setattr(raycast, "BATCH_RAYS", 20_000)        # ≈ 8 batches
    seen = []
    batched = raycast.visibility(face.points, face.triangles, n, dirs, progress=lambda d, t: seen.append(d),
                                 method=method)
    loop = raycast.visibility(face.points, face.triangles, n, dirs, method="loop")
    assert 0.02 < 1 - batched[(n @ dirs.T) > 0].mean() < 0.3        # some rays really are blocked
    np.testing.assert_array_equal(batched, loop)
    assert len(seen) >= 6 and seen == sorted(seen) and seen[-1] == face.n_vertices
    after = {k: len(getattr(bpy.data, k)) for k in before}
    assert after == before and set(bpy.context.scene.objects.keys()) == scene_objects
    sub = [5, 17, 400, 1000]
    np.testing.assert_array_equal(raycast.visibility(face.points, face.triangles, n, dirs, vertices=sub,
                                                     method=method), loop[sub])


def test_auto_method_prefers_embree_and_embree_threads_agree(require):
    from momo_prt.blender import raycast
    from momo_prt.core.prt import embree as embree_raycast
    _embree_or_fail(require)
    assert raycast.resolve_method("auto") == "embree"
    pts, tris = _cup(1.0, 1.0, segments=32, rings=8)
    rng = np.random.default_rng(0)
    o = rng.uniform(-1.5, 1.5, (20_000, 3))
    d = rng.standard_normal((20_000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    one = embree_raycast.EmbreeRayCaster(pts, tris, threads=1).hits(o, d)
    with embree_raycast.EmbreeRayCaster(pts, tris, threads=3) as caster:
        np.testing.assert_array_equal(caster.hits(o, d), one)
    assert 0.2 < one.mean() < 0.9
    # a ray up the axis of the cup from its floor escapes; one into the wall hits; one from
    # above pointing down hits the floor
    h = embree_raycast.EmbreeRayCaster(pts, tris).hits([[0, 0, 0.01], [0, 0, 0.5], [0, 0, 2]],
                                                       [[0, 0, 1], [1, 0, 0], [0, 0, -1]])
    np.testing.assert_array_equal(h, [False, True, True])


def test_embree_without_the_wheel_is_a_clear_error(monkeypatch):
    from momo_prt.blender import raycast
    from momo_prt.core.prt import embree as embree_raycast
    from momo_prt.core.errors import MomoError
    monkeypatch.setattr(embree_raycast, "available", lambda: False)
    assert raycast.resolve_method("auto") == "batch"
    with pytest.raises(MomoError, match="embreex"):
        raycast.resolve_method("embree")


def test_cancelled_batched_bake_cleans_up(synthetic_low, monkeypatch):
    import bpy
    from momo_prt.blender import raycast
    face = read_model(synthetic_low["deluminated"])
    n = vertex_normals(face.points, face.triangles)
    monkeypatch.setattr(raycast, "BATCH_RAYS", 20_000)
    before = len(bpy.data.objects), len(bpy.data.meshes), len(bpy.data.node_groups)
    calls = []
    with pytest.raises(raycast.Cancelled):
        raycast.visibility(face.points, face.triangles, n, sphere_directions(200),
                           cancel=lambda: calls.append(1) or len(calls) > 3)
    assert (len(bpy.data.objects), len(bpy.data.meshes), len(bpy.data.node_groups)) == before


def test_unknown_ray_cast_method_is_an_error():
    from momo_prt.blender import raycast
    from momo_prt.core.errors import MomoError
    pts, tris = _cup(1.0, 1.0, segments=8, rings=3)
    with pytest.raises(MomoError, match="method"):
        raycast.visibility(pts, tris, np.tile([0.0, 0.0, 1.0], (len(pts), 1)), sphere_directions(10), method="x")


def test_batch_caster_rebuilds_when_its_objects_vanish():
    """An undo while a modal bake waits removes the temporary objects; the next batch rebuilds them."""
    import bpy
    from momo_prt.blender.batch_raycast import BatchRayCaster
    pts, tris = _cup(1.0, 1.0, segments=16, rings=4)
    origins = np.array([[0.0, 0.0, 0.01], [0.0, 0.0, 0.01], [0.0, 0.0, 2.0]])
    dirs = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.1], [0.0, 0.0, -1.0]])
    before = len(bpy.data.objects), len(bpy.data.collections)
    with BatchRayCaster(pts, tris) as caster:
        np.testing.assert_array_equal(caster.hits(origins, dirs), [False, True, True])
        for obj in [o for o in bpy.data.objects if o.name.startswith("momo_prt ")]:
            bpy.data.objects.remove(obj)
        np.testing.assert_array_equal(caster.hits(origins, dirs), [False, True, True])
    assert (len(bpy.data.objects), len(bpy.data.collections)) == before
