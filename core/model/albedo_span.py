"""Which leading modes of a colour model hold its mean albedo scaled per channel — the span the
chain's albedo–light move needs (:class:`core.fitting.mcmc.proposals.AlbedoRidge`: a darker
albedo under a brighter light renders the same only if the scaled albedo is the model's own) —
and a re-diagonalisation that keeps that span a block of its own, so that a model derived from
one (de-lit, occluded) keeps it under any truncation to at least its rank.

Colour vectors are vertex-interleaved (r, g, b of vertex 0, then vertex 1, …), as in
:class:`core.model.morphable.PCAModel`.
"""
from __future__ import annotations

import numpy as np


def scaled_mean_rank(mean, basis, rtol: float = 1e-6) -> int | None:
    """The least k such that the mean with one channel kept (e_c ⊙ μ, c = r, g, b) lies in the
    span of the first k columns of ``basis`` ((3N, K), orthonormal) to ``rtol`` of |μ|; None if no
    k ≤ K does."""
    mu = np.asarray(mean, np.float64)
    U, _ = np.linalg.qr(np.asarray(basis, np.float64))      # a stored float32 basis is orthonormal to ~1e-7 only
    per_channel = np.zeros((mu.size, 3))
    for c in range(3):
        per_channel[c::3, c] = mu[c::3]
    coefficients = U.T @ per_channel                                   # (K, 3)
    left = (per_channel ** 2).sum(0) - np.cumsum(coefficients ** 2, axis=0)   # residual² after k modes
    tolerance = (rtol * max(np.linalg.norm(mu), 1e-12)) ** 2
    fits = np.flatnonzero((left <= tolerance).all(axis=1))
    return int(fits[0]) + 1 if fits.size else None


def signed(U: np.ndarray) -> np.ndarray:
    """``U`` with each column's largest-magnitude entry positive (an SVD's signs are arbitrary)."""
    sign = np.sign(U[np.argmax(np.abs(U), axis=0), np.arange(U.shape[1])])
    sign[sign == 0] = 1.0
    return U * sign


def principal_modes(columns: np.ndarray, n_keep: int, leading: int = 0):
    """(orthonormal modes (3N, n_keep), variances (n_keep,)) of the covariance Σ fᵢfᵢᵀ of the
    field ``columns``; with ``leading`` > 0 the first ``leading`` columns' span comes first, whole
    (diagonalised with the rest's part in it), then the rest's part outside it: the covariance is
    Σ fᵢfᵢᵀ but for the rest's cross terms between the two (on the skin-tone built-in face's
    delumination 8·10⁻⁵ of its largest entry)."""
    F = np.asarray(columns, np.float64)
    if leading <= 0 or leading >= min(n_keep, F.shape[1]):
        U, s, _ = np.linalg.svd(F, full_matrices=False)
        return signed(U[:, :n_keep]), s[:n_keep] ** 2
    Q, _ = np.linalg.qr(F[:, :leading])
    inside = Q @ (Q.T @ F[:, leading:])                  # the rest's part in the leading span
    U_l, s_l, _ = np.linalg.svd(np.concatenate([F[:, :leading], inside], 1), full_matrices=False)
    U_r, s_r, _ = np.linalg.svd(F[:, leading:] - inside, full_matrices=False)
    k = n_keep - leading
    return (np.concatenate([signed(U_l[:, :leading]), signed(U_r[:, :k])], 1),
            np.concatenate([s_l[:leading] ** 2, s_r[:k] ** 2]))


__all__ = ["scaled_mean_rank", "signed", "principal_modes"]
