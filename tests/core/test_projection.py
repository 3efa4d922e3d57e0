"""Projection against the values the reference states and an independent computation."""
import math

import numpy as np
import pytest

from momo_prt.core.render import projection as pj
from momo_prt.core.render.params import Camera, ImageSize, Pose, RenderParameter, ViewParameter


def test_frustum_projections_from_the_reference_tests():
    fr = pj.Frustum(-1, 1, -1, 1, 1, 3)
    cam_p = np.array([0.5, -0.5, -2.0, 1.0])
    p = fr.perspective_matrix() @ cam_p
    np.testing.assert_allclose(p[:3] / p[3], [0.25, -0.25, 0.5], atol=1e-12)
    o = fr.orthographic_matrix() @ cam_p
    np.testing.assert_allclose(o[:3], [0.5, -0.5, 0.0], atol=1e-12)
    fs = pj.Frustum.from_focal_with_sensor(50, (35, 26), 500, 50000)
    assert (fs.left, fs.right, fs.bottom, fs.top, fs.near, fs.far) == pytest.approx((-175, 175, -130, 130, 500, 50000))
    cases = [((0, 0, -2000), (0, 0, 0.5151515), (0, 0, -0.9393939)),
             ((100, -50, -1500), (0.1904762, -0.1282051, 0.3468013), (0.5714286, -0.3846154, -0.9595960))]
    for pt, persp, ortho in cases:
        h = fs.perspective_matrix() @ np.array([*pt, 1.0])
        np.testing.assert_allclose(h[:3] / h[3], persp, atol=1e-7)
        np.testing.assert_allclose((fs.orthographic_matrix() @ np.array([*pt, 1.0]))[:3], ortho, atol=1e-7)


def test_with_center_maps_the_axis_to_the_principal_point():
    fs = pj.Frustum.from_focal_with_sensor(50, (36, 24), 10, 1000)
    c = fs.with_center((0.3, -0.2))
    h = c.perspective_matrix() @ np.array([0, 0, -100.0, 1])
    np.testing.assert_allclose(h[:2] / h[3], [0.3, -0.2], atol=1e-12)
    off = c.perspective_matrix() @ np.array([5, 3, -100.0, 1])
    centred = fs.perspective_matrix() @ np.array([5, 3, -100.0, 1])
    np.testing.assert_allclose(off[:2] / off[3], centred[:2] / centred[3] + [0.3, -0.2], atol=1e-12)


def test_default_square_worked_examples():
    rp = RenderParameter.default_square()
    pts = np.array([[0, 0, 0], [100, 50, 20], [-70, -30, 100.0]])
    np.testing.assert_allclose(pj.project(rp, pts), [[256, 256, 0.99001], [451.918, 158.041, 0.98981],
                                                      [106.667, 320.0, 0.98890]], atol=2e-3)
    rp2 = rp.with_pose(Pose(1.0, (10, -20, -900), roll=0.1, yaw=-0.3, pitch=0.2)).with_camera(
        Camera(7.5, (0.1, -0.05), (2.0, 2.0), 10, 1e6))
    world = pj.transform_points(pj.model_to_world(rp2.pose), [[100, 50, 20.0]])
    np.testing.assert_allclose(world[0], [91.876, 33.471, -842.232], atol=2e-3)
    np.testing.assert_allclose(pj.project(rp2, [[100, 50, 20.0]])[0], [491.047, 192.497, 0.98814], atol=2e-3)


def test_matrix_path_equals_point_function_and_closed_form():
    rng = np.random.default_rng(0)
    rp = RenderParameter.default_square().with_pose(Pose(1.2, (5, -8, -800), 0.2, -0.4, 0.1)).with_view(
        ViewParameter((3, 4, 20), 0.05, -0.02, 0.01)).with_camera(Camera(9.0, (0.05, 0.1), (2.0, 1.5), 10, 1e5)
                                                                  ).with_image_size(ImageSize(320, 240))
    pts = rng.uniform(-100, 100, (40, 3))
    M = pj.render_matrix(rp)
    h = np.c_[pts, np.ones(40)] @ M.T
    np.testing.assert_allclose(h[:, :3] / h[:, 3:], pj.project(rp, pts), atol=1e-9)
    # closed form of the reference: x_px = W/2 + (f/Sx)·W·x_e/(−z_e) + W/2·pp_x
    e = pj.eye_points(rp, pts)
    W, H = 320, 240
    f, (Sx, Sy), (px, py) = 9.0, (2.0, 1.5), (0.05, 0.1)
    xs = W / 2 + f / Sx * W * e[:, 0] / -e[:, 2] + W / 2 * px
    ys = H / 2 - f / Sy * H * e[:, 1] / -e[:, 2] - H / 2 * py
    np.testing.assert_allclose(pj.project(rp, pts)[:, :2], np.c_[xs, ys], atol=1e-9)
    # independent: Rodrigues rotations composed by hand
    Rp = pj.rot_z(0.2) @ pj.rot_y(-0.4) @ pj.rot_x(0.1)
    Rv = pj.rot_z(0.01) @ pj.rot_y(-0.02) @ pj.rot_x(0.05)
    e2 = (Rv.T @ ((Rp @ (1.2 * pts.T)).T + [5, -8, -800] - [3, 4, 20]).T).T
    np.testing.assert_allclose(e, e2, atol=1e-9)


def test_orthographic_camera_ignores_depth_for_xy():
    rp = RenderParameter.default_square().with_camera(Camera(7.5, (0, 0), (2, 2), 10, 1e6, orthographic=True))
    a = pj.project(rp, [[10, 5, 0.0]])[0]
    b = pj.project(rp, [[10, 5, 300.0]])[0]
    np.testing.assert_allclose(a[:2], b[:2], atol=1e-9)
    assert a[2] != b[2]


@pytest.mark.parametrize("angles", [(0.1, 0.2, 0.3), (-1.2, 1.4, -3.0), (1.5, -1.5, 2.9)])
def test_euler_decomposition_round_trip(angles):
    np.testing.assert_allclose(pj.decompose_xyz(pj.euler_xyz(*angles)), angles, atol=1e-12)


def test_rotation_axes_are_right_handed():
    np.testing.assert_allclose(pj.rot_x(math.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(pj.rot_y(math.pi / 2) @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(pj.rot_z(math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_window_to_eye_inverts_project_for_any_camera():
    """Pixel → eye ray at a depth, exactly back to the projected point (principal point off
    centre, non-square image, perspective and orthographic)."""
    from momo_prt.core.render import projection as pj
    from momo_prt.core.render.params import Camera, ImageSize, Pose, RenderParameter
    rng = np.random.default_rng(0)
    pts = rng.normal(0, 60, (25, 3))
    for ortho in (False, True):
        cam = Camera.for_35mm_film().copy_with(principal_point=(0.1, -0.2), orthographic=ortho)
        p = RenderParameter.default_square().with_camera(cam).with_image_size(ImageSize(160, 96)).with_pose(
            Pose(1.0, (5, -3, -900), yaw=0.3, pitch=0.1))
        eye = pj.eye_points(p, pts)
        back = pj.window_to_eye(p, pj.project(p, pts)[:, :2], eye[:, 2])
        np.testing.assert_allclose(back, eye, atol=1e-8)
