"""Deluminated ("no self-shadowing") colour model from a standard model and its transfer model.

A standard model's colours come from scans under diffuse light, so they carry ambient
occlusion: colour = albedo ⊙ AO. Two ways to take it out (AO = t₀/(π·Y₀) from the
transfer model, floored at ``floor``); shape, expression and landmarks are kept, the
number of colour components too:

* ``"expected"`` (default): divide by the occlusion of the expected shape. For a linear
  transfer model E_α[AO(α)] = AO(0), the mean shape's. colour(β)/AO is affine in β, so the
  deluminated model is exact: mean μ/AO, and the columns U·√λ/AO re-orthonormalised
  (an SVD), no sampling. Leading modes that hold the mean scaled per channel (the skin tones of
  ``synth --skin-tones``) stay a block of their own, so that the de-lit model keeps an exact
  albedo–light move; its covariance then leaves out the other modes' cross terms with that block
  (8·10⁻⁵ of the largest entry on that face: :func:`core.model.albedo_span.principal_modes`).
* ``"sampled"``: sample instances (shape α and colour β independently from the prior),
  divide each colour by the occlusion of its own sampled shape, and re-learn the PCA. A PCA
  model no longer knows which shape a colour came with, so this *adds* the occlusion's
  variation over shapes as colour variance instead of removing it: on the built-in face
  (K = 10 transfer model) the colour variance grows 4× and the 3rd–5th principal directions
  turn 74–90° away from the true albedo model's, while ``"expected"`` recovers them to
  1–4° (variances within 4 %). Kept for comparison.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from . import transfer
from ..errors import MomoError
from ..model.albedo_span import principal_modes, scaled_mean_rank
from ..model.morphable import PCAModel

DEFAULT_FLOOR = 0.05


METHODS = ("expected", "sampled")


def deluminate(model, transfer_model, n_samples: int | None = None, seed: int = 0, floor: float = DEFAULT_FLOOR,
               progress=None, method: str = "expected"):
    """The model with a deluminated colour model (see module docstring; ``n_samples`` and
    ``seed`` only matter for ``method="sampled"``)."""
    transfer_model.check_model(model)
    if not 0 < floor < 1:
        raise MomoError(f"AO floor must be in (0, 1), got {floor}")
    if method not in METHODS:
        raise MomoError(f"delumination method must be one of {', '.join(METHODS)}, got {method!r}")
    if method == "expected":
        out = _deluminate_expected(model, transfer_model, floor)
        if progress is not None:
            progress(1, 1)
        return out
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
        ao = np.maximum(transfer.ambient_occlusion(transfer_model.predict(alpha)), floor)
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


def _deluminate_expected(model, transfer_model, floor):
    ao = np.maximum(transfer.ambient_occlusion(transfer_model.predict(np.zeros(transfer_model.n_components))), floor)
    inverse = np.repeat(1.0 / ao, 3)                     # per colour entry (r, g, b of each vertex)
    c = model.color
    columns = (np.asarray(c.basis, np.float64) * c.std[None, :]) * inverse[:, None]
    # the leading modes that hold the mean scaled per channel (the skin tones) stay a block: μ/AO
    # scaled per channel is then in the de-lit model's first modes too (the chain's albedo–light move)
    U, var = principal_modes(columns, c.rank, scaled_mean_rank(c.mean, c.basis) or 0)
    color = PCAModel(c.mean * inverse, U.astype(np.float32), var, c.noise_variance)
    return replace(model, color=color, source="")


def principal_angles(U: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Principal angles (radians, ascending) between the column spaces of U and V."""
    qu, _ = np.linalg.qr(np.asarray(U, np.float64))
    qv, _ = np.linalg.qr(np.asarray(V, np.float64))
    s = np.clip(np.linalg.svd(qu.T @ qv, compute_uv=False), -1.0, 1.0)
    return np.sort(np.arccos(s))
