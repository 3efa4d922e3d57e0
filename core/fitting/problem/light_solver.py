"""Linear least-squares SH light from visible surface samples (scalismo's SH optimiser).

Samples are face pixels of the current rendering (exact visibility from the visibility
buffer): for each, the target radiance (the colour transform inverted), the albedo, and
either the world normal (local model: radiance = albedo · Σ kᵢ Yᵢ(n) Lᵢ) or the
transfer in the model frame (PRT: radiance = albedo · T·D(R_poseᵀ)·L_world). The three
colour channels are independent LS problems with the same basis; no regularisation
(``ridge`` optional), as the reference, unless ``exposure``: then the DC term has the fit's
exposure prior (:mod:`core.render.exposure`), the pixels weighed by 1/``pixel_sdev``. Returns 9 coefficients (2 bands) for the local
model, the transfer model's count for PRT.
"""
from __future__ import annotations

import numpy as np

from ...render.exposure import light_prior_rows
from ...render.physical_light import is_physical, physical_minimiser
from ...render import projection, sh
from ...render.params import ColorTransform, SphericalHarmonicsLight


def inverse_color_transform(ct: ColorTransform, rgb_rows: np.ndarray) -> np.ndarray:
    """Undo c' = gain ⊙ (k·c + (1 − k)·lum(c)) + offset on rows (3, K)."""
    if ct.is_neutral:
        return rgb_rows
    x = (rgb_rows - np.asarray(ct.offset)[:, None]) / np.asarray(ct.gain)[:, None]
    k = ct.color_contrast
    M = k * np.eye(3) + (1 - k) * np.tile([0.3, 0.59, 0.11], (3, 1))
    return np.linalg.solve(M, x)


def solve_light(renderer, params, target_rgba, n_samples=None, rng=None, ridge=0.0, robust=None,
                exposure: bool = False, pixel_sdev: float = 0.043, weights=None, physical: bool = False):
    """Least-squares SH environment map for ``params`` against the target.

    ``n_samples``: use that many random face pixels (all when None). ``robust``: None, or
    a trimming fraction (e.g. 0.2) — refit after dropping the pixels with the largest
    residuals, for photos with hair or background inside the face region. ``weights`` (H·W,) or
    None: the image term's pixel weights (a segmentation's); the pixels weighing less than ½ are
    left out (an occluder's colour says nothing about the light). ``physical``: the least squares
    over the lights a non-negative radiance can give (:mod:`core.render.physical_light`; the same
    solution where the unconstrained one is physical).
    """
    frag = renderer.fragments(params)
    vis = frag.visibility
    pix = vis.pixels
    sel = np.arange(pix.size)
    if weights is not None:
        sel = np.flatnonzero(np.asarray(weights)[pix] >= 0.5)
        if sel.size < 9:
            sel = np.arange(pix.size)
    pool = sel.size            # the pixels the samples stand for
    if n_samples is not None and n_samples < sel.size:
        sel = sel[(rng or np.random.default_rng()).choice(sel.size, n_samples, replace=False)]
    target = np.asarray(target_rgba, np.float64)[..., :3].reshape(-1, 3)[pix[sel]].T       # (3, k)
    radiance = inverse_color_transform(params.color_transform, target)
    albedo = frag.albedo[:, sel]
    transfer = getattr(frag, "transfer", None)
    if transfer is not None:
        n = transfer.shape[0]
        R = projection.pose_rotation(params.pose)
        D = sh.rotation_matrix(R.T, sh.bands_for(n))
        basis = np.einsum("ji,jk->ik", D, transfer[:, sel])   # (n, k): radiance = albedo · basisᵀ L_world
    else:
        n = 9
        basis = sh.LAMBERT_KERNEL[:, None] * sh.basis_rows(frag.normals[:, sel], 9)
    prior = (pixel_sdev, sample_weight(pool, sel.size)) if exposure else None
    start = params.environment_map.array
    L = _solve(basis, albedo, radiance, ridge, prior, physical, start)
    if robust:
        pred = albedo * (L.T @ basis)
        err = ((pred - radiance) ** 2).sum(0)
        keep = err <= np.quantile(err, 1.0 - robust)
        L = _solve(basis[:, keep], albedo[:, keep], radiance[:, keep], ridge, prior, physical, start)
    return SphericalHarmonicsLight(L)


def sample_weight(n_pixels: int, n_samples: int) -> float:
    """How many face pixels each of ``n_samples`` random samples stands for."""
    return n_pixels / max(n_samples, 1)


def _solve(basis, albedo, radiance, ridge, prior=None, physical=False, start=None):
    n = basis.shape[0]
    if prior is not None:
        L = np.linalg.lstsq(*_normal_equations(basis, albedo, radiance, ridge, prior), rcond=None)[0].reshape(n, 3)
    else:
        L = _solve_channels(basis, albedo, radiance, ridge)
    if physical and not is_physical(L):
        H, g = _normal_equations(basis, albedo, radiance, ridge, prior)
        begin = np.zeros((n, 3))
        if start is not None and len(start):
            m = min(n, len(start))
            begin[:m] = np.asarray(start, np.float64)[:m]
        L = physical_minimiser(H, -g, begin)
    return L


def _solve_channels(basis, albedo, radiance, ridge):
    """Each channel's own least squares (no prior couples them); (n, 3)."""
    n = basis.shape[0]
    L = np.zeros((n, 3))
    for c in range(3):
        A = (basis * albedo[c]).T                  # (k, n)
        b = radiance[c]
        if ridge > 0:
            A = np.vstack([A, np.sqrt(ridge) * np.eye(n)])
            b = np.concatenate([b, np.zeros(n)])
        # the normal equations summed by einsum (one fixed order, whatever the BLAS thread count:
        # fits are then the same bit for bit on every machine), solved as a small least squares
        L[:, c] = np.linalg.lstsq(np.einsum("ki,kj->ij", A, A), np.einsum("ki,k->i", A, b), rcond=None)[0]
    return L


def _normal_equations(basis, albedo, radiance, ridge, prior=None):
    """(H, g) of the channels jointly, the light raveled row-major as (n, 3) (the exposure prior's
    tint couples them): with ``prior`` (σ, weight) the pixels at σ, each standing for ``weight``
    pixels, and the exposure prior's rows; without, the plain least squares of every channel."""
    sdev, weight = prior if prior is not None else (1.0, 1.0)
    n = basis.shape[0]
    H = np.zeros((3 * n, 3 * n))
    g = np.zeros(3 * n)
    for c in range(3):
        A = (basis * albedo[c]).T
        H[c::3, c::3] = np.einsum("ki,kj->ij", A, A) * (weight / sdev ** 2) + ridge * np.eye(n)
        g[c::3] = np.einsum("ki,k->i", A, radiance[c]) * (weight / sdev ** 2)
    if prior is not None:
        J, b = light_prior_rows(n)             # the prior's residuals r = J·vec(L) − b
        H += J.T @ J
        g += J.T @ b
    return H, g
