"""The vectorised rasterizer against a brute-force per-pixel implementation of the rules."""
import numpy as np
import pytest

from momo_prt.core.render import projection as pj
from momo_prt.core.render.params import Camera, ImageSize, Pose, RenderParameter
from momo_prt.core.render.raster import backface_keep, backface_keep_affine, perspective_inv_depth, rasterize


def _compare(vis, ref):
    tid, bccs, zbuf = ref
    np.testing.assert_array_equal(vis.triangle_image(), tid)
    img_b = np.zeros((vis.height * vis.width, 3))
    img_b[vis.pixels] = vis.bcc
    np.testing.assert_allclose(img_b.reshape(vis.height, vis.width, 3), bccs, atol=1e-12)
    assert vis.mask().sum() == (tid >= 0).sum()


@pytest.mark.parametrize("seed", range(6))
def test_random_meshes_match_brute_force(seed, brute_force):
    rng = np.random.default_rng(seed)
    W, H = 37, 29
    n = 60
    window = np.c_[rng.uniform(-8, W + 8, n), rng.uniform(-8, H + 8, n), rng.uniform(0.1, 0.9, n)]
    tris = rng.integers(0, n, (80, 3))
    q = rng.uniform(-3, -1, n)
    for qq in (None, q):
        _compare(rasterize(window, tris, W, H, depth_for_correction=qq), brute_force(window, tris, W, H, q=qq))


@pytest.mark.parametrize("seed,tiny_share", [(0, 1.0), (1, 0.8), (2, 0.2)])
def test_pixel_sized_triangles_match_brute_force(seed, tiny_share, brute_force):
    """Boxes of ≤ 2×2 pixels take the per-offset passes (whole arrays when they are most
    triangles, a gathered subset otherwise); ties on the integer grid included."""
    rng = np.random.default_rng(seed)
    W, H = 23, 19
    m = 400
    tiny = rng.random(m) < tiny_share
    centre = rng.uniform(-1, [W + 1, H + 1], (m, 2))
    spread = np.where(tiny, rng.uniform(0.3, 1.6, m), rng.uniform(2.0, 6.0, m))
    corners = centre[:, None, :] + spread[:, None, None] * rng.uniform(-1, 1, (m, 3, 2))
    snap = rng.random((m, 3)) < 0.3                       # some corners exactly on pixel positions
    corners[snap] = np.round(corners[snap])
    window = np.c_[corners.reshape(-1, 2), rng.uniform(0.1, 0.9, 3 * m)]
    window[rng.random(3 * m) < 0.05, 2] = 0.5             # equal depths
    tris = np.arange(3 * m).reshape(m, 3)
    q = rng.uniform(-3, -1, 3 * m)
    for qq in (None, q):
        _compare(rasterize(window, tris, W, H, depth_for_correction=qq), brute_force(window, tris, W, H, q=qq))


@pytest.mark.parametrize("seed", range(4))
def test_model_frame_culling_equals_eye_space_culling(seed):
    rng = np.random.default_rng(seed)
    pts = rng.normal(0, 50, (300, 3))
    tris = rng.integers(0, 300, (600, 3))
    tris[:5, 1] = tris[:5, 0]                               # degenerate: culled by both
    scaling = (-1.0 if seed % 2 else 1.0) * rng.uniform(0.5, 2)
    rp = RenderParameter.default_square().with_pose(
        Pose(scaling, tuple(rng.normal(0, 30, 2)) + (-900.0,), roll=rng.normal(0, 0.4), yaw=rng.normal(0, 0.8),
             pitch=rng.normal(0, 0.4)))
    mv = pj.model_view(rp)
    eye = pj.transform_points(mv, pts)
    a, b, c = pts[tris[:, 0]], pts[tris[:, 1]], pts[tris[:, 2]]
    n = np.cross(b - a, c - a).T
    expected = backface_keep(eye, tris)
    got = backface_keep_affine(n, (n.T * a).sum(1), mv)
    ea, eb, ec = eye[tris[:, 0]], eye[tris[:, 1]], eye[tris[:, 2]]
    value = (np.cross(eb - ea, ec - ea) * ea).sum(1)
    decided = np.abs(value) > 1e-9 * np.abs(value).max()   # edge-on triangles may go either way
    np.testing.assert_array_equal(got[decided], expected[decided])
    assert not got[:5].any() and 200 < expected.sum() < 400


def test_ties_on_integer_grid_first_triangle_wins(brute_force):
    rng = np.random.default_rng(9)
    W = H = 16
    n = 40
    # integer vertices: many pixels exactly on edges, many equal depths (constant z)
    window = np.c_[rng.integers(-2, 18, n), rng.integers(-2, 18, n), np.full(n, 0.5)].astype(float)
    tris = rng.integers(0, n, (60, 3))
    vis = rasterize(window, tris, W, H)
    _compare(vis, brute_force(window, tris, W, H))
    # a quad split in two: the shared diagonal's pixels go to the first triangle
    w = np.array([[0, 0, 0.5], [8, 0, 0.5], [8, 8, 0.5], [0, 8, 0.5]], float)
    t = np.array([[0, 1, 2], [0, 2, 3]])
    img = rasterize(w, t, 10, 10).triangle_image()
    assert all(img[i, i] == 0 for i in range(9))
    assert (img[:9, :9] >= 0).all() and img[9].max() == -1 and img[:, 9].max() == -1


def test_slivers_degenerates_offscreen_and_nonfinite(brute_force):
    W = H = 20
    window = np.array([[-50, 5, .5], [-40, 6, .5], [-45, 15, .5],       # off-screen left
                       [3, 3, .5], [15, 3.0000001, .5], [9, 3.00000005, .5],   # sliver
                       [2, 2, .5], [4, 4, .5], [6, 6, .5],               # degenerate (collinear)
                       [1, 1, .5], [np.inf, 1, .5], [5, 9, .5],          # non-finite
                       [0, 0, .3], [19, 0, .3], [0, 19, .3]], float)     # covers the corner
    tris = np.arange(15).reshape(5, 3)
    vis = rasterize(window, tris, W, H)
    _compare(vis, brute_force(window, tris, W, H))
    assert set(np.unique(vis.triangles)) <= {1, 4}


def test_culling_and_behind_camera_geometry_through_the_real_projection(brute_force):
    rng = np.random.default_rng(4)
    rp = RenderParameter.default_square().with_image_size(ImageSize(48, 40)).with_camera(
        Camera(7.5, (0, 0), (2, 2), 10, 1e6)).with_pose(Pose(translation=(0, 0, -600.0)))
    pts = rng.uniform(-120, 120, (70, 3))
    pts[:10, 2] += 900          # behind the camera (no clipping, as the reference)
    tris = rng.integers(0, 70, (120, 3))
    eye = pj.eye_points(rp, pts)
    win = pj.project(rp, pts)
    keep = backface_keep(eye, tris)
    q = perspective_inv_depth(win[:, 2], rp.camera.near, rp.camera.far)
    vis = rasterize(win, tris, 48, 40, keep=keep, depth_for_correction=q)
    _compare(vis, brute_force(win, tris, 48, 40, keep=keep, q=q))
    assert 0 < keep.sum() < len(tris)


def test_all_geometry_behind_the_camera_is_empty_not_a_crash():
    rp = RenderParameter.default_square()
    pts = np.array([[0, 0, 2000.0], [50, 0, 2000], [0, 50, 2000]])
    win = pj.project(rp, pts)
    vis = rasterize(win, np.array([[0, 1, 2]]), 512, 512,
                    keep=backface_keep(pj.eye_points(rp, pts), np.array([[0, 1, 2]])))
    assert vis.count == 0 and not vis.mask().any()


def test_perspective_correct_barycentrics_interpolate_eye_space_linearly():
    rp = RenderParameter.default_square().with_image_size(ImageSize(64, 64))
    pts = np.array([[-40, -40, -200.0], [40, -40, 150], [0, 45, 0]])   # strongly slanted
    tris = np.array([[0, 1, 2]])
    win = pj.project(rp, pts)
    vis = rasterize(win, tris, 64, 64, depth_for_correction=perspective_inv_depth(win[:, 2], 10, 1e6))
    # the interpolated 3D point must project back onto its own pixel
    p3 = vis.interpolate(pts, tris)
    back = pj.project(rp, p3)
    ys, xs = np.divmod(vis.pixels, 64)
    np.testing.assert_allclose(back[:, 0], xs, atol=2e-2)
    np.testing.assert_allclose(back[:, 1], ys, atol=2e-2)
