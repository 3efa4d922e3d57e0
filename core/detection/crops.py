"""Image preparation for the detector: any input as float RGB, and rotated square crops.

Coordinates here are *continuous* pixel coordinates: x right, y down, the image spans
[0, W] × [0, H] and pixel i covers [i, i+1] (centre i + 0.5) — MediaPipe's normalised
coordinates times the image size. TLMS files sample pixel i at coordinate i, so a TLMS
coordinate is a continuous one minus 0.5 (done where landmarks leave the detector).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import MomoError


class ImageInputError(MomoError):
    pass


def as_rgb(image, source: str = "image") -> np.ndarray:
    """(H, W, 3) float32 in [0, 1] from greyscale (H, W) / (H, W, 1), grey+alpha, RGB or RGBA,
    integer (8/16-bit, scaled by the dtype's maximum) or float ([0, 1]). Alpha is dropped."""
    a = np.asarray(image)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[2] not in (1, 2, 3, 4) or a.shape[0] < 8 or a.shape[1] < 8:
        raise ImageInputError(f"{source}: expected an image (H, W[, 1–4 channels]) of at least 8×8 pixels, "
                              f"got shape {a.shape}")
    if np.issubdtype(a.dtype, np.integer):
        a = a.astype(np.float32) / float(np.iinfo(a.dtype).max)
    else:
        a = np.nan_to_num(a.astype(np.float32, copy=False))
    c = a.shape[2]
    if c in (1, 2):
        a = np.repeat(a[..., :1], 3, axis=2)
    else:
        a = a[..., :3]
    return np.clip(a, 0.0, 1.0)


@dataclass(frozen=True)
class Rect:
    """A rotated rectangle in continuous pixel coordinates: centre, size (px) and rotation
    (radians, the rectangle's x axis is (cos r, sin r) in the image, i.e. clockwise on screen)."""
    cx: float
    cy: float
    width: float
    height: float
    rotation: float = 0.0

    def crop_to_image(self, out_w: int, out_h: int) -> np.ndarray:
        """2×3 affine map from continuous crop coordinates (out_w × out_h) to the image."""
        c, s = np.cos(self.rotation), np.sin(self.rotation)
        sx, sy = self.width / out_w, self.height / out_h
        return np.array([[c * sx, -s * sy, self.cx - c * self.width / 2 + s * self.height / 2],
                         [s * sx, c * sy, self.cy - s * self.width / 2 - c * self.height / 2]])

    def scaled(self, factor: float, square_long: bool = True) -> "Rect":
        w, h = self.width * factor, self.height * factor
        if square_long:
            w = h = max(w, h)
        return Rect(self.cx, self.cy, w, h, self.rotation)


def warp(rgb: np.ndarray, A: np.ndarray, out_w: int, out_h: int, border: str = "zero") -> np.ndarray:
    """Sample ``rgb`` (H, W, C) bilinearly at A·(u+½, v+½) for every output pixel (u, v).

    Where a crop pixel covers more than ~2 source pixels, the source region is box-filtered
    down first (integer factor), so a 4000-px photo is not aliased into a 128-px input.
    ``border``: "zero" (black outside, as MediaPipe's letterbox) or "replicate" (edge pixels).
    """
    A = np.asarray(A, np.float64)
    scale = np.sqrt(abs(np.linalg.det(A[:, :2])))
    k = int(scale // 2)
    if k >= 2:
        corners = A @ np.array([[0, out_w, 0, out_w], [0, 0, out_h, out_h], [1, 1, 1, 1]], np.float64)
        h, w = rgb.shape[:2]
        x0 = int(np.clip(np.floor(corners[0].min()) - 2 * k, 0, w)) // k * k
        y0 = int(np.clip(np.floor(corners[1].min()) - 2 * k, 0, h)) // k * k
        x1 = int(np.clip(np.ceil(corners[0].max()) + 2 * k, 0, w))
        y1 = int(np.clip(np.ceil(corners[1].max()) + 2 * k, 0, h))
        x1 = x0 + (x1 - x0) // k * k
        y1 = y0 + (y1 - y0) // k * k
        if x1 - x0 >= k and y1 - y0 >= k:
            sub = rgb[y0:y1, x0:x1]
            small = sub.reshape((y1 - y0) // k, k, (x1 - x0) // k, k, rgb.shape[2]).mean(axis=(1, 3))
            # small pixel j covers source [x0 + jk, x0 + (j+1)k]: continuous x_small = (x - x0)/k
            B = np.array([[1 / k, 0, -x0 / k], [0, 1 / k, -y0 / k]])
            A = B[:, :2] @ A
            A[:, 2] += B[:, 2]
            return _bilinear(small.astype(np.float32), A, out_w, out_h, border, valid=(x0, y0, x1, y1, k, rgb.shape))
    return _bilinear(rgb, A, out_w, out_h, border)


def _bilinear(rgb, A, out_w, out_h, border, valid=None):
    u, v = np.meshgrid(np.arange(out_w) + 0.5, np.arange(out_h) + 0.5)
    x = A[0, 0] * u + A[0, 1] * v + A[0, 2] - 0.5       # index space: pixel i centred at i
    y = A[1, 0] * u + A[1, 1] * v + A[1, 2] - 0.5
    h, w = rgb.shape[:2]
    inside = None
    if border == "zero":
        if valid is None:
            inside = (x > -1) & (x < w) & (y > -1) & (y < h)
        else:   # outside the *original* image, not merely outside the cropped region
            x0, y0, _, _, k, shape = valid
            X, Y = (x + 0.5) * k + x0, (y + 0.5) * k + y0
            inside = (X >= 0) & (X <= shape[1]) & (Y >= 0) & (Y <= shape[0])
    xf, yf = np.floor(x), np.floor(y)
    fx, fy = (x - xf)[..., None], (y - yf)[..., None]
    xi0 = np.clip(xf, 0, w - 1).astype(np.int64)
    yi0 = np.clip(yf, 0, h - 1).astype(np.int64)
    xi1 = np.clip(xf + 1, 0, w - 1).astype(np.int64)
    yi1 = np.clip(yf + 1, 0, h - 1).astype(np.int64)
    top = rgb[yi0, xi0] * (1 - fx) + rgb[yi0, xi1] * fx
    bottom = rgb[yi1, xi0] * (1 - fx) + rgb[yi1, xi1] * fx
    out = (top * (1 - fy) + bottom * fy).astype(np.float32)
    if inside is not None:
        out[~inside] = 0.0
    return out


def apply(A: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map (N, 2) continuous crop coordinates to image coordinates."""
    P = np.asarray(points, np.float64)[:, :2]
    return P @ np.asarray(A)[:, :2].T + np.asarray(A)[:, 2]


__all__ = ["ImageInputError", "Rect", "as_rgb", "warp", "apply"]
