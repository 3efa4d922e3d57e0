"""Deluminated ("no self-shadowing") colour model from a standard model and its transfer model.

A standard model's colours come from scans under diffuse light, so they carry the
ambient occlusion of each face: colour = albedo ⊙ AO(shape). To undo it, sample
instances (shape α and colour β from the prior), divide each instance's colour by the
ambient occlusion of its own shape (from the transfer model: AO = t₀/(π·Y₀), floored
at ``floor``), and re-learn the PCA colour model with the same number of components
(mean and covariance of the deluminated samples, plus the original noise). Shape,
expression and landmarks are kept. This is how BFM 2017's "no self-shadowing" variant
relates to BFM 2017.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from . import transfer as tr
from .errors import MomoError
from .model import PCAModel

DEFAULT_FLOOR = 0.05


def deluminate(model, transfer_model, n_samples: int | None = None, seed: int = 0, floor: float = DEFAULT_FLOOR,
               progress=None):
    """The model with a deluminated colour model (see module docstring)."""
    transfer_model.check_model(model)
    if not 0 < floor < 1:
        raise MomoError(f"AO floor must be in (0, 1), got {floor}")
    K_c = model.color.rank
    n = n_samples or max(10 * K_c, 200)
    if n <= K_c:
        raise MomoError(f"need more colour samples than components ({K_c}), got {n}")
    rng = np.random.default_rng(seed)
    K_t = transfer_model.n_components
    samples = np.empty((n, model.color.dim))
    for i in range(n):
        alpha = rng.standard_normal(K_t)
        beta = rng.standard_normal(K_c)
        ao = np.maximum(tr.ambient_occlusion(transfer_model.predict(alpha)), floor)
        samples[i] = (model.colors(beta) / ao[:, None]).ravel()
        if progress is not None and (i % 16 == 0 or i == n - 1):
            progress(i + 1, n)
    mean = samples.mean(0)
    centred = (samples - mean) / np.sqrt(n - 1)
    U, s, _ = np.linalg.svd(centred.T, full_matrices=False)
    U, var = U[:, :K_c], s[:K_c] ** 2
    sign = np.sign(U[np.argmax(np.abs(U), axis=0), np.arange(U.shape[1])])
    sign[sign == 0] = 1.0
    color = PCAModel(mean, (U * sign).astype(np.float32), var, model.color.noise_variance)
    return replace(model, color=color, source="")


def principal_angles(U: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Principal angles (radians, ascending) between the column spaces of U and V."""
    qu, _ = np.linalg.qr(np.asarray(U, np.float64))
    qv, _ = np.linalg.qr(np.asarray(V, np.float64))
    s = np.clip(np.linalg.svd(qu.T @ qv, compute_uv=False), -1.0, 1.0)
    return np.sort(np.arccos(s))
