"""Things no face model explains, painted over a target image for the occlusion experiments:
dark glasses, strands of hair over the forehead, a hand on the cheek.

Each painter takes an image (H, W, 3|4) float in [0, 1] (row 0 = top, pixel centres at integer
coordinates) and the target's landmarks {name: (x, y)} in pixels (the built-in face's and
BFM's names), and returns a new image; the occluder's shape follows the landmarks, so it sits on
the face whatever the pose. Edges are anti-aliased over about a pixel.
"""
from __future__ import annotations

import numpy as np

GLASSES_RGB = (0.06, 0.06, 0.08)
HAIR_RGB = (0.24, 0.15, 0.08)
HAND_RGB = (0.86, 0.63, 0.52)


def _grid(img):
    H, W = img.shape[:2]
    y, x = np.mgrid[0:H, 0:W]
    return x.astype(np.float64), y.astype(np.float64)


def _over(img, alpha, rgb):
    out = np.array(img, np.float64, copy=True)
    a = np.clip(alpha, 0.0, 1.0)[..., None]
    out[..., :3] = out[..., :3] * (1 - a) + a * np.asarray(rgb, np.float64)
    return out


def _ellipse(x, y, c, axes, angle=0.0):
    """Coverage (H, W) of an ellipse centred at ``c`` with semi-axes ``axes`` (px) turned by ``angle``."""
    ca, sa = np.cos(angle), np.sin(angle)
    u, v = (x - c[0]) * ca + (y - c[1]) * sa, -(x - c[0]) * sa + (y - c[1]) * ca
    r = np.sqrt((u / axes[0]) ** 2 + (v / axes[1]) ** 2)
    return np.clip((1.0 - r) * min(axes) + 0.5, 0.0, 1.0)


def _segment(x, y, a, b, width):
    """Coverage (H, W) of a line from ``a`` to ``b`` of ``width`` px."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = b - a
    t = np.clip(((x - a[0]) * d[0] + (y - a[1]) * d[1]) / max(float(d @ d), 1e-12), 0.0, 1.0)
    dist = np.hypot(x - a[0] - t * d[0], y - a[1] - t * d[1])
    return np.clip(width / 2 - dist + 0.5, 0.0, 1.0)


def _eyes(at):
    out = []
    for side in ("right", "left"):
        o, i = np.asarray(at[f"{side}.eye.corner_outer"]), np.asarray(at[f"{side}.eye.corner_inner"])
        out.append(((o + i) / 2, float(np.hypot(*(o - i)))))
    return out


def dark_glasses(img, at):
    """Two dark lenses over the eyes (semi-axes 0.95 × and 0.7 × the eye's width), a bridge and
    the temples."""
    x, y = _grid(img)
    (cr, wr), (cl, wl) = _eyes(at)
    w = (wr + wl) / 2
    axis = cl - cr
    angle = float(np.arctan2(axis[1], axis[0]))
    alpha = np.maximum(_ellipse(x, y, cr, (0.95 * w, 0.7 * w), angle), _ellipse(x, y, cl, (0.95 * w, 0.7 * w), angle))
    u = axis / np.hypot(*axis)
    alpha = np.maximum(alpha, _segment(x, y, cr + 0.9 * w * u, cl - 0.9 * w * u, 0.15 * w))
    alpha = np.maximum(alpha, _segment(x, y, cr - 0.95 * w * u, cr - 1.9 * w * u, 0.15 * w))
    alpha = np.maximum(alpha, _segment(x, y, cl + 0.95 * w * u, cl + 1.9 * w * u, 0.15 * w))
    return _over(img, alpha, GLASSES_RGB)


def hair_strands(img, at, strands: int = 6):
    """``strands`` wavy dark strands over the forehead, from above the hairline to just above
    the eyebrows, spread across the brows' width."""
    x, y = _grid(img)
    brows = np.array([at[n] for n in ("right.eyebrow.bend.upper", "right.eyebrow.inner_upper",
                                      "left.eyebrow.inner_upper", "left.eyebrow.bend.upper")], np.float64)
    top = np.asarray(at["center.front.trichion"], np.float64)
    brow_y = brows[:, 1].min()
    span = brows[:, 0].max() - brows[:, 0].min()
    height = brow_y - top[1]
    alpha = np.zeros(x.shape)
    for k in range(strands):
        x0 = brows[:, 0].min() + span * (k + 0.5) / strands
        pts = [(x0 + 0.06 * span * np.sin(2.5 * t + k) + 0.1 * span * t, top[1] - 0.3 * height + t * 1.2 * height)
               for t in np.linspace(0.0, 1.0, 9)]
        for a, b in zip(pts[:-1], pts[1:]):
            alpha = np.maximum(alpha, _segment(x, y, a, b, max(0.05 * span, 1.5)))
    return _over(img, alpha, HAIR_RGB)


def hand_on_cheek(img, at):
    """A skin-coloured hand over the right cheek: a palm between the eye's outer corner and the
    mouth's corner, pushed outwards, and four fingers towards the ear, shaded across."""
    x, y = _grid(img)
    eye, mouth = np.asarray(at["right.eye.corner_outer"], np.float64), np.asarray(at["right.lips.corner"], np.float64)
    (cr, w), _ = _eyes(at)
    nose = np.asarray(at["center.nose.tip"], np.float64)
    out = (eye + mouth) / 2 - nose
    out = out / max(np.hypot(*out), 1e-9)
    c = (eye + mouth) / 2 + 0.4 * w * out
    alpha = _ellipse(x, y, c, (0.9 * w, 1.2 * w), float(np.arctan2(out[1], out[0])))
    for k in range(4):
        base = c + (k - 1.5) * 0.45 * w * np.array([-out[1], out[0]])
        alpha = np.maximum(alpha, _segment(x, y, base, base + 1.6 * w * out, 0.38 * w))
    shade = 0.8 + 0.2 * np.clip(((x - c[0]) * -out[0] + (y - c[1]) * -out[1]) / (2 * w) + 0.5, 0, 1)
    img2 = _over(img, alpha, (0, 0, 0))
    img2[..., :3] += alpha[..., None] * np.asarray(HAND_RGB) * shade[..., None]
    return img2


OCCLUDERS = {"glasses": dark_glasses, "hair": hair_strands, "hand": hand_on_cheek}


__all__ = ["OCCLUDERS", "dark_glasses", "hair_strands", "hand_on_cheek"]
