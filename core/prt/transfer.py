"""Precomputed radiance transfer (PRT) maths for diffuse self-shadowing.

Per vertex v and real SH basis function Yᵢ (scalismo ordering, ``sh.py``):

    tᵢ(v) = ∫ V(v, ω) · max(0, n·ω) · Yᵢ(ω) dω

with V the visibility (1 = the direction escapes the mesh; occlusion only). The
shading of a vertex under an SH light L (in the model frame) is

    radiance_c = albedo_c · Σᵢ tᵢ L_{i,c}

so that on an unoccluded vertex tᵢ = kₗ Yᵢ(n) (kₗ = π, 2π/3, π/4, 0, −π/24 for l = 0…4)
and the PRT shading equals scalismo's local SH Lambert shading (no 1/π) exactly in
expectation. "bands" here counts bands (l = 0 … bands−1): 3 bands = 9 coefficients.

The ambient occlusion (cosine-weighted visibility, 1/π ∫V·max(0, n·ω)dω) is t₀/(π·Y₀).
"""
from __future__ import annotations

import math

import numpy as np

from ..render import sh
from ..errors import MomoError

MIN_BANDS, MAX_BANDS = 1, 5
DEFAULT_BANDS = 3
DEFAULT_SAMPLES = 900


def n_coefficients(bands: int) -> int:
    check_bands(bands)
    return bands * bands


def check_bands(bands: int) -> None:
    if not isinstance(bands, (int, np.integer)) or not MIN_BANDS <= bands <= MAX_BANDS:
        raise MomoError(f"SH bands must be an integer in {MIN_BANDS}…{MAX_BANDS} (3 bands = 9 coefficients), "
                        f"got {bands!r}")


def check_samples(samples: int) -> None:
    if not isinstance(samples, (int, np.integer)) or samples <= 0:
        raise MomoError(f"ray samples must be a positive integer, got {samples!r}")


def sphere_directions(n: int) -> np.ndarray:
    """``n`` near-uniform unit directions (a Fibonacci spiral; stratified in z), (n, 3)."""
    check_samples(n)
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def unoccluded_transfer(normals: np.ndarray, bands: int = DEFAULT_BANDS) -> np.ndarray:
    """Analytic transfer (N, bands²) of unoccluded vertices: kₗ Yᵢ(n)."""
    n = n_coefficients(bands)
    return sh.kernel(n)[None, :] * sh.basis(normals, n)


def transfer_from_visibility(normals, directions, visible, bands: int = DEFAULT_BANDS) -> np.ndarray:
    """Monte-Carlo transfer (N, bands²) from visibility samples.

    normals (N, 3) unit; directions (S, 3) uniform on the sphere; visible (N, S) bool
    (only entries with n·ω > 0 matter). t ≈ (4π/S) Σ_s V·max(0, n·ω_s)·Y(ω_s).
    """
    n = n_coefficients(bands)
    d = np.asarray(directions, np.float64)
    weights = np.asarray(normals, np.float64) @ d.T                          # (N, S) cosines
    np.maximum(weights, 0.0, out=weights)
    weights *= np.asarray(visible, bool)
    return (4.0 * math.pi / len(d)) * (weights @ sh.basis(d, n))


def ambient_occlusion(transfer: np.ndarray) -> np.ndarray:
    """(1/π)∫V·max(0, n·ω)dω of each vertex, from its transfer's first coefficient."""
    return np.asarray(transfer)[:, 0] / (math.pi * sh.Y00)


def shade_vertices(transfer: np.ndarray, albedo: np.ndarray, light_model: np.ndarray) -> np.ndarray:
    """albedo ⊙ (T L): transfer (N, n), albedo (N, 3), light in the model frame (≥ n, 3)."""
    T = np.asarray(transfer)
    L = np.asarray(light_model, np.float64).reshape(-1, 3)
    n = min(T.shape[1], len(L))
    return np.asarray(albedo) * (T[:, :n] @ L[:n])
