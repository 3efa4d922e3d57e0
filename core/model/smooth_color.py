"""A colour model for face models that have none (ICT-FaceKit, the Surrey Face Model, FLAME).

A shape-only model cannot be fitted to a photo without an albedo, and the fit, the de-lit
texture and the inspection modes need one with a prior. This one is a Gaussian model on the
surface, in the PCA layout every model has:

* **mean** and **global skin-tone modes** — the Monk Skin Tone swatches spread in the hue of
  measured facial skin (:mod:`.skin_tones`: mean 0.68, 0.57, 0.50 in the photo's sRGB values,
  σ 0.57, 0.085, 0.043), the same on every vertex: every swatch of the scale, the lightest and
  the darkest, and every measured facial skin centroid lies within 2σ;
* **a smooth albedo field** — a Gaussian process on the surface with a Matérn-like spectrum over
  the Laplace–Beltrami eigenfunctions φᵢ of the mesh (cotangent weights, lumped vertex areas;
  eigenvalues λᵢ in 1/mm²): weight wᵢ ∝ (1 + λᵢ ℓ²)⁻², ℓ = ``length`` mm, scaled so that the
  field's area-averaged variance is ``sdev``² per channel (default 0.04), channels independent.

The field's constant part is left to the skin-tone modes (which hold every constant colour) and
the rest diagonalised once for one channel (an SVD), used for each channel alike: the basis is
orthonormal in the vertex-interleaved layout, the variances are exact, and each spatial mode is one
channel's — so an albedo scaled per channel stays in the span (the albedo–light ridge's moves are
exact: :class:`core.fitting.mcmc.proposals.AlbedoRidge`). ``n_components`` keeps the largest
(3 + a multiple of 3 keeps the channels' modes whole). The photo texture (``texture``) then supplies detail the prior does not have.

Reproducible: the same mesh gives the same model, bit for bit — the eigensolver starts from a
fixed vector (ARPACK's default start is random) and every eigenvector and basis column is given
the sign that makes its largest entry positive (:data:`SOLVER`, recorded in a converted model's
provenance).
"""
from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import ArpackError, eigsh

from ..errors import ModelFileError, MomoError
from .morphable import PCAModel
from .skin_tones import skin_tone_modes

SKIN_ALBEDO, SKIN_AXES, SKIN_VARIANCES = skin_tone_modes()
NOISE_VARIANCE = 1e-6
SOLVER = ("scipy.sparse.linalg.eigsh, shift-invert at -1e-8·max|L_ii|, start vector all ones; "
          "eigenvectors and SVD columns signed so that their largest entry is positive")


def canonical_signs(columns: np.ndarray) -> np.ndarray:
    """``columns`` (n, k) with each column's sign chosen so that its entry of largest magnitude
    (the first such) is positive: an eigen- or singular vector's sign is arbitrary."""
    if columns.size == 0:
        return columns
    peaks = columns[np.argmax(np.abs(columns), axis=0), np.arange(columns.shape[1])]
    return columns * np.where(peaks < 0, -1.0, 1.0)


def prior_record(length: float = 25.0, sdev: float = 0.04, n_functions: int = 40) -> dict:
    """What a converted model's provenance records of its colour prior: the model and its solver."""
    return {"color_model": "Monk skin tones + smooth albedo prior (core/model/smooth_color.py); the source has none",
            "color_prior": {"length_mm": length, "sdev": sdev, "functions": n_functions, "solver": SOLVER}}


def cotangent_laplacian(points, triangles):
    """(L, areas): the cotangent Laplacian (N, N), symmetric positive semi-definite, and the
    lumped vertex areas (N,) (a third of each incident triangle's area), in the points' units."""
    P = np.asarray(points, np.float64)
    T = np.asarray(triangles, np.int64)
    n = len(P)
    L_rows, L_cols, L_vals = [], [], []
    a, b, c = P[T[:, 0]], P[T[:, 1]], P[T[:, 2]]
    double_area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    safe = np.maximum(double_area, 1e-12)
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        # the angle at corner k faces the edge (i, j)
        u, v = P[T[:, i]] - P[T[:, k]], P[T[:, j]] - P[T[:, k]]
        cot = np.einsum("ij,ij->i", u, v) / safe
        L_rows += [T[:, i], T[:, j]]
        L_cols += [T[:, j], T[:, i]]
        L_vals += [-0.5 * cot, -0.5 * cot]
    W = sparse.coo_matrix((np.concatenate(L_vals), (np.concatenate(L_rows), np.concatenate(L_cols))),
                          shape=(n, n)).tocsr()
    L = W - sparse.diags(np.asarray(W.sum(axis=1)).ravel())
    areas = np.bincount(T.ravel(), weights=np.repeat(double_area / 6.0, 3), minlength=n)
    return L, areas


def surface_eigenfunctions(points, triangles, k: int):
    """The k smoothest Laplace–Beltrami eigenpairs (λ (k,) 1/unit², φ (N, k) area-orthonormal)."""
    L, areas = cotangent_laplacian(points, triangles)
    used = areas > 0
    if used.sum() < k + 2:
        raise MomoError(f"the mesh has {int(used.sum())} vertices in triangles; a smooth colour model of "
                        f"{k} functions needs more")
    idx = np.flatnonzero(used)
    Lu = L[idx][:, idx]
    M = sparse.diags(areas[idx])
    shift = -1e-8 * float(abs(Lu.diagonal()).max())
    try:
        lam, phi_u = eigsh(Lu, k=k, M=M, sigma=shift, which="LM", v0=np.ones(len(idx)))
    except (ArpackError, RuntimeError, ValueError, np.linalg.LinAlgError) as e:   # a degenerate mesh
        raise MomoError(f"the mesh's surface has no smooth eigenfunctions for the colour prior (degenerate "
                        f"triangles?): {' '.join(str(e).split())[:120]}") from None
    if not (np.isfinite(lam).all() and np.isfinite(phi_u).all()):
        raise MomoError("the mesh's surface gives non-finite eigenfunctions for the colour prior "
                        "(degenerate triangles?)")
    order = np.argsort(lam, kind="stable")
    phi = np.zeros((len(points), k))
    phi[idx] = canonical_signs(phi_u[:, order])
    return np.maximum(lam[order], 0.0), phi, areas


def smooth_color_model(points, triangles, n_components: int = 40, length: float = 25.0,
                       sdev: float = 0.04, n_functions: int = 40, source: str = "") -> PCAModel:
    """The colour model described above for a mesh in mm (points (N, 3), triangles (M, 3));
    ``source``: the file the mesh is from, named in an error."""
    try:
        return _smooth_color_model(points, triangles, n_components, length, sdev, n_functions)
    except MomoError as e:
        if not source:
            raise
        raise ModelFileError(source, "mesh", str(e)) from None


def _smooth_color_model(points, triangles, n_components, length, sdev, n_functions) -> PCAModel:
    P = np.asarray(points, np.float64)
    n = len(P)
    lam, phi, areas = surface_eigenfunctions(P, triangles, n_functions)
    w = (1.0 + lam * length * length) ** -2
    w *= sdev * sdev * areas.sum() / w.sum()
    # one channel's field (covariance F Fᵀ) without its constant part — the skin tones' modes hold
    # the constant fields — diagonalised once and used for each channel alike
    F = phi * np.sqrt(w)
    F = F - F.mean(0)
    U, s, _ = np.linalg.svd(F, full_matrices=False)
    U = canonical_signs(U[:, s > 1e-9 * s[0]])
    s = s[s > 1e-9 * s[0]]
    columns = [np.kron(np.ones(n) / np.sqrt(n), axis) for axis in SKIN_AXES.T]
    variances = list(SKIN_VARIANCES * n)
    for j in range(U.shape[1]):
        for ch in range(3):
            e = np.zeros(3)
            e[ch] = 1.0
            columns.append(np.kron(U[:, j], e))
            variances.append(s[j] ** 2)
    order = np.argsort(-np.asarray(variances), kind="stable")[:n_components]
    B = np.stack(columns, axis=1)[:, order]
    return PCAModel(np.tile(SKIN_ALBEDO, n), B, np.asarray(variances)[order], NOISE_VARIANCE)
