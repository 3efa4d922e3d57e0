"""What no model explains: a face / non-face segmentation of the fitting image, fitted with the
face (Egger et al., "Occlusion-aware 3D morphable models and an illumination prior for face image
analysis", IJCV 2018; scalismo-faces' ``LoopyBPSegmentation``).

Every pixel has a label z ∈ {face, non-face} under a Potts random field on the 4-neighbour grid
(neighbours agree with probability ``SMOOTHNESS``). Its local evidence, natural logs:

* face, inside the region the current state renders (R): the image likelihood's Gaussian
  foreground of the rendered colour (σ = the fit's pixel σ) or a skin colour model — a full-
  covariance Gaussian of the target colours the last segmentation called face — whichever is
  likelier (an equal mixture), plus ``FACE_LOG_ODDS`` (a pixel the face covers is face unless its
  colour says otherwise); beyond R the skin model alone;
* non-face: the colour histogram (16³ bins, half a count in each) of the pixels the last
  segmentation called non-face (at first: every pixel outside R), mixed with 10 % of a uniform
  density on the RGB cube (a colour seen nowhere else — dark glasses on a pale background — is
  still better explained as non-face than as a face far off in colour).

The beliefs come from sum-product loopy belief propagation (synchronous sweeps over the whole
grid, damped, in log-odds), alternated with re-estimating the two colour models (``ROUNDS``).

The image likelihood then counts ``Σ_rendered w·(fg − bg)`` with w = P(face) inside R and
w = 1 outside it: an occluder the face is behind (hair over the forehead, glasses, a hand) neither
rewards nor costs the face that covers it, while covering background outside the face still
costs what it did. A fit re-segments as it goes (:mod:`core.fitting.pipeline.fitter`); the
result's segmentation is written as ``segmentation.png``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SMOOTHNESS = 0.8           # P(two 4-neighbours have the same label)
FACE_LOG_ODDS = 1.0        # prior log-odds of face for a pixel inside the rendered face
UNIFORM_SHARE = 0.1        # of the non-face colour density: a uniform density on the RGB cube
HISTOGRAM_BINS = 16
SWEEPS, ROUNDS, DAMPING = 12, 3, 0.5
LOG_2PI = math.log(2 * math.pi)


@dataclass(frozen=True, eq=False)
class Segmentation:
    """A face / non-face segmentation of a fitting image (H, W).

    ``face_probability``: P(face) per pixel (H, W), row 0 = top; ``region``: the pixels the state
    it was made from renders (H, W) bool. :attr:`weights` (H·W,): the image term's weight of each
    pixel (P(face) inside the region, 1 outside)."""
    face_probability: np.ndarray
    region: np.ndarray

    @property
    def shape(self):
        return self.face_probability.shape

    @property
    def weights(self) -> np.ndarray:
        w = np.where(self.region, self.face_probability, 1.0).reshape(-1)
        w.flags.writeable = False
        return w

    @property
    def occluded_fraction(self) -> float:
        """The share of the region's pixels labelled non-face (P(face) < ½)."""
        n = int(self.region.sum())
        return float(((self.face_probability < 0.5) & self.region).sum() / n) if n else 0.0

    def image(self) -> np.ndarray:
        """RGBA (H, W, 4) in [0, 1]: P(face) as grey (white face, black non-face)."""
        p = self.face_probability[..., None]
        return np.concatenate([np.repeat(p, 3, axis=2), np.ones_like(p)], axis=2)


def segment(target_rgb: np.ndarray, pixels: np.ndarray, rgb_rows: np.ndarray, pixel_sdev: float,
            landmarks_xy=None, previous: Segmentation | None = None, landmark_names=()) -> Segmentation:
    """The segmentation of a target (H, W, 3) given a state's rendering as its face pixels (K,)
    (flat indices, row-major) and their colours (3, K). The first skin model is fitted to the
    rendered pixels inside the convex hull of ``landmarks_xy`` (k, 2) (pixel centres at
    integers; eyes, nose, mouth and jaw: where hair seldom is) that the state explains to within
    3σ per channel; ``previous`` (a segmentation of the same image) seeds the colour models instead.
    With ``landmark_names`` (one per row of ``landmarks_xy``) the mouth is face
    (:func:`feature_regions`): teeth and lips are no skin, and a closed rendered mouth that does
    not match an open one yet must not call it an occluder and stop looking."""
    t = np.clip(np.asarray(target_rgb, np.float64)[..., :3], 0.0, 1.0)
    H, W = t.shape[:2]
    colours = t.reshape(-1, 3)
    region = np.zeros(H * W, bool)
    region[pixels] = True
    fg = np.full(H * W, -np.inf)
    d = np.asarray(rgb_rows, np.float64) - colours[pixels].T
    fg[pixels] = -1.5 * LOG_2PI - 3 * math.log(pixel_sdev) - 0.5 * (d * d).sum(0) / pixel_sdev ** 2
    if previous is not None and previous.shape == (H, W):
        face = previous.face_probability.reshape(-1).copy()
    else:
        face = np.zeros(H * W)
        face[pixels] = (d * d).sum(0) <= 3 * (3 * pixel_sdev) ** 2
        hull = inside_hull(landmarks_xy, W, H)
        if hull is not None and (face * hull).sum() >= 10:
            face *= hull
        if face.sum() < 10:
            face = region.astype(np.float64)
    features = feature_regions(landmark_names, landmarks_xy, W, H)
    face[features] = 1.0
    for _ in range(ROUNDS):
        inside = face * (region & ~features)
        skin = _gaussian_log_density(colours, inside if inside.sum() >= 10 else region.astype(np.float64))
        nonface = _histogram_log_density(colours, 1.0 - face)
        log_face = np.where(region, np.logaddexp(fg, skin) - math.log(2.0) + FACE_LOG_ODDS, -np.inf)
        h = np.clip(log_face - nonface, -50.0, 50.0)
        h[features] = 50.0
        face = _loopy_bp(h.reshape(H, W)).reshape(-1)
        face[features] = 1.0
    return Segmentation(face.reshape(H, W), region.reshape(H, W))


MOUTH = ("right.lips.corner", "center.lips.upper.outer", "left.lips.corner", "center.lips.lower.outer",
         "right.lips.philtrum_ridge", "left.lips.philtrum_ridge")
MOUTH_GROWTH = 1.2         # the mouth's landmark hull grown about its centre (the lips are round)


def feature_regions(names, points_xy, W: int, H: int) -> np.ndarray:
    """(H·W,) bool: the pixels of the mouth — the hull of its named landmarks, grown by
    ``MOUTH_GROWTH`` — that the landmarks ``names`` at ``points_xy`` (k, 2) give; none without
    them. (The eyes are not: dark glasses sit exactly there; the eye landmarks hold the lids.)"""
    out = np.zeros(H * W, bool)
    if points_xy is None or not len(names):
        return out
    at = {n: np.asarray(points_xy[i], np.float64)[:2] for i, n in enumerate(names)}
    mouth = [at[n] for n in MOUTH if n in at]
    if len(mouth) >= 3:
        m = np.array(mouth)
        c = m.mean(0)
        hull = inside_hull(c + MOUTH_GROWTH * (m - c), W, H)
        if hull is not None:
            out |= hull
    return out


def inside_hull(points_xy, W: int, H: int):
    """(H·W,) bool: the pixels (centres at integers) inside the convex hull of ``points_xy``
    (k, 2); None with fewer than three points or a degenerate hull."""
    if points_xy is None or len(points_xy) < 3:
        return None
    from scipy.spatial import Delaunay, QhullError
    try:
        tri = Delaunay(np.asarray(points_xy, np.float64)[:, :2])
    except (QhullError, ValueError):
        return None
    y, x = np.mgrid[0:H, 0:W]
    return tri.find_simplex(np.stack([x.ravel(), y.ravel()], 1).astype(np.float64)) >= 0


def _gaussian_log_density(colours, weights):
    """Log density of a full-covariance Gaussian fitted to ``colours`` (N, 3) weighted by
    ``weights`` (N,), at every colour."""
    w = weights / weights.sum()
    mu = w @ colours
    c = colours - mu
    cov = (c * w[:, None]).T @ c + 1e-4 * np.eye(3)
    inv = np.linalg.inv(cov)
    m = np.einsum("ni,ij,nj->n", c, inv, c)
    return -1.5 * LOG_2PI - 0.5 * math.log(np.linalg.det(cov)) - 0.5 * m


def _histogram_log_density(colours, weights):
    """Log density of the weighted colour histogram (``HISTOGRAM_BINS``³ bins on the unit cube,
    half a count in each) mixed with ``UNIFORM_SHARE`` of the uniform density, at every colour."""
    b = HISTOGRAM_BINS
    idx = np.minimum((colours * b).astype(np.int64), b - 1)
    flat = (idx[:, 0] * b + idx[:, 1]) * b + idx[:, 2]
    counts = np.bincount(flat, weights=weights, minlength=b ** 3) + 0.5
    density = counts / counts.sum() * b ** 3
    return np.log((1 - UNIFORM_SHARE) * density[flat] + UNIFORM_SHARE)


def _pair_message(a):
    """The log-odds message a node with cavity log-odds ``a`` sends its neighbour under the Potts
    pair potential (agree with probability s): log[(s·eᵃ + 1 − s) / ((1 − s)·eᵃ + s)]."""
    s = SMOOTHNESS
    return np.logaddexp(a + math.log(s), math.log(1 - s)) - np.logaddexp(a + math.log(1 - s), math.log(s))


def _loopy_bp(h):
    """P(face) (H, W) of the binary Potts field with local log-odds ``h`` (H, W): synchronous,
    damped sum-product sweeps. ``m[k]`` holds the message each pixel receives from its neighbour
    k (0: left, 1: right, 2: above, 3: below), in log-odds; a missing neighbour sends 0."""
    m = np.zeros((4,) + h.shape)
    for _ in range(SWEEPS):
        b = h + m.sum(0)
        new = np.zeros_like(m)
        # from the left neighbour: its belief without what this pixel sent it (its message from the right)
        new[0][:, 1:] = _pair_message(b[:, :-1] - m[1][:, :-1])
        new[1][:, :-1] = _pair_message(b[:, 1:] - m[0][:, 1:])
        new[2][1:, :] = _pair_message(b[:-1, :] - m[3][:-1, :])
        new[3][:-1, :] = _pair_message(b[1:, :] - m[2][1:, :])
        m = DAMPING * m + (1 - DAMPING) * new
    return 1.0 / (1.0 + np.exp(-(h + m.sum(0))))


def photo_face_probability(probability: np.ndarray, crop: dict | None, width: int, height: int) -> np.ndarray:
    """A fitting image's P(face) (h, w) as the whole photo's (``height``, ``width``): through the
    fit's crop (``summary.json``'s ``crop``: x0, y0, scale — the fitting image's pixel (j, i) shows
    the photo at (x0 + j/s, y0 + i/s)), bilinear, 1 outside the crop (nothing known there: face).
    Without a crop the fitting image is the photo and must have its size."""
    p = np.asarray(probability, np.float64)
    h, w = p.shape
    if crop is None:
        if (w, h) != (width, height):
            raise ValueError(f"a {w}×{h} segmentation for a {width}×{height} photo without the fit's crop")
        return p.copy()
    s, x0, y0 = float(crop["scale"]), float(crop["x0"]), float(crop["y0"])
    if not (np.isfinite([s, x0, y0]).all() and s > 0):
        raise ValueError(f"the fit's crop {crop} is not a valid map")
    out = np.ones((height, width))
    js = (np.arange(width) - x0) * s
    iy = (np.arange(height) - y0) * s
    cols = np.flatnonzero((js >= -0.5) & (js <= w - 0.5))
    rows = np.flatnonzero((iy >= -0.5) & (iy <= h - 0.5))
    if cols.size == 0 or rows.size == 0:
        return out
    j = np.clip(js[cols], 0.0, w - 1.0)
    i = np.clip(iy[rows], 0.0, h - 1.0)
    j0 = np.minimum(np.floor(j).astype(np.int64), max(w - 2, 0))
    i0 = np.minimum(np.floor(i).astype(np.int64), max(h - 2, 0))
    fj, fi = (j - j0)[None, :], (i - i0)[:, None]
    j1, i1 = np.minimum(j0 + 1, w - 1), np.minimum(i0 + 1, h - 1)
    top = p[np.ix_(i0, j0)] * (1 - fj) + p[np.ix_(i0, j1)] * fj
    bottom = p[np.ix_(i1, j0)] * (1 - fj) + p[np.ix_(i1, j1)] * fj
    out[np.ix_(rows, cols)] = top * (1 - fi) + bottom * fi
    return out


__all__ = ["Segmentation", "feature_regions", "photo_face_probability", "segment"]
