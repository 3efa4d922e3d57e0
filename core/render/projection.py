"""The projection pipeline of scalismo-faces: model → world → eye → NDC → window.

Frames
------
* Model → world (pose): p_w = t + R·(s·p_m), R = Rz(roll)·Ry(yaw)·Rx(pitch) (pitch first).
* World → eye (view): p_e = R_vᵀ (p_w − t_v); the camera looks down −z, +y up, +x right.
* Eye → NDC: OpenGL frustum (l, r, b, t, n, f) from focal length and sensor size
  (l = −n·Sx/(2f), …), shifted so the optical axis lands on the principal point (NDC);
  perspective x_ndc = (2f/Sx)·x_e/(−z_e) + pp_x, or orthographic at the near plane.
* NDC → window: x_w = W/2·(x_ndc + 1), y_w = H/2·(1 − y_ndc) (y down, origin top-left),
  z_w = (z_ndc + 1)/2. Pixel (i, j) is sampled at window coordinate (i, j) exactly.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import Camera, ImageSize, Pose, RenderParameter, ViewParameter


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def euler_xyz(pitch, yaw, roll) -> np.ndarray:
    """Rz(roll)·Ry(yaw)·Rx(pitch) (scalismo's Rotation3D.fromEulerXYZ)."""
    return rot_z(roll) @ rot_y(yaw) @ rot_x(pitch)


def decompose_xyz(R) -> tuple:
    """(pitch, yaw, roll) of R = Rz(roll)·Ry(yaw)·Rx(pitch), yaw in (−π/2, π/2)."""
    R = np.asarray(R)
    pitch = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(-R[2, 0], math.hypot(R[2, 1], R[2, 2]))
    roll = math.atan2(R[1, 0], R[0, 0])
    return pitch, yaw, roll


def pose_rotation(pose: Pose) -> np.ndarray:
    return euler_xyz(pose.pitch, pose.yaw, pose.roll)


def view_rotation(view: ViewParameter) -> np.ndarray:
    return euler_xyz(view.pitch, view.yaw, view.roll)


def model_to_world(pose: Pose) -> np.ndarray:
    """4×4 matrix of the pose transform."""
    M = np.eye(4)
    M[:3, :3] = pose_rotation(pose) * pose.scaling
    M[:3, 3] = pose.translation
    return M


def world_to_eye(view: ViewParameter) -> np.ndarray:
    """4×4 view matrix (inverse of the camera pose)."""
    Rt = view_rotation(view).T
    M = np.eye(4)
    M[:3, :3] = Rt
    M[:3, 3] = -Rt @ np.asarray(view.translation)
    return M


def model_view(params: RenderParameter) -> np.ndarray:
    return world_to_eye(params.view) @ model_to_world(params.pose)


@dataclass(frozen=True)
class Frustum:
    left: float
    right: float
    bottom: float
    top: float
    near: float
    far: float

    @staticmethod
    def from_focal_with_sensor(focal, sensor, near, far) -> "Frustum":
        w, h = near * sensor[0] / focal, near * sensor[1] / focal
        return Frustum(-w / 2, w / 2, -h / 2, h / 2, near, far)

    def with_center(self, pp) -> "Frustum":
        """Shift so that the optical axis projects to NDC ``pp``."""
        return Frustum(self.left * (pp[0] + 1), self.right * (1 - pp[0]),
                       self.bottom * (pp[1] + 1), self.top * (1 - pp[1]), self.near, self.far)

    @staticmethod
    def of_camera(camera: Camera) -> "Frustum":
        return Frustum.from_focal_with_sensor(camera.focal_length, camera.sensor_size, camera.near,
                                              camera.far).with_center(camera.principal_point)

    def perspective_matrix(self) -> np.ndarray:
        l, r, b, t, n, f = self.left, self.right, self.bottom, self.top, self.near, self.far
        return np.array([[2 * n / (r - l), 0, (r + l) / (r - l), 0],
                         [0, 2 * n / (t - b), (t + b) / (t - b), 0],
                         [0, 0, -(f + n) / (f - n), -2 * f * n / (f - n)],
                         [0, 0, -1.0, 0]])

    def orthographic_matrix(self) -> np.ndarray:
        l, r, b, t, n, f = self.left, self.right, self.bottom, self.top, self.near, self.far
        return np.array([[2 / (r - l), 0, 0, -(r + l) / (r - l)],
                         [0, 2 / (t - b), 0, -(t + b) / (t - b)],
                         [0, 0, -2 / (f - n), -(f + n) / (f - n)],
                         [0, 0, 0, 1.0]])


def projection_matrix(camera: Camera) -> np.ndarray:
    fr = Frustum.of_camera(camera)
    return fr.orthographic_matrix() if camera.orthographic else fr.perspective_matrix()


def window_matrix(size: ImageSize) -> np.ndarray:
    W, H = size.width, size.height
    return np.array([[W / 2, 0, 0, W / 2], [0, -H / 2, 0, H / 2], [0, 0, 0.5, 0.5], [0, 0, 0, 1.0]])


def render_matrix(params: RenderParameter) -> np.ndarray:
    """4×4 homogeneous model → window matrix (divide by w after applying it)."""
    return window_matrix(params.image_size) @ projection_matrix(params.camera) @ model_view(params)


def transform_points(M: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply an affine 4×4 matrix to points (N, 3)."""
    p = np.asarray(points, np.float64)
    return p @ M[:3, :3].T + M[:3, 3]


def eye_to_ndc(camera: Camera, eye: np.ndarray) -> np.ndarray:
    """NDC (N, 3) of eye-space points; perspective divides by −z_e (no clipping)."""
    fr = Frustum.of_camera(camera)
    x, y, z = eye[:, 0], eye[:, 1], eye[:, 2]
    n, f = fr.near, fr.far
    if camera.orthographic:
        P = fr.orthographic_matrix()
        return np.stack([P[0, 0] * x + P[0, 3], P[1, 1] * y + P[1, 3], P[2, 2] * z + P[2, 3]], 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = -z
        xn = (2 * n / (fr.right - fr.left) * x + (fr.right + fr.left) / (fr.right - fr.left) * z) / w
        yn = (2 * n / (fr.top - fr.bottom) * y + (fr.top + fr.bottom) / (fr.top - fr.bottom) * z) / w
        zn = ((f + n) / (f - n) * w - 2 * f * n / (f - n)) / w
    return np.stack([xn, yn, zn], 1)


def ndc_to_window(size: ImageSize, ndc: np.ndarray) -> np.ndarray:
    W, H = size.width, size.height
    return np.stack([W / 2 * (ndc[:, 0] + 1), H / 2 * (1 - ndc[:, 1]), (ndc[:, 2] + 1) / 2], 1)


def eye_points(params: RenderParameter, points: np.ndarray) -> np.ndarray:
    return transform_points(model_view(params), points)


def project(params: RenderParameter, points: np.ndarray) -> np.ndarray:
    """Window coordinates (N, 3) (x right, y down, depth in [0, 1]) of model points (N, 3)."""
    eye = eye_points(params, points)
    return ndc_to_window(params.image_size, eye_to_ndc(params.camera, eye))


def window_to_eye(params: RenderParameter, window_xy, eye_z) -> np.ndarray:
    """Eye-space points (N, 3) on the camera rays through window positions ``window_xy`` (N, 2)
    (pixels, x right, y down, as :func:`project`) at eye depth ``eye_z`` (scalar or (N,);
    negative: in front of the camera). The exact inverse of :func:`project`'s x and y."""
    xy = np.asarray(window_xy, np.float64).reshape(-1, 2)
    z = np.broadcast_to(np.asarray(eye_z, np.float64), (len(xy),))
    W, H = params.image_size.width, params.image_size.height
    ndc_x, ndc_y = 2 * xy[:, 0] / W - 1, 1 - 2 * xy[:, 1] / H
    fr = Frustum.of_camera(params.camera)
    if params.camera.orthographic:
        P = fr.orthographic_matrix()
        return np.stack([(ndc_x - P[0, 3]) / P[0, 0], (ndc_y - P[1, 3]) / P[1, 1], z], 1)
    n = fr.near
    ax, bx = 2 * n / (fr.right - fr.left), (fr.right + fr.left) / (fr.right - fr.left)
    ay, by = 2 * n / (fr.top - fr.bottom), (fr.top + fr.bottom) / (fr.top - fr.bottom)
    return np.stack([-z * (ndc_x + bx) / ax, -z * (ndc_y + by) / ay, z], 1)
