"""Render parameters as in scalismo-faces (immutable; ``with_*`` returns a new object).

Units: lengths in model units (mm for BFM), angles in radians, colours linear RGB.
The camera's principal point is in NDC ([-1, 1] across the image, y up); sensor size
and focal length share a unit (mm). Frames and the projection are in ``projection.py``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import MomoError
from . import sh

MAX_IMAGE_SIZE = 16384


class ParameterError(MomoError):
    """Invalid render parameter; the message names the field."""


def _vec(value, n, name):
    try:
        t = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name}: expected {n} numbers, got {value!r}") from None
    if len(t) != n:
        raise ParameterError(f"{name}: expected {n} numbers, got {len(t)}")
    if not all(math.isfinite(v) for v in t):
        raise ParameterError(f"{name}: contains NaN or Inf")
    return t


def _num(value, name):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ParameterError(f"{name}: is NaN or Inf")
    return v


class _Updatable:
    def copy_with(self, **changes):
        return replace(self, **changes)


@dataclass(frozen=True)
class Pose(_Updatable):
    """Model → world: p_w = t + Rz(roll)·Ry(yaw)·Rx(pitch)·(s·p_m)."""

    scaling: float = 1.0
    translation: tuple = (0.0, 0.0, 0.0)
    roll: float = 0.0
    yaw: float = 0.0
    pitch: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "scaling", _num(self.scaling, "pose.scaling"))
        object.__setattr__(self, "translation", _vec(self.translation, 3, "pose.translation"))
        for k in ("roll", "yaw", "pitch"):
            object.__setattr__(self, k, _num(getattr(self, k), f"pose.{k}"))

    @staticmethod
    def neutral():
        return Pose()

    @staticmethod
    def away_1m():
        return Pose(translation=(0.0, 0.0, -1000.0))

    def with_translation(self, t):
        return replace(self, translation=tuple(t))

    def with_rotation(self, yaw=None, pitch=None, roll=None):
        return replace(self, yaw=self.yaw if yaw is None else yaw, pitch=self.pitch if pitch is None else pitch,
                       roll=self.roll if roll is None else roll)


@dataclass(frozen=True)
class ViewParameter(_Updatable):
    """Camera pose in the world: translation (eye position) and R = Rz(roll)·Ry(yaw)·Rx(pitch)."""

    translation: tuple = (0.0, 0.0, 0.0)
    pitch: float = 0.0
    yaw: float = 0.0
    roll: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "translation", _vec(self.translation, 3, "view.translation"))
        for k in ("roll", "yaw", "pitch"):
            object.__setattr__(self, k, _num(getattr(self, k), f"view.{k}"))

    @staticmethod
    def neutral():
        return ViewParameter()


# focal length / sensor size: a field of view from ≈ 180° down to ≈ 0.001° (beyond, the projection
# is a point or overflows: an empty image, not an error)
FOCAL_TO_SENSOR = (1e-4, 5e4)


@dataclass(frozen=True)
class Camera(_Updatable):
    focal_length: float = 50.0
    principal_point: tuple = (0.0, 0.0)   # NDC
    sensor_size: tuple = (36.0, 24.0)
    near: float = 10.0
    far: float = 1e6
    orthographic: bool = False

    def __post_init__(self):
        object.__setattr__(self, "focal_length", _num(self.focal_length, "camera.focalLength"))
        object.__setattr__(self, "principal_point", _vec(self.principal_point, 2, "camera.principalPoint"))
        object.__setattr__(self, "sensor_size", _vec(self.sensor_size, 2, "camera.sensorSize"))
        object.__setattr__(self, "near", _num(self.near, "camera.near"))
        object.__setattr__(self, "far", _num(self.far, "camera.far"))
        object.__setattr__(self, "orthographic", bool(self.orthographic))
        if self.focal_length <= 0:
            raise ParameterError(f"camera.focalLength: must be > 0, got {self.focal_length}")
        if min(self.sensor_size) <= 0:
            raise ParameterError(f"camera.sensorSize: must be > 0, got {self.sensor_size}")
        if not self.near < self.far:
            raise ParameterError(f"camera.near/far: near ({self.near}) must be < far ({self.far})")
        if not self.orthographic and self.near <= 0:
            raise ParameterError(f"camera.near: must be > 0 for a perspective camera, got {self.near}")

    def check_field_of_view(self) -> None:
        """Raise unless the field of view is within ≈ 0.001°…180° (:data:`FOCAL_TO_SENSOR`): beyond,
        the projection is a point or overflows and renders an empty image. Checked where render
        parameters are read from a file, not in the constructor (a fit's steps may pass through)."""
        ratio = self.focal_length / max(self.sensor_size)
        if not FOCAL_TO_SENSOR[0] <= ratio <= FOCAL_TO_SENSOR[1]:
            raise ParameterError(f"camera.focalLength: {self.focal_length:g} with a sensor of "
                                 f"{max(self.sensor_size):g} is a field of view outside ≈ 0.001°…180° "
                                 f"(focal length / sensor size must be in {FOCAL_TO_SENSOR[0]:g}…{FOCAL_TO_SENSOR[1]:g})")

    @staticmethod
    def for_35mm_film(focal_length=50.0):
        return Camera(focal_length, (0.0, 0.0), (36.0, 24.0), 10.0, 1e6, False)


@dataclass(frozen=True)
class ImageSize(_Updatable):
    width: int = 512
    height: int = 512

    def __post_init__(self):
        for k in ("width", "height"):
            v = getattr(self, k)
            if isinstance(v, float) and not float(v).is_integer():
                raise ParameterError(f"imageSize.{k}: must be an integer, got {v}")
            try:
                v = int(v)
            except (TypeError, ValueError):
                raise ParameterError(f"imageSize.{k}: must be an integer, got {v!r}") from None
            if not 0 < v <= MAX_IMAGE_SIZE:
                raise ParameterError(f"imageSize.{k}: must be in 1…{MAX_IMAGE_SIZE}, got {v}")
            object.__setattr__(self, k, v)


@dataclass(frozen=True)
class SphericalHarmonicsLight(_Updatable):
    """SH environment map: coefficients (n, 3) RGB, n = (bands+1)², index i = l² + l + m.

    The map is in the world frame (with a neutral view: the eye frame, +z to the camera).
    """

    coefficients: tuple = ()

    def __post_init__(self):
        c = np.asarray(self.coefficients, dtype=np.float64)
        if c.size == 0:
            c = np.zeros((0, 3))
        if c.ndim != 2 or c.shape[1] != 3:
            raise ParameterError(f"environmentMap.coefficients: expected a list of [r, g, b], got shape {c.shape}")
        n = c.shape[0]
        if n and int(round(math.sqrt(n))) ** 2 != n:
            raise ParameterError(f"environmentMap.coefficients: {n} coefficients is not a square number (1, 4, 9, …)")
        if not np.isfinite(c).all():
            raise ParameterError("environmentMap.coefficients: contains NaN or Inf")
        object.__setattr__(self, "coefficients", tuple(tuple(float(v) for v in row) for row in c))

    @property
    def array(self) -> np.ndarray:
        return np.array(self.coefficients, dtype=np.float64).reshape(-1, 3)

    @property
    def bands(self) -> int:
        n = len(self.coefficients)
        return int(math.isqrt(n - 1)) if n else -1

    @property
    def is_empty(self) -> bool:
        return len(self.coefficients) == 0

    def with_number_of_bands(self, bands: int) -> "SphericalHarmonicsLight":
        n = (bands + 1) ** 2
        c = self.array[:n]
        if c.shape[0] < n:
            c = np.vstack([c, np.zeros((n - c.shape[0], 3))])
        return SphericalHarmonicsLight(c)

    @staticmethod
    def zero(bands=2):
        return SphericalHarmonicsLight(np.zeros(((bands + 1) ** 2, 3)))

    @staticmethod
    def empty():
        return SphericalHarmonicsLight(())

    @staticmethod
    def ambient_white():
        """One coefficient 1/(π·Y₀) per channel: shades every normal to exactly the albedo."""
        return SphericalHarmonicsLight([[1.0 / (math.pi * sh.Y00)] * 3])

    @staticmethod
    def from_ambient_diffuse(ambient, diffuse, direction):
        amb, dif, d = np.broadcast_to(ambient, 3), np.broadcast_to(diffuse, 3), np.asarray(direction, float)
        d = d / np.linalg.norm(d)
        k = sh.LAMBERT_KERNEL
        c = [amb / (sh.Y00 * k[0]), dif * d[1] / (sh.N1 * k[1]), dif * d[2] / (sh.N1 * k[2]), dif * d[0] / (sh.N1 * k[3])]
        return SphericalHarmonicsLight(c)

    @staticmethod
    def frontal():
        return SphericalHarmonicsLight.from_ambient_diffuse(0.8, 0.2, (0.0, 0.0, 1.0))


@dataclass(frozen=True)
class DirectionalLight(_Updatable):
    ambient: tuple = (0.0, 0.0, 0.0)
    diffuse: tuple = (0.0, 0.0, 0.0)
    direction: tuple = (0.0, 0.0, 1.0)
    specular: tuple = (0.0, 0.0, 0.0)
    shininess: float = 10.0

    def __post_init__(self):
        for k in ("ambient", "diffuse", "direction", "specular"):
            object.__setattr__(self, k, _vec(getattr(self, k), 3, f"directionalLight.{k}"))
        object.__setattr__(self, "shininess", _num(self.shininess, "directionalLight.shininess"))

    @staticmethod
    def off():
        return DirectionalLight()

    @staticmethod
    def ambient_white():
        return DirectionalLight(ambient=(1.0, 1.0, 1.0))


@dataclass(frozen=True)
class ColorTransform(_Updatable):
    """c' = gain ⊙ (contrast·c + (1 − contrast)·lum(c)) + offset, lum = 0.3r + 0.59g + 0.11b."""

    gain: tuple = (1.0, 1.0, 1.0)
    color_contrast: float = 1.0
    offset: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        object.__setattr__(self, "gain", _vec(self.gain, 3, "colorTransform.gain"))
        object.__setattr__(self, "color_contrast", _num(self.color_contrast, "colorTransform.colorContrast"))
        object.__setattr__(self, "offset", _vec(self.offset, 3, "colorTransform.offset"))

    @staticmethod
    def neutral():
        return ColorTransform()

    @property
    def is_neutral(self) -> bool:
        return self.gain == (1.0, 1.0, 1.0) and self.color_contrast == 1.0 and self.offset == (0.0, 0.0, 0.0)


def _coeffs(values, name):
    try:
        t = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise ParameterError(f"{name}: expected a list of numbers") from None
    if not all(math.isfinite(v) for v in t):
        raise ParameterError(f"{name}: contains NaN or Inf")
    return t


@dataclass(frozen=True)
class MoMoInstance(_Updatable):
    shape: tuple = ()
    color: tuple = ()
    expression: tuple = ()
    model_uri: str = ""

    def __post_init__(self):
        for k in ("shape", "color", "expression"):
            object.__setattr__(self, k, _coeffs(getattr(self, k), f"momo.{k}"))
        object.__setattr__(self, "model_uri", str(self.model_uri))

    @staticmethod
    def empty():
        return MoMoInstance()

    def with_number_of_coefficients(self, n_shape, n_color, n_expression=0):
        def fit(t, n):
            return tuple(t[:n]) + (0.0,) * max(0, n - len(t))
        return replace(self, shape=fit(self.shape, n_shape), color=fit(self.color, n_color),
                       expression=fit(self.expression, n_expression))


@dataclass(frozen=True)
class RenderParameter(_Updatable):
    pose: Pose = field(default_factory=Pose.away_1m)
    view: ViewParameter = field(default_factory=ViewParameter.neutral)
    camera: Camera = field(default_factory=Camera.for_35mm_film)
    environment_map: SphericalHarmonicsLight = field(
        default_factory=lambda: SphericalHarmonicsLight.frontal().with_number_of_bands(2))
    directional_light: DirectionalLight = field(default_factory=DirectionalLight.off)
    momo: MoMoInstance = field(default_factory=MoMoInstance.empty)
    image_size: ImageSize = field(default_factory=lambda: ImageSize(720, 480))
    color_transform: ColorTransform = field(default_factory=ColorTransform.neutral)

    @staticmethod
    def default():
        return RenderParameter()

    @staticmethod
    def default_square():
        """Pose 1 m away, f = 7.5 on a 2×2 sensor (1920 px at 512²), frontal SH light, 512×512."""
        return RenderParameter(camera=Camera(7.5, (0.0, 0.0), (2.0, 2.0), 10.0, 1e6, False),
                               image_size=ImageSize(512, 512))

    def with_pose(self, pose):
        return replace(self, pose=pose)

    def with_view(self, view):
        return replace(self, view=view)

    def with_camera(self, camera):
        return replace(self, camera=camera)

    def with_environment_map(self, env):
        return replace(self, environment_map=env)

    def with_directional_light(self, light):
        return replace(self, directional_light=light)

    def with_momo(self, momo):
        return replace(self, momo=momo)

    def albedo_view(self) -> "RenderParameter":
        """The tutorial's "no light and colour" view: ambient white SH light (radiance = albedo
        under the local model) and the neutral colour transform; pose, camera and
        coefficients unchanged. Render it with a *local* renderer to see the albedo alone
        (a PRT renderer would still darken occluded vertices)."""
        return self.with_environment_map(SphericalHarmonicsLight.ambient_white()).with_color_transform(
            ColorTransform.neutral())

    def with_color_transform(self, ct):
        return replace(self, color_transform=ct)

    def with_image_size(self, size, height=None):
        """Replace only the image size (the view is resampled, nothing rescaled)."""
        if height is not None:
            size = ImageSize(size, height)
        return replace(self, image_size=size)

    def for_image_size(self, width, height):
        """Change the image size keeping the pixel scale: the sensor grows or shrinks."""
        W, H = self.image_size.width, self.image_size.height
        sx, sy = self.camera.sensor_size
        cam = replace(self.camera, sensor_size=(sx * width / W, sy * height / H))
        return replace(self, camera=cam, image_size=ImageSize(width, height))

    def fit_to_image_size(self, width, height):
        """Scale the image into (width, height) keeping its aspect, then extend the sensor."""
        W, H = self.image_size.width, self.image_size.height
        s = min(width / W, height / H)
        scaled = replace(self, image_size=ImageSize(int(W * s), int(H * s)))
        return scaled.for_image_size(width, height)
