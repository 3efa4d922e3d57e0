"""Fitting a large photo on a small crop around the face, with results for the whole photo.

A phone photo is 4000×3000 px; the fitter works at ~128–256 px. :class:`PhotoCrop` is the
map between the photo and the fitting image: the fitting image's pixel (j, i) shows the
photo at window coordinates (x0 + j/s, y0 + i/s) — both in TLMS/window convention, pixel i
sampled at coordinate i — where ``s`` ≤ 1 is the scale (fitting pixels per photo pixel).

Render parameters move between the two exactly: only the camera changes. In window
coordinates a camera maps the direction (u, v) = (x_e, y_e)/(−z_e) to
x_w = W/2·(1 + ppx) + f·W/Sx·u and y_w = H/2·(1 − ppy) − f·H/Sy·v, so the photo's camera keeps
the focal length, divides the focal length in pixels by s (the sensor grows by W_photo·s/W)
and moves the principal point to the crop's place. Pose, light and coefficients are the same.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ...detection.crops import warp
from ...errors import MomoError
from ...files.landmarks import TLMSLandmark
from ...render.params import ImageSize, RenderParameter

CROP_SIDE = 2.2       # the crop's side in units of the landmarks' larger extent


@dataclass(frozen=True)
class PhotoCrop:
    x0: float                 # photo window coordinates of the fitting image's pixel (0, 0)
    y0: float
    scale: float              # fitting pixels per photo pixel (≤ 1: a reduction)
    width: int                # the fitting image's size
    height: int
    photo_width: int
    photo_height: int

    @staticmethod
    def around_landmarks(points, photo_width: int, photo_height: int, fit_size: int) -> "PhotoCrop":
        """A square crop around the face that the landmarks (N, 2) mark, scaled to at most
        ``fit_size`` px: its side is 2.2× the landmarks' larger extent (the landmarks span eyes
        to chin; the head with its outline needs about twice that), kept inside the photo where
        the photo is large enough."""
        P = np.asarray(points, np.float64).reshape(-1, 2)
        if len(P) < 2:
            raise MomoError("cropping a photo around the face needs at least two landmarks")
        lo, hi = P.min(0), P.max(0)
        extent = float(max(hi - lo))
        side = max(CROP_SIDE * extent, 16.0)
        side = min(side, float(max(photo_width, photo_height)))
        centre = (lo + hi) / 2
        x0, y0 = centre - side / 2
        # inside the photo where it fits (the face near an edge: the crop shifts, not shrinks)
        x0 = float(np.clip(x0, 0.0, max(photo_width - side, 0.0))) if side <= photo_width else x0
        y0 = float(np.clip(y0, 0.0, max(photo_height - side, 0.0))) if side <= photo_height else y0
        if side <= fit_size:       # no scaling: whole pixels, the crop is an exact copy of the photo's
            n = max(8, int(round(side)))
            return PhotoCrop(float(round(x0)), float(round(y0)), 1.0, n, n, int(photo_width), int(photo_height))
        n = int(fit_size)
        return PhotoCrop(float(x0), float(y0), n / side, n, n, int(photo_width), int(photo_height))

    @staticmethod
    def whole(photo_width: int, photo_height: int, fit_size: int) -> "PhotoCrop":
        """The whole photo, scaled so that its longer side is ``fit_size``."""
        s = min(1.0, fit_size / max(photo_width, photo_height))
        w, h = max(8, int(round(photo_width * s))), max(8, int(round(photo_height * s)))
        return PhotoCrop(0.0, 0.0, w / photo_width, w, h, int(photo_width), int(photo_height))

    # ---- points and images

    def to_crop(self, xy):
        """Photo window coordinates (…, 2) → fitting-image window coordinates."""
        return (np.asarray(xy, np.float64) - (self.x0, self.y0)) * self.scale

    def to_photo(self, xy):
        return np.asarray(xy, np.float64) / self.scale + (self.x0, self.y0)

    def landmarks_to_crop(self, landmarks) -> tuple:
        return tuple(TLMSLandmark(l.name, tuple(float(c) for c in self.to_crop(l.point[:2])), l.visible)
                     for l in landmarks)

    def landmarks_to_photo(self, landmarks) -> tuple:
        return tuple(TLMSLandmark(l.name, tuple(float(c) for c in self.to_photo(l.point[:2])), l.visible)
                     for l in landmarks)

    def image(self, photo: np.ndarray) -> np.ndarray:
        """The fitting image (height, width, C) sampled from the photo (box-filtered, bilinear;
        outside the photo: its edge pixels)."""
        s = 1.0 / self.scale
        # warp() maps continuous output coordinates (j + ½) to continuous photo coordinates
        A = np.array([[s, 0.0, self.x0 + 0.5 - 0.5 * s], [0.0, s, self.y0 + 0.5 - 0.5 * s]])
        return warp(np.asarray(photo, np.float32), A, self.width, self.height, "replicate").astype(np.float64)

    # ---- render parameters

    def params_to_photo(self, p: RenderParameter) -> RenderParameter:
        """Render parameters of the fitting image → the same view of the whole photo."""
        return _move_camera(p, self.width, self.height, self.photo_width, self.photo_height,
                            1.0 / self.scale, (self.x0, self.y0))

    def params_to_crop(self, p: RenderParameter) -> RenderParameter:
        """Render parameters of the whole photo → the fitting image (the inverse)."""
        return _move_camera(p, self.photo_width, self.photo_height, self.width, self.height,
                            self.scale, (-self.x0 * self.scale, -self.y0 * self.scale))

    def as_dict(self) -> dict:
        return {"x0": self.x0, "y0": self.y0, "scale": self.scale, "width": self.width, "height": self.height,
                "photo_width": self.photo_width, "photo_height": self.photo_height}


def _move_camera(p, W, H, W2, H2, k, offset):
    """The camera whose window coordinates are offset + k·(p's window coordinates), W2×H2."""
    if (p.image_size.width, p.image_size.height) != (W, H):
        raise MomoError(f"render parameters are for {p.image_size.width}×{p.image_size.height}, "
                        f"the crop maps {W}×{H}")
    cam = p.camera
    sx, sy = cam.sensor_size
    ppx, ppy = cam.principal_point
    fx, fy = cam.focal_length * W / sx, cam.focal_length * H / sy      # focal lengths in pixels
    cx, cy = W / 2 * (1 + ppx), H / 2 * (1 - ppy)                       # principal point, window px
    fx2, fy2 = fx * k, fy * k
    cx2, cy2 = offset[0] + k * cx, offset[1] + k * cy
    cam2 = replace(cam, sensor_size=(cam.focal_length * W2 / fx2, cam.focal_length * H2 / fy2),
                   principal_point=(2 * cx2 / W2 - 1, 1 - 2 * cy2 / H2))
    return replace(p, camera=cam2, image_size=ImageSize(W2, H2))


__all__ = ["PhotoCrop"]
