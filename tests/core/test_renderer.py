"""The local-illumination renderer against an independent per-pixel computation."""
import numpy as np
import pytest

from momo_prt.core.render import projection as pj
from momo_prt.core.render import sh
from momo_prt.core.model.mesh import vertex_normals
from momo_prt.core.render.params import ColorTransform, DirectionalLight, ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.render.raster import backface_keep, perspective_inv_depth
from momo_prt.core.render.renderer import MoMoRenderer
from momo_prt.core.synthetic import synthesize


@pytest.fixture(scope="module")
def face(fake_ao):
    return synthesize("low", 0, fake_ao).face


def _params(size=48, **kw):
    L = np.zeros((9, 3))
    L[0], L[1], L[2], L[3], L[5], L[8] = [0.9, 0.8, 0.7], [0.2, 0.1, 0], [0.3, 0.3, 0.3], [-0.2, 0, 0.1], \
        [0.05, 0.1, 0], [0.1, -0.05, 0.02]
    p = RenderParameter.default_square().with_image_size(ImageSize(size, size)) \
        .with_pose(Pose(1.0, (5, -10, -1000), roll=0.05, yaw=0.4, pitch=-0.15)) \
        .with_environment_map(SphericalHarmonicsLight(L)) \
        .with_momo(MoMoInstance(tuple(np.linspace(-1, 1, 10)), tuple(np.linspace(1, -1, 8))))
    return p.copy_with(**kw) if kw else p


def reference_render(model, p, brute_force):
    """Brute-force raster + the reference's per-pixel shading, written out by hand."""
    pts = model.shape_points(p.momo.shape)
    col = model.colors(p.momo.color)
    nrm = vertex_normals(pts, model.triangles)
    eye = pj.eye_points(p, pts)
    win = pj.project(p, pts)
    W, H = p.image_size.width, p.image_size.height
    q = perspective_inv_depth(win[:, 2], p.camera.near, p.camera.far)
    tid, bcc, _ = brute_force(win, model.triangles, W, H, keep=backface_keep(eye, model.triangles), q=q)
    R = pj.pose_rotation(p.pose)
    img = np.zeros((H, W, 4))
    L = p.environment_map.array
    for y in range(H):
        for x in range(W):
            t = tid[y, x]
            if t < 0:
                continue
            c = model.triangles[t]
            w = bcc[y, x]
            n = R @ (w @ nrm[c])
            n /= np.linalg.norm(n)
            albedo = w @ col[c]
            Y = sh.basis(n, 9)
            rgb = albedo * ((sh.LAMBERT_KERNEL * Y) @ L[:9])
            img[y, x] = [*rgb, 1.0]
    return img


def test_render_matches_independent_per_pixel_computation(face, brute_force):
    p = _params()
    got = MoMoRenderer(face).render(p)
    ref = reference_render(face, p, brute_force)
    np.testing.assert_array_equal(got[..., 3], ref[..., 3])
    np.testing.assert_allclose(got, ref, atol=1e-10)
    assert 200 < got[..., 3].sum() < 48 * 48


def test_alpha_is_exactly_one_on_face_and_clear_elsewhere(face):
    p = _params()
    img = MoMoRenderer(face, clear_color=(0.1, 0.2, 0.3, 0.0)).render(p)
    a = img[..., 3]
    assert set(np.unique(a)) == {0.0, 1.0}
    np.testing.assert_array_equal(img[a == 0], np.tile([0.1, 0.2, 0.3, 0.0], ((a == 0).sum(), 1)))


def test_reshade_on_cached_visibility_equals_fresh_render(face):
    r = MoMoRenderer(face)
    p = _params()
    r.render(p)
    vis = r.visibility(p)
    L2 = SphericalHarmonicsLight(np.random.default_rng(1).normal(0, 0.3, (9, 3)) + np.r_[[[1.0, 1, 1]], np.zeros((8, 3))])
    p2 = p.with_environment_map(L2).with_color_transform(ColorTransform((1.1, 0.9, 1.0), 0.8, (0.01, 0, -0.02)))
    p3 = p2.with_momo(p.momo.copy_with(color=(0.5,)))
    for q in (p2, p3):
        np.testing.assert_array_equal(r.render(q), MoMoRenderer(face).render(q))
    assert r.visibility(p3) is vis          # same geometry: not re-rasterised


def test_color_transform_formula(face):
    p = _params()
    base = MoMoRenderer(face).render(p)
    ct = ColorTransform((1.2, 0.8, 1.0), 0.6, (0.05, -0.02, 0.01))
    got = MoMoRenderer(face).render(p.with_color_transform(ct))
    m = base[..., 3] == 1
    c = base[m, :3]
    lum = c @ [0.3, 0.59, 0.11]
    expected = np.array(ct.gain) * (0.6 * c + 0.4 * lum[:, None]) + ct.offset
    np.testing.assert_allclose(got[m, :3], expected, atol=1e-12)


def test_directional_light_when_no_environment_map(face):
    light = DirectionalLight((0.2, 0.2, 0.2), (0.8, 0.7, 0.6), (0.3, 0.5, 1.0), (0, 0, 0), 10)
    p = _params().with_environment_map(SphericalHarmonicsLight.empty()).with_directional_light(light)
    r = MoMoRenderer(face)
    got = r.render(p)
    frag = r.fragments(p)
    d = np.array(light.direction) / np.linalg.norm(light.direction)
    ndl = np.clip(d @ frag.normals, 0, None)
    expected = frag.albedo * (0.2 + np.array(light.diffuse)[:, None] * ndl)
    np.testing.assert_allclose(frag.visibility.compose(expected.T, (0, 0, 0))[..., :3], got[..., :3], atol=1e-12)


def test_ambient_white_renders_the_albedo(face):
    p = _params().with_environment_map(SphericalHarmonicsLight.ambient_white())
    r = MoMoRenderer(face)
    img = r.render(p)
    frag = r.fragments(p)
    np.testing.assert_allclose(frag.visibility.compose(frag.albedo.T, (0, 0, 0)), img[..., :3], atol=1e-12)


def test_landmarks_project_model_vertices(face):
    p = _params(size=256)
    r = MoMoRenderer(face)
    lms = r.render_landmarks(p)
    assert all(lm.visible for lm in lms)          # the reference's mode: all visible
    pts = face.shape_points(p.momo.shape)
    for lm in lms:
        np.testing.assert_allclose(lm.point, pj.project(p, pts[[face.landmarks[lm.name].vertex]])[0, :2])


def test_landmark_occlusion_mode(face):
    r = MoMoRenderer(face)
    frontal = _params(size=256).with_pose(Pose(1.0, (0, 0, -1000)))
    vis = {lm.name: lm.visible for lm in r.render_landmarks(frontal, occlusion=True)}
    assert vis["center.nose.tip"] and vis["left.eye.corner_outer"] and vis["right.lips.corner"]
    turned = frontal.with_pose(Pose(1.0, (0, 0, -1000), yaw=1.2))   # looking to its left (+x away)
    vis = {lm.name: lm.visible for lm in r.render_landmarks(turned, occlusion=True)}
    assert vis["center.nose.tip"]
    assert not vis["left.eye.corner_outer"] or not vis["left.nasolabial_fold.bottom"]


def _seen_by_brute_force(face, p, tol_fraction=0.01):
    """Each vertex against every triangle, by hand: a vertex is hidden if a front-facing triangle
    covers the pixel sample nearest to its projection (integer window positions, as the rasterizer
    samples; 2D barycentrics, so depth interpolated affinely) at a depth nearer than the vertex by
    more than ``tol_fraction`` of the face's extent."""
    pts = face.shape_points(p.momo.shape)
    eye = pj.eye_points(p, pts)
    win = pj.project(p, pts)[:, :2]
    tris = face.triangles[backface_keep(eye, face.triangles)]
    a, b, c = win[tris[:, 0]], win[tris[:, 1]], win[tris[:, 2]]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    tol = tol_fraction * np.linalg.norm(pts.max(0) - pts.min(0))
    seen = np.ones(len(pts), bool)
    for v in range(len(pts)):
        d = np.round(win[v]) - a
        u = (d[:, 0] * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * d[:, 1]) / det
        w = ((b[:, 0] - a[:, 0]) * d[:, 1] - d[:, 0] * (b[:, 1] - a[:, 1])) / det
        inside = (u >= 0) & (w >= 0) & (u + w <= 1)
        if inside.any():
            z = (1 - u - w)[inside] * eye[tris[inside, 0], 2] + u[inside] * eye[tris[inside, 1], 2] \
                + w[inside] * eye[tris[inside, 2], 2]
            seen[v] = eye[v, 2] >= z.max() - tol
    return seen


@pytest.mark.parametrize("yaw", [0.0, 0.6, 1.2])
def test_vertex_visibility_agrees_with_a_brute_force_depth_test(face, yaw):
    p = _params(size=128).with_pose(Pose(1.0, (0, 0, -1000), yaw=yaw, pitch=0.2))
    seen = MoMoRenderer(face).vertex_visibility(p)
    brute = _seen_by_brute_force(face, p)
    # the same sample, other arithmetic (perspective vs affine depth, the rasterizer's edge
    # rules): a vertex right at an occluding edge may differ
    assert np.mean(seen == brute) > 0.99, np.mean(seen == brute)
    if yaw >= 0.6:
        assert (~brute).sum() > 100 and (~seen[~brute]).mean() > 0.9     # the hidden ones are found
    subset = [5, 17, 400]
    np.testing.assert_array_equal(MoMoRenderer(face).vertex_visibility(p, subset), seen[subset])


def test_all_behind_camera_renders_background(face):
    p = _params().with_pose(Pose(1.0, (0, 0, 2000)))
    img = MoMoRenderer(face).render(p)
    assert not img[..., 3].any()
