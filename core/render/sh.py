"""Real spherical harmonics, bands l = 0…4, in scalismo-faces' ordering and normalisation.

* Linear index i = l² + l + m (l = 0; l = 1: m = −1, 0, 1; …); (bands+1)² coefficients.
* Orthonormal real SH on the unit sphere without the Condon–Shortley phase:
  Y₀ = ½√(1/π); Y₁ = N₁·y, Y₂ = N₁·z, Y₃ = N₁·x (N₁ = ½√(3/π)); l = 2…4 as the
  standard (Wikipedia) table. Directions are normalised before evaluation.
* Lambert (clamped-cosine) convolution: A_l = π, 2π/3, π/4, 0, −π/24 for l = 0…4;
  scalismo's shader uses the first three bands (``LAMBERT_KERNEL``, 9 values) and no 1/π.
* Rotation: an SH function f rotated by R is f'(ω) = f(Rᵀω); its coefficients are
  c' = D(R) c with D block-diagonal per band (``rotation_matrix``).
"""
from __future__ import annotations

import math

import numpy as np

MAX_BANDS = 4
Y00 = 0.5 * math.sqrt(1.0 / math.pi)
N1 = 0.5 * math.sqrt(3.0 / math.pi)
_N2_2, _N2_1, _N2_0 = math.sqrt(15 / math.pi) / 4, math.sqrt(15 / math.pi) / 2, math.sqrt(5 / math.pi) / 4
_N3_3, _N3_2 = math.sqrt(35 / (2 * math.pi)) / 4, math.sqrt(105 / math.pi) / 4
_N3_1, _N3_0 = math.sqrt(21 / (2 * math.pi)) / 4, math.sqrt(7 / math.pi) / 4
_N4_4, _N4_3 = 3 * math.sqrt(35 / math.pi) / 16, 3 * math.sqrt(35 / (2 * math.pi)) / 4
_N4_2, _N4_1, _N4_0 = 3 * math.sqrt(5 / math.pi) / 8, 3 * math.sqrt(5 / (2 * math.pi)) / 4, 3 * math.sqrt(1 / math.pi) / 16

#: band 2's normalisations: Y₆ = N2_0·(3z² − 1); Y₄, Y₅, Y₇ = N2_1·(xy, yz, zx); Y₈ = N2_2·(x² − y²)
N2_0, N2_1, N2_2 = _N2_0, _N2_1, _N2_2

#: clamped-cosine convolution constant per band l (∫ max(0, cos θ) P_l(cos θ) dω · 2π/(2l+1)…)
BAND_KERNEL = np.array([math.pi, 2 * math.pi / 3, math.pi / 4, 0.0, -math.pi / 24])
#: scalismo's per-coefficient Lambert kernel (first 9 coefficients)
LAMBERT_KERNEL = np.repeat(BAND_KERNEL[:3], [1, 3, 5])


def n_coefficients(bands: int) -> int:
    return (bands + 1) ** 2


def bands_for(n_coeffs: int) -> int:
    return int(math.isqrt(n_coeffs - 1)) if n_coeffs > 0 else -1


def band_of(i: int) -> int:
    return int(math.isqrt(i))


def kernel(n_coeffs: int) -> np.ndarray:
    """Clamped-cosine factor per coefficient for the first ``n_coeffs`` coefficients."""
    return np.concatenate([np.full(2 * l + 1, BAND_KERNEL[l]) for l in range(bands_for(n_coeffs) + 1)])[:n_coeffs]


def basis(directions, n_coeffs: int = 9) -> np.ndarray:
    """Y_i(d) for directions (..., 3) → (..., n_coeffs); directions are normalised (0 → 0)."""
    if not 0 < n_coeffs <= n_coefficients(MAX_BANDS):
        raise ValueError(f"SH: 1…{n_coefficients(MAX_BANDS)} coefficients supported, got {n_coeffs}")
    d = np.asarray(directions, np.float64)
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    d = np.divide(d, norm, out=np.zeros_like(d), where=norm > 0)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    full = n_coefficients(bands_for(n_coeffs))          # whole bands, sliced at the end
    out = np.empty(d.shape[:-1] + (full,))
    out[..., 0] = Y00
    if n_coeffs > 1:
        out[..., 1], out[..., 2], out[..., 3] = N1 * y, N1 * z, N1 * x
    if n_coeffs > 4:
        xx, yy, zz = x * x, y * y, z * z
        out[..., 4] = _N2_1 * x * y
        out[..., 5] = _N2_1 * y * z
        out[..., 6] = _N2_0 * (2 * zz - xx - yy)
        out[..., 7] = _N2_1 * z * x
        out[..., 8] = _N2_2 * (xx - yy)
    if n_coeffs > 9:
        out[..., 9] = _N3_3 * (3 * xx - yy) * y
        out[..., 10] = _N3_2 * 2 * x * y * z
        out[..., 11] = _N3_1 * (4 * zz - xx - yy) * y
        out[..., 12] = _N3_0 * (2 * zz - 3 * xx - 3 * yy) * z
        out[..., 13] = _N3_1 * (4 * zz - xx - yy) * x
        out[..., 14] = _N3_2 * (xx - yy) * z
        out[..., 15] = _N3_3 * (xx - 3 * yy) * x
    if n_coeffs > 16:
        out[..., 16] = _N4_4 * 4 * x * y * (xx - yy)
        out[..., 17] = _N4_3 * (3 * xx - yy) * y * z
        out[..., 18] = _N4_2 * 2 * x * y * (7 * zz - 1)
        out[..., 19] = _N4_1 * y * z * (7 * zz - 3)
        out[..., 20] = _N4_0 * (35 * zz * zz - 30 * zz + 3)
        out[..., 21] = _N4_1 * x * z * (7 * zz - 3)
        out[..., 22] = _N4_2 * (xx - yy) * (7 * zz - 1)
        out[..., 23] = _N4_3 * x * z * (xx - 3 * yy)
        out[..., 24] = _N4_4 * (xx * (xx - 3 * yy) - yy * (3 * xx - yy))
    return out[..., :n_coeffs]


def basis_rows(normal_rows, n_coeffs: int = 9) -> np.ndarray:
    """Y_i of unit directions given as rows (3, K) → (n_coeffs, K) (no normalisation; the
    fast layout for per-pixel shading)."""
    x, y, z = normal_rows[0], normal_rows[1], normal_rows[2]
    n_req, n_coeffs = n_coeffs, n_coefficients(bands_for(n_coeffs))
    out = np.empty((n_coeffs, x.size))
    out[0] = Y00
    if n_coeffs > 1:
        out[1], out[2], out[3] = N1 * y, N1 * z, N1 * x
    if n_coeffs > 4:
        out[4] = _N2_1 * x * y
        out[5] = _N2_1 * y * z
        out[6] = _N2_0 * (3 * z * z - 1)
        out[7] = _N2_1 * z * x
        out[8] = _N2_2 * (x * x - y * y)
    if n_coeffs > 9:
        out[9:] = basis(np.stack([x, y, z], 1), n_coeffs)[:, 9:].T
    return out[:n_req]


def lambert_irradiance_rows(normal_rows, coefficients) -> np.ndarray:
    """Σ_{i<min(n,9)} k_i Y_i(n) L_{i,c} for unit normals (3, K) → (3, K). An einsum, not a
    matrix product: BLAS rounds a (3, 9) × (9, K) product differently with its thread count, and
    the fit's pixels must be the same bits whatever it is."""
    L = np.asarray(coefficients, np.float64).reshape(-1, 3)
    n = min(len(L), 9)
    if n == 0:
        return np.zeros((3, normal_rows.shape[1]))
    return np.einsum("ic,ik->ck", LAMBERT_KERNEL[:n, None] * L[:n], basis_rows(normal_rows, n))


def lambert_shading(normals, albedo, coefficients) -> np.ndarray:
    """scalismo's SH Lambert shader: albedo_c · Σ_{i<min(n,9)} k_i Y_i(n) L_{i,c}, no 1/π.

    normals (..., 3) in the light's frame; albedo (..., 3); coefficients (n, 3).
    """
    L = np.asarray(coefficients, np.float64).reshape(-1, 3)
    n = min(len(L), 9)
    if n == 0:
        return np.zeros(np.shape(albedo))
    irradiance = basis(normals, n) @ (LAMBERT_KERNEL[:n, None] * L[:n])
    return np.asarray(albedo) * irradiance


# -- rotation ---------------------------------------------------------------------------------

def _fit_directions():
    # a fixed generic set of directions; enough for band 4 (9 functions) with margin
    i = np.arange(64) + 0.5
    z = 1 - 2 * i / 64
    r = np.sqrt(1 - z * z)
    phi = i * math.pi * (3 - math.sqrt(5))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


_DIRS = _fit_directions()
_Y_DIRS = basis(_DIRS, n_coefficients(MAX_BANDS))
_PINV = {l: np.linalg.pinv(_Y_DIRS[:, l * l:(l + 1) ** 2]) for l in range(MAX_BANDS + 1)}


def rotation_matrix(R, bands: int = 2) -> np.ndarray:
    """D(R), (n, n) with n = (bands+1)²: coefficients of f(Rᵀω) are D(R) @ coefficients of f.

    Each band block is the exact linear map, solved once per call from a fixed set of
    directions (band functions are closed under rotation, so the fit is exact).
    """
    if not 0 <= bands <= MAX_BANDS:
        raise ValueError(f"SH rotation: bands 0…{MAX_BANDS} supported, got {bands}")
    R = np.asarray(R, np.float64)
    n = n_coefficients(bands)
    D = np.zeros((n, n))
    D[0, 0] = 1.0
    if bands == 0:
        return D
    # f'(ω) = f(Rᵀω): Y_l(Rᵀω) = M Y_l(ω) ⇒ c'ᵀ Y(ω) = cᵀ M Y(ω) ⇒ D = Mᵀ
    rotated = basis(_DIRS @ R, n)   # rows: Rᵀ d for each direction d
    for l in range(1, bands + 1):
        s = slice(l * l, (l + 1) ** 2)
        D[s, s] = _PINV[l] @ rotated[:, s]   # Mᵀ from Y_l(d)ᵀ Mᵀ = Y_l(Rᵀd)ᵀ over all d
    return D


def rotate(coefficients, R) -> np.ndarray:
    """Coefficients (n, 3) of the light rotated by R (a function f becomes f(Rᵀω))."""
    L = np.asarray(coefficients, np.float64).reshape(-1, 3)
    if len(L) == 0:
        return L
    return rotation_matrix(R, bands_for(len(L))) @ L


def basis_gradient_rows(nh: np.ndarray, n: int) -> np.ndarray:
    """∂Yᵢ/∂(x, y, z) of the polynomial SH basis (first n ≤ 9 coefficients, as
    ``basis_rows``) at unit directions rows (3, K) → (n, 3, K)."""
    x, y, z = nh
    g = np.zeros((9, 3, x.size))
    n1, a, b, c = N1, _N2_1, _N2_0, _N2_2
    g[1, 1] = g[2, 2] = g[3, 0] = n1
    g[4, 0], g[4, 1] = a * y, a * x
    g[5, 1], g[5, 2] = a * z, a * y
    g[6, 2] = 6 * b * z
    g[7, 0], g[7, 2] = a * z, a * x
    g[8, 0], g[8, 1] = 2 * c * x, -2 * c * y
    return g[:n]
