"""The built-in synthetic face model (the embedded default; BFM 2017 cannot ship).

Geometry
--------
A procedural face mask on a regular (θ, φ) grid — azimuth around the vertical
axis and elevation — mapped onto an ellipsoid and displaced along its normal by a
sum of smooth features: brow ridge, eye sockets with eyeballs, a nose with a steep
underside and nostril wings, philtrum, lips with a mouth line, chin, cheeks. Units
are mm; the face looks along +z like BFM (nose tip at z ≈ 116), +y is up and +x is
the subject's left. Triangles are counter-clockwise seen from outside. The four
levels share one parametrisation (same topology family):

=========  ============  =========
level      grid (θ × φ)  vertices
=========  ============  =========
low        40 × 38       1,520
medium     80 × 76       6,080
high       160 × 152     24,320
bfm-sized  240 × 222     53,280
=========  ============  =========

(``bfm-sized``: BFM 2017's vertex count, for speed measurements — bench/mesh_size.py.)

Models
------
* Shape: displacement fields from the features' parameters (nose length/width/
  height, jaw, chin, eye depth and position, brow, cheeks, lips, face width/
  height/depth, …; central finite differences times a standard deviation) plus
  smooth generic normal displacements; PCA (SVD) of these fields gives orthonormal
  modes with decreasing variances. 60 modes are kept.
* Colour (true albedo, in the photo's values as the fit compares them), with skin tones: three skin-tone modes
  first — the Monk-scale skin-tone model of :mod:`core.model.skin_tones` (mean 0.68, 0.57, 0.50;
  σ 0.57, 0.085, 0.043), every MST swatch within 2σ on the cheeks — times the mean albedo's own
  pattern, so the mean scaled per channel stays in the first three modes (the chain's
  albedo–light move is exact); then redness, brow, lip and iris fields and smooth random
  blotches with their part in the skin tones' span removed, diagonalised; 40 modes.
  That is ``skin_tones=True`` (``synth --skin-tones``); the default is still the model with a
  7.5 % brightness mode, warmth and olive around 0.66, 0.47, 0.38, which puts the lightest and
  darkest skins 9–13σ away (docs/models.md: what keeps the skin tones from being the default).
* Expression (BFM 2017 layout, same mesh): 8 modes with meanings — smile, lip corners down,
  jaw drop (the lips part), lip pucker, brow raise, frown, eye squint, cheek puff — made
  orthonormal in that order; mean 0 (the shape mean is the neutral face).
* ``face.h5`` carries, like a scan under diffuse light, the ambient occlusion of the
  mean shape multiplied into its colours (then re-PCA'd); ``face_deluminated.h5``
  has the true albedo. This is BFM 2017 and its "no self-shadowing" variant.

Everything is deterministic for a given ``seed``.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, replace

import numpy as np

from .errors import MomoError
from .files.model_io import write_model
from .render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from .render.renderer import MoMoRenderer
from .model.mesh import vertex_normals
from .model.morphable import Landmark, MorphableModel, PCAModel
from .model.albedo_span import principal_modes
from .model.skin_tones import skin_tone_modes

SKIN_ALBEDO, SKIN_AXES, SKIN_VARIANCES = skin_tone_modes()
LUMA = np.array([0.2126, 0.7152, 0.0722])     # Rec. 709 luminance weights

LEVELS = {"low": (40, 38), "medium": (80, 76), "high": (160, 152), "bfm-sized": (240, 222)}
THETA_MAX = 1.62          # ±93° of azimuth
PHI_RANGE = (-1.22, 1.02)  # elevation: under the chin … top of the forehead
AXES = (76.0, 108.0, 88.0)  # ellipsoid semi-axes (mm)
N_SHAPE_MODES = 60
N_COLOR_MODES = 40
SHAPE_NOISE_VARIANCE = 0.01   # mm²
COLOR_NOISE_VARIANCE = 1e-6

# Mean feature parameters (mm unless stated) and the standard deviation of each
# parameter that becomes a shape-mode field.
PARAMS = {
    "face_w": (1.0, 0.045), "face_h": (1.0, 0.04), "face_d": (1.0, 0.04), "jaw": (0.16, 0.05),
    "brow_h": (9.0, 2.0), "brow_y": (44.0, 2.5), "brow_x": (28.0, 2.5), "glabella": (3.5, 1.2),
    "eye_x": (33.0, 2.0), "eye_y": (30.0, 2.0), "socket_depth": (19.0, 2.5), "socket_sx": (15.0, 1.5),
    "eyeball": (5.0, 1.0),
    "nose_h": (28.0, 3.5), "nose_w": (10.0, 1.6), "bridge_w": (6.0, 1.0), "bridge_h": (5.0, 1.5),
    "nose_top": (36.0, 3.0), "nose_tip_y": (-2.0, 2.5), "nose_drop": (8.0, 1.5),
    "nostril_x": (14.0, 1.5), "nostril_y": (-9.0, 1.0), "nostril_h": (9.0, 2.0), "alar_crease": (3.0, 0.8),
    "philtrum": (1.8, 0.6), "mouth_y": (-33.0, 2.5), "mouth_w": (14.0, 1.8), "lip_h": (5.5, 1.3),
    "mouth_gap": (4.0, 1.0), "chin_y": (-68.0, 3.0), "chin_h": (9.0, 2.5), "chin_s": (14.0, 2.0),
    "cheek_x": (44.0, 3.0), "cheek_y": (-2.0, 3.0), "cheek_h": (6.0, 2.0),
}


@dataclass(frozen=True)
class SyntheticFace:
    face: MorphableModel          # colours with baked-in ambient occlusion (like BFM 2017)
    deluminated: MorphableModel   # true albedo (like BFM 2017's no-self-shadowing model)
    ambient: np.ndarray           # ambient occlusion of the mean shape, (N,) in [0, 1]
    level: str
    seed: int


def _sstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _g(X, Y, cx, cy, sx, sy):
    return np.exp(-0.5 * (((X - cx) / sx) ** 2 + ((Y - cy) / sy) ** 2))


def grid(level: str):
    """Grid angles (θ, φ) per vertex, the regular triangulation, and the grid shape."""
    if level not in LEVELS:
        raise MomoError(f"unknown level '{level}' (choose from {', '.join(LEVELS)})")
    n_t, n_p = LEVELS[level]
    t = np.linspace(-1.0, 1.0, n_t)
    s = np.linspace(-1.0, 1.0, n_p)
    # denser sampling in the middle of the face
    theta = THETA_MAX * (0.55 * t + 0.45 * t ** 3)
    c = 0.5 * (PHI_RANGE[0] + PHI_RANGE[1])
    h = 0.5 * (PHI_RANGE[1] - PHI_RANGE[0])
    phi = c + h * (0.7 * s + 0.3 * s ** 3)
    TH, PH = np.meshgrid(theta, phi)  # rows: φ (bottom → top), columns: θ (right → left)
    i, j = np.meshgrid(np.arange(n_p - 1), np.arange(n_t - 1), indexing="ij")
    a = (i * n_t + j).ravel()
    b, cc, d = a + 1, a + n_t, a + n_t + 1
    tris = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, cc], 1)])
    return TH.ravel(), PH.ravel(), tris, (n_p, n_t)


def _base(theta, phi):
    ax, ay, az = AXES
    cp = np.cos(phi)
    p0 = np.stack([ax * cp * np.sin(theta), ay * np.sin(phi), az * cp * np.cos(theta)], 1)
    n0 = p0 / np.array([ax * ax, ay * ay, az * az])
    n0 /= np.linalg.norm(n0, axis=1, keepdims=True)
    front = _sstep((cp * np.cos(theta)) / 0.35)
    return p0, n0, front


def _height(X, Y, P):
    h = np.zeros_like(X)
    for sgn in (-1.0, 1.0):
        h += P["brow_h"] * _g(X, Y, sgn * P["brow_x"], P["brow_y"], 20.0, 6.0)
        h -= P["socket_depth"] * _g(X, Y, sgn * P["eye_x"], P["eye_y"], P["socket_sx"], 10.0)
        h += P["eyeball"] * _g(X, Y, sgn * P["eye_x"], P["eye_y"] - 1.0, 9.0, 6.5)
        h += P["nostril_h"] * _g(X, Y, sgn * P["nostril_x"], P["nostril_y"], 5.5, 5.0)
        h -= P["alar_crease"] * _g(X, Y, sgn * (P["nostril_x"] + 6.0), P["nostril_y"] + 1.0, 2.5, 5.0)
        h += P["cheek_h"] * _g(X, Y, sgn * P["cheek_x"], P["cheek_y"], 17.0, 15.0)
        h += 3.0 * _g(X, Y, sgn * 50.0, 12.0, 12.0, 8.0)      # cheekbones
        h -= 4.0 * _g(X, Y, sgn * 62.0, 32.0, 10.0, 16.0)     # temples
    h += P["glabella"] * _g(X, Y, 0.0, P["brow_y"] - 4.0, 9.0, 7.0)
    # nose: a ridge rising from the bridge to the tip, then a steep underside
    length = max(P["nose_top"] - P["nose_tip_y"], 1.0)
    t = np.clip((P["nose_top"] - Y) / length, 0.0, 1.0)
    upper = _sstep((P["nose_top"] + 8.0 - Y) / 12.0)
    lower = 1.0 - _sstep((P["nose_tip_y"] - Y) / P["nose_drop"])
    prof = P["bridge_h"] + (P["nose_h"] - P["bridge_h"]) * t ** 1.5
    width = P["bridge_w"] + (P["nose_w"] - P["bridge_w"]) * t
    h += prof * upper * lower * np.exp(-0.5 * (X / width) ** 2)
    # mouth region
    my, mw = P["mouth_y"], P["mouth_w"]
    h += 7.0 * _g(X, Y, 0.0, my + 2.0, 26.0, 16.0)
    h += P["lip_h"] * _g(X, Y, 0.0, my + 3.5, mw, 3.0)
    h += 1.1 * P["lip_h"] * _g(X, Y, 0.0, my - 4.5, 0.85 * mw, 3.6)
    h -= P["mouth_gap"] * _g(X, Y, 0.0, my, 1.05 * mw, 1.1)
    h -= P["philtrum"] * _g(X, Y, 0.0, my + 10.0, 2.2, 4.5)
    h -= 2.5 * _g(X, Y, 0.0, my - 12.0, 16.0, 3.0)           # mentolabial sulcus
    h += P["chin_h"] * _g(X, Y, 0.0, P["chin_y"], P["chin_s"], 9.0)
    return h


def face_points(theta, phi, P) -> np.ndarray:
    """Vertex positions (N, 3) in mm for feature parameters ``P``."""
    p0, n0, front = _base(theta, phi)
    h = _height(p0[:, 0], p0[:, 1], P) * front
    p = p0 + h[:, None] * n0
    p[:, 0] *= 1.0 - P["jaw"] * _sstep((-10.0 - p[:, 1]) / 90.0)
    p *= np.array([P["face_w"], P["face_h"], P["face_d"]])
    return p


def _mean_params():
    return {k: v[0] for k, v in PARAMS.items()}


def _pca(fields: np.ndarray, n_keep: int):
    """Orthonormal modes and variances of the covariance Σ fᵢfᵢᵀ of the field columns."""
    U, s, _ = np.linalg.svd(fields, full_matrices=False)
    U, var = U[:, :n_keep], s[:n_keep] ** 2
    # deterministic signs: the largest-magnitude entry of each mode is positive
    sign = np.sign(U[np.argmax(np.abs(U), axis=0), np.arange(U.shape[1])])
    sign[sign == 0] = 1.0
    return U * sign, var


def shape_fields(theta, phi, rng) -> np.ndarray:
    """Displacement fields (3N, F): semantic parameter derivatives + generic smooth fields."""
    P0 = _mean_params()
    cols = []
    for name, (mean, std) in PARAMS.items():
        d = 1e-3 * max(abs(mean), 1.0)
        Pp, Pm = dict(P0), dict(P0)
        Pp[name], Pm[name] = mean + d, mean - d
        cols.append((face_points(theta, phi, Pp) - face_points(theta, phi, Pm)).ravel() * (std / (2 * d)))
    _, n0, front = _base(theta, phi)
    u = theta / THETA_MAX
    v = (phi - PHI_RANGE[0]) / (PHI_RANGE[1] - PHI_RANGE[0])
    for a in range(6):
        for b in range(6):
            amp = 1.6 / (1.0 + a + b) ** 1.2 * abs(1.0 + 0.3 * rng.standard_normal())
            f = np.cos(np.pi * a * (u + 1) / 2) * np.cos(np.pi * b * v) * (0.3 + 0.7 * front)
            cols.append((amp * f[:, None] * n0).ravel())
    return np.stack(cols, 1)


# The expression modes, in this order (Gram–Schmidt keeps their meaning: mode k is field k
# less its overlap with the earlier ones). Amplitudes are the ±1σ displacements (mm) of the
# moving parts; ±3σ gives a strong but plausible expression.
EXPRESSION_NAMES = ("smile", "lip corners down", "jaw drop", "lip pucker", "brow raise", "frown",
                    "eye squint", "cheek puff")
EXPRESSION_NOISE_VARIANCE = 0.01   # mm²


def expression_fields(theta, phi) -> np.ndarray:
    """Displacement fields (3N, 8) of the expressions in ``EXPRESSION_NAMES`` at +1σ (mm).

    Built on the frontal-plane coordinates (X, Y) of the base surface: x outward from the
    midline is ``s·X`` with s = sign(X); displacements in x, y and along the surface normal."""
    P = _mean_params()
    p0, n0, front = _base(theta, phi)
    X, Y = p0[:, 0], p0[:, 1]
    s = np.sign(X)
    my, mw = P["mouth_y"], P["mouth_w"]
    corner = sum(_g(X, Y, k * 1.75 * mw, my, 9.0, 7.0) for k in (-1, 1))
    mouth = _g(X, Y, 0.0, my, 1.6 * mw, 8.0)
    below = _sstep((my - 1.0 - Y) / 6.0) * (1.0 - _sstep((P["chin_y"] - 25.0 - Y) / 15.0))   # lower lip … chin
    cheeks = sum(_g(X, Y, k * 34.0, my + 16.0, 13.0, 11.0) for k in (-1, 1))
    brows = sum(_g(X, Y, k * P["brow_x"], P["brow_y"] + 3.0, 18.0, 9.0) for k in (-1, 1))
    inner = sum(_g(X, Y, k * 13.0, P["brow_y"], 8.0, 7.0) for k in (-1, 1))
    lids = sum(_g(X, Y, k * P["eye_x"], P["eye_y"] - 6.0, 11.0, 4.0) for k in (-1, 1))
    zero = np.zeros_like(X)

    def field(dx, dy, dn):
        d = np.stack([dx, dy, zero], 1) + dn[:, None] * n0
        return (d * front[:, None]).ravel()

    cols = [
        field(2.5 * s * corner, 3.0 * corner + 1.2 * cheeks, 1.5 * cheeks - 0.8 * corner),    # smile
        field(0.8 * s * corner, -2.5 * corner, -0.3 * corner),                                # lip corners down
        field(zero, -4.0 * below - 0.8 * mouth * (Y < my), -1.0 * below),                    # jaw drop, lips part
        field(-2.0 * s * mouth * np.abs(X) / (1.6 * mw + np.abs(X)), zero, 3.5 * mouth),       # pucker
        field(zero, 3.5 * brows, 0.5 * brows),                                                # brow raise
        field(-1.0 * s * inner, -1.8 * inner, 0.6 * inner),                                   # frown
        field(zero, 1.8 * lids, 0.6 * lids + 0.6 * cheeks),                                   # eye squint
        field(0.8 * s * cheeks, zero, 4.0 * cheeks),                                          # cheek puff
    ]
    return np.stack(cols, 1)


def expression_model(theta, phi) -> PCAModel:
    """The expression sub-model: the fields of ``expression_fields`` made orthonormal in their
    order (QR), variances = the squared lengths of what each adds; mean 0 (neutral)."""
    F = expression_fields(theta, phi)
    Q, R = np.linalg.qr(F)
    sign = np.sign(np.diag(R))
    sign[sign == 0] = 1.0
    Q, std = Q * sign, np.abs(np.diag(R))
    return PCAModel(np.zeros(F.shape[0]), Q, std ** 2, EXPRESSION_NOISE_VARIANCE)


def _albedo_masks(X, Y, P):
    m = {}
    m["lips"] = np.maximum(_g(X, Y, 0.0, P["mouth_y"] + 3.0, 0.9 * P["mouth_w"], 3.0),
                           _g(X, Y, 0.0, P["mouth_y"] - 4.5, 0.8 * P["mouth_w"], 3.5))
    m["brows"] = sum(_g(X, Y, s * (P["brow_x"] + 2.0), P["brow_y"] + 3.0, 15.0, 3.2) for s in (-1, 1))
    m["cheeks"] = sum(_g(X, Y, s * P["cheek_x"], P["cheek_y"] + 2.0, 14.0, 12.0) for s in (-1, 1))
    m["sclera"] = sum(_g(X, Y, s * P["eye_x"], P["eye_y"] - 1.0, 8.0, 4.0) for s in (-1, 1))
    m["iris"] = sum(_g(X, Y, s * P["eye_x"], P["eye_y"] - 1.0, 3.0, 3.0) for s in (-1, 1))
    m["nose"] = _g(X, Y, 0.0, P["nose_tip_y"] + 2.0, 9.0, 8.0)
    return m


def mean_albedo(theta, phi, skin_tones: bool = False) -> np.ndarray:
    """(N, 3) the mean albedo: a skin colour (the skin-tone model's mean, or with ``skin_tones``
    off (the default) 0.66, 0.47, 0.38) with redder cheeks, lips, brows, sclera and irises."""
    P = _mean_params()
    p0, _, _ = _base(theta, phi)
    X, Y = p0[:, 0], p0[:, 1]
    m = _albedo_masks(X, Y, P)
    c = np.tile(SKIN_ALBEDO if skin_tones else np.array([0.66, 0.47, 0.38]), (len(X), 1))

    def blend(c, target, w):
        w = np.clip(w, 0.0, 1.0)[:, None]
        return c * (1 - w) + np.asarray(target) * w

    c = c + 0.05 * m["cheeks"][:, None] * np.array([1.0, -0.4, -0.3])
    c = blend(c, [0.56, 0.27, 0.25], m["lips"])
    c = blend(c, [0.22, 0.15, 0.11], 0.85 * m["brows"])
    c = blend(c, [0.76, 0.72, 0.68], m["sclera"])
    c = blend(c, [0.24, 0.15, 0.09], m["iris"])
    return c


def skin_tone_fields(mean) -> list:
    """The three skin-tone modes (:mod:`core.model.skin_tones`: the Monk scale in the hue of
    measured facial skin) as fields (3N,): axis × σ times the mean albedo's own pattern per channel
    (mean / skin colour: 1 on the skin; lips, brows, sclera and irises scale with it). So every
    albedo scaled per channel stays in the span — the chain's albedo–light move is exact
    (:class:`core.fitting.mcmc.proposals.AlbedoRidge`)."""
    pattern = mean / SKIN_ALBEDO
    return [(pattern * (SKIN_AXES[:, k] * np.sqrt(SKIN_VARIANCES[k]))).ravel() for k in range(3)]


def color_fields(theta, phi, mean, rng, skin_tones: bool = False):
    """Albedo fields (3N, F): the skin tones, redness, brows, lips, irises, smooth blotches. With
    ``skin_tones`` the skin tones are :func:`skin_tone_fields`, returned apart as the leading
    (3N, 3): ``(leading, rest)``; off (the default), the brightness, warmth and olive fields."""
    P = _mean_params()
    p0, _, front = _base(theta, phi)
    X, Y = p0[:, 0], p0[:, 1]
    m = _albedo_masks(X, Y, P)
    one = np.ones(len(X))
    features = [
        np.outer(m["cheeks"] + m["nose"] + m["lips"], [0.04, -0.02, -0.015]),   # redness
        np.outer(m["brows"], [-0.06, -0.045, -0.035]),            # brow darkness
        np.outer(m["lips"], [0.04, -0.02, -0.01]),                # lip colour
        np.outer(m["lips"], [-0.03, -0.03, -0.03]),               # lip darkness
        np.outer(m["iris"], [-0.04, -0.02, 0.02]),                # iris colour
    ]
    blotches = []
    for _ in range(N_COLOR_MODES - len(features) - 3):
        cx, cy = rng.uniform(-60, 60), rng.uniform(-80, 80)
        s = rng.uniform(6.0, 25.0)
        # mostly skin-like luminance/red variation, a little hue noise
        direction = 0.016 * rng.standard_normal() * np.array([1.0, 0.75, 0.65]) + 0.005 * rng.standard_normal(3)
        blotches.append(np.outer(_g(X, Y, cx, cy, s, s) * front, direction))
    if skin_tones:
        return np.stack(skin_tone_fields(mean), 1), np.stack([c.ravel() for c in features + blotches], 1)
    old_tones = [0.075 * mean,                                    # skin tone (brightness)
                 np.outer(one, [0.025, 0.0, -0.025]),             # warmth
                 np.outer(one, [0.008, 0.016, -0.01])]            # olive
    cols = old_tones[:2] + features + old_tones[2:] + blotches
    return np.stack([c.ravel() for c in cols], 1)


LANDMARK_SPEC = {
    # name: (x, y) in the frontal plane of the base surface, as a function of P
    "center.nose.tip": lambda P: (0.0, P["nose_tip_y"]),
    "center.nose.attachement_to_philtrum": lambda P: (0.0, P["nose_tip_y"] - P["nose_drop"] - 1.5),
    "center.lips.upper.outer": lambda P: (0.0, P["mouth_y"] + 6.0),
    "center.lips.upper.inner": lambda P: (0.0, P["mouth_y"] + 0.9),
    "center.lips.lower.inner": lambda P: (0.0, P["mouth_y"] - 0.9),
    "center.lips.lower.outer": lambda P: (0.0, P["mouth_y"] - 8.0),
    "center.chin.tip": lambda P: (0.0, P["chin_y"]),
    "center.front.trichion": lambda P: (0.0, 86.0),
}
_SIDED = {
    "eye.corner_outer": lambda P: (P["eye_x"] + 13.0, P["eye_y"] + 1.0),
    "eye.corner_inner": lambda P: (P["eye_x"] - 12.0, P["eye_y"]),
    "eye.top": lambda P: (P["eye_x"], P["eye_y"] + 5.5),
    "eye.bottom": lambda P: (P["eye_x"], P["eye_y"] - 5.0),
    "eye.pupil.center": lambda P: (P["eye_x"], P["eye_y"] - 1.0),
    "eyebrow.bend.upper": lambda P: (P["brow_x"] + 8.0, P["brow_y"] + 4.0),
    "eyebrow.bend.lower": lambda P: (P["brow_x"] + 8.0, P["brow_y"] - 1.0),
    "eyebrow.inner_upper": lambda P: (13.0, P["brow_y"] + 2.0),
    "eyebrow.inner_lower": lambda P: (13.0, P["brow_y"] - 2.5),
    "lips.corner": lambda P: (1.75 * P["mouth_w"], P["mouth_y"]),
    "lips.philtrum_ridge": lambda P: (4.0, P["mouth_y"] + 6.5),
    "nose.wing.tip": lambda P: (P["nostril_x"] - 2.0, P["nostril_y"] - 1.0),
    "nose.wing.outer": lambda P: (P["nostril_x"] + 4.0, P["nostril_y"]),
    "nose.hole.center": lambda P: (7.0, P["nostril_y"] - 3.0),
    "nasolabial_fold.center": lambda P: (P["nostril_x"] + 12.0, P["mouth_y"] + 10.0),
    "nasolabial_fold.bottom": lambda P: (1.75 * P["mouth_w"] + 8.0, P["mouth_y"] - 6.0),
}
for _name, _f in _SIDED.items():
    # Basel convention: the subject's left is +x
    LANDMARK_SPEC["left." + _name] = (lambda f: lambda P: f(P))(_f)
    LANDMARK_SPEC["right." + _name] = (lambda f: lambda P: (-f(P)[0], f(P)[1]))(_f)


def _landmark_vertices(theta, phi):
    P = _mean_params()
    p0, _, front = _base(theta, phi)
    candidates = np.flatnonzero(front > 0.5)
    XY = p0[candidates, :2]
    out = {}
    for name, f in LANDMARK_SPEC.items():
        x, y = f(P)
        out[name] = int(candidates[np.argmin(((XY - (x, y)) ** 2).sum(1))])
    return out


def synthesize(level: str = "medium", seed: int = 0, ambient_occlusion=None, skin_tones: bool = False) -> SyntheticFace:
    """Build the synthetic face pair. ``skin_tones``: the colour model whose first three modes are
    the skin tones (every human skin within 2σ); off (the default, for now), the colour model with
    a 7.5 % brightness mode around 0.66, 0.47, 0.38, which reaches few real skins.

    ``ambient_occlusion(points (N,3), triangles (M,3), normals (N,3)) -> (N,)`` is the
    ray caster that computes the cosine-weighted visibility (1/π)∫V·max(0, n·ω)dω of
    the mean shape (e.g. ``blender.raycast.ambient_occlusion`` with mathutils'
    BVH tree). It is required: the point of ``face.h5`` is real baked-in occlusion.
    """
    if ambient_occlusion is None:
        raise MomoError("synthesize() needs an ambient_occlusion ray caster")
    rng = np.random.default_rng(seed)
    theta, phi, tris, _ = grid(level)
    mean_shape = face_points(theta, phi, _mean_params())
    U_s, var_s = _pca(shape_fields(theta, phi, rng), N_SHAPE_MODES)
    shape = PCAModel(mean_shape.ravel(), U_s, var_s, SHAPE_NOISE_VARIANCE)

    albedo = mean_albedo(theta, phi, skin_tones)
    fields = color_fields(theta, phi, albedo, rng, skin_tones)
    U_c, var_c = principal_modes(np.concatenate(fields, 1), N_COLOR_MODES, 3) if skin_tones else _pca(fields, N_COLOR_MODES)
    color_true = PCAModel(albedo.ravel(), U_c, var_c, COLOR_NOISE_VARIANCE)

    lm_vertices = _landmark_vertices(theta, phi)
    landmarks = {n: Landmark(n, tuple(float(c) for c in np.float32(mean_shape[v])), v)
                 for n, v in lm_vertices.items()}

    normals = vertex_normals(mean_shape, tris)
    ao = np.clip(np.asarray(ambient_occlusion(mean_shape, tris, normals), np.float64).reshape(-1), 0.0, 1.0)
    if ao.shape != (len(mean_shape),):
        raise MomoError(f"ambient occlusion returned {ao.shape}, expected ({len(mean_shape)},)")
    color_scan = occluded_color_model(color_true, ao, 3 if skin_tones else 0)

    delum = MorphableModel(mean_shape, tris, shape, color_true, expression_model(theta, phi), landmarks,
                           versions={"shape": "0.9", "color": "0.9", "expression": "0.9"})
    face = replace(delum, color=color_scan)
    return SyntheticFace(face, delum, ao, level, seed)


def occluded_color_model(color: PCAModel, ambient: np.ndarray, leading: int = 0) -> PCAModel:
    """The colour model of scans that carry ``ambient`` occlusion: colour ⊙ AO, re-PCA'd.

    The mean is multiplied by AO, and the modes' covariance A (U Λ Uᵀ) A with
    A = diag(AO per channel) is re-diagonalised (same number of components); the first
    ``leading`` modes (the skin tones) stay a block of their own, as in :func:`synthesize`.
    """
    a = np.repeat(np.asarray(ambient, np.float64), 3)
    scaled = (a[:, None] * np.asarray(color.basis, np.float64)) * color.std
    U, var = principal_modes(scaled, color.rank, leading) if leading else _pca(scaled, color.rank)
    return PCAModel(color.mean * a, U, var, color.noise_variance)


def write_synthetic(out_dir, level="medium", seed=0, ambient_occlusion=None, landmarks=None,
                    skin_tones: bool = False) -> dict:
    """Write ``face.h5`` and ``face_deluminated.h5`` into ``out_dir``; returns the paths.
    ``landmarks(model) -> model``: landmarks to add (the same to both; e.g. the dense ones);
    ``skin_tones``: as :func:`synthesize`."""
    synth = synthesize(level, seed, ambient_occlusion, skin_tones)
    if landmarks is not None:
        with_lms = landmarks(synth.deluminated)
        synth = replace(synth, face=replace(synth.face, landmarks=with_lms.landmarks), deluminated=with_lms)
    os.makedirs(out_dir, exist_ok=True)
    paths = {"face": os.path.join(out_dir, "face.h5"),
             "deluminated": os.path.join(out_dir, "face_deluminated.h5")}
    write_model(synth.face, paths["face"])
    write_model(synth.deluminated, paths["deluminated"])
    return paths


def photo_target(model, size: int = 160, components: int = 10):
    """A synthetic "photo" of ``model`` with known parameters, for fits in tests and benchmarks:
    (RGBA image (size, size, 4) on a flat blue-grey background, its landmarks (TLMS 2D, the
    model's), the true RenderParameter). Seeded: the same every time."""
    L = np.zeros((9, 3))
    L[0], L[1], L[3] = [1.0, 0.9, 0.8], [0.35, 0.3, 0.25], [-0.3, -0.2, -0.1]
    truth = RenderParameter.default_square().with_image_size(ImageSize(size, size)).with_pose(
        Pose(1.0, (20, -10, -950), yaw=0.35, pitch=-0.1)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance(tuple(np.random.default_rng(0).normal(0, 1, components)),
                     tuple(np.random.default_rng(1).normal(0, 1, components))))
    r = MoMoRenderer(model.truncate(components, components))
    img = r.render(truth)
    img[img[..., 3] == 0, :3] = [0.35, 0.4, 0.45]
    img[..., 3] = 1.0
    return img, r.render_landmarks(truth), truth


def cheek_vertices(level: str = "medium") -> np.ndarray:
    """The built-in face's cheek vertices at ``level`` (its cheek albedo mask above ½): where the
    skin-tone checks read a face's skin."""
    theta, phi, _, _ = grid(level)
    p0, _, _ = _base(theta, phi)
    return np.flatnonzero(_albedo_masks(p0[:, 0], p0[:, 1], _mean_params())["cheeks"] > 0.5)


def cheek_coefficients(color: PCAModel, cheeks, albedo) -> np.ndarray:
    """The standardised colour coefficients of least norm whose mean albedo over ``cheeks`` is
    ``albedo`` (3,) — their norm is how many σ of the prior that skin lies away."""
    B = (np.asarray(color.basis) * np.sqrt(color.variance)).reshape(-1, 3, color.rank)[cheeks].mean(0)
    mu = np.asarray(color.mean).reshape(-1, 3)[cheeks].mean(0)
    return np.linalg.lstsq(B, np.asarray(albedo) - mu, rcond=None)[0]


def skin_tone_target(model, cheeks, albedo, size: int = 128):
    """A synthetic "photo" of ``model`` (its shape at the mean) whose cheeks have the mean
    ``albedo``, at yaw 0.3 and 950 mm under an SH light of DC 1 and a first band of ±0.3, on a flat
    blue-grey background: (RGBA image, its landmarks, the true RenderParameter)."""
    L = np.zeros((9, 3))
    L[0], L[1], L[3] = 1.0, 0.3, -0.3
    truth = RenderParameter.default_square().with_image_size(ImageSize(size, size)).with_pose(
        Pose(1.0, (0, 0, -950), yaw=0.3)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance(tuple(np.zeros(model.shape.rank)), tuple(cheek_coefficients(model.color, cheeks, albedo))))
    r = MoMoRenderer(model)
    img = r.render(truth)
    img = np.where(img[..., 3:] > 0, img, np.array([0.3, 0.35, 0.45, 1.0]))
    return img, r.render_landmarks(truth), truth
