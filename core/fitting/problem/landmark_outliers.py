"""Target landmarks no pose of the model explains: gross errors (a point put on the wrong
feature, a detector's slip onto the background) found before the fit and dropped with a note
naming each, so that one bad point cannot drag the pose.

Test: an affine camera x = A·X + t (2×3 A and t: any rotation, distance, scale, aspect and a
shear — more than a pose can do, so that it never blames a pose) maps the model's landmarks
(mean shape, mm) to the target's (pixels). It is fitted by least median of squares: over up to
:data:`SUBSETS` random 4-point subsets (seeded: the same answer every time) the one whose
median residual is smallest. A landmark is inconsistent when its residual under that fit
exceeds both :data:`OUTLIER_FRACTION` of the face's size in the photo (twice the median
distance of the target landmarks from their median) and 5 robust standard deviations of the
residuals. The camera is refined on the median fit's inliers together with the first shape and
expression modes (prior N(0, 1)), so that an open mouth or a long chin is explained, not
blamed; the bound stays loose on purpose. With fewer than :data:`MIN_POINTS` landmarks nothing
is checked (any 4 points fit exactly; too few others to judge by).
"""
from __future__ import annotations

import numpy as np

MIN_POINTS = 7
SUBSETS = 300
OUTLIER_FRACTION = 0.3


def _affine(X, x):
    """Least-squares (A | t) of x ≈ [X, 1] W, W (4, 2); None when the points are degenerate."""
    H = np.hstack([X, np.ones((len(X), 1))])
    if np.linalg.matrix_rank(H, tol=1e-6 * max(1.0, np.abs(H).max())) < 4:
        return None
    return np.linalg.lstsq(H, x, rcond=None)[0]


def inconsistent_landmarks(model_points, target_points, modes=None, seed: int = 0):
    """Indices of the target landmarks (k, 2 pixels) that the model's landmarks (k, 3) under no
    affine camera explain (module docstring), and their residuals in pixels. ``modes`` (3k, M):
    the landmarks' shape and expression modes (per standard deviation), fitted with the camera
    on the median fit's inliers (prior N(0, 1)), so a face far from the mean is not blamed."""
    X0 = np.asarray(model_points, np.float64)
    x = np.asarray(target_points, np.float64)
    k = len(x)
    if k < MIN_POINTS:
        return [], []
    H = np.hstack([X0, np.ones((k, 1))])
    rng = np.random.default_rng(seed)
    best, best_median = None, np.inf
    for _ in range(SUBSETS):
        subset = rng.choice(k, 4, replace=False)
        W = _affine(X0[subset], x[subset])
        if W is None:
            continue
        median = float(np.median(np.linalg.norm(H @ W - x, axis=1)))
        if median < best_median:
            best, best_median = W, median
    if best is None:
        return [], []
    face = 2.0 * float(np.median(np.linalg.norm(x - np.median(x, axis=0), axis=1)))
    X, W = X0, best
    residual = np.linalg.norm(H @ W - x, axis=1)
    inliers = residual <= 2.5 * best_median + 1e-9
    B = None if modes is None or not np.size(modes) else np.asarray(modes, np.float64).reshape(k, 3, -1)
    for _ in range(4):                                    # camera, modes, the inliers again, …
        refit = _affine(X[inliers], x[inliers])
        if refit is None:
            break
        W = refit
        if B is not None:
            A, t = W[:3].T, W[3]                          # x ≈ A X + t
            J = np.einsum("ij,kjm->kim", A, B)[inliers].reshape(-1, B.shape[2])
            r = (x - (X0 @ A.T + t))[inliers].reshape(-1)
            noise = (0.02 * face) ** 2                    # landmark noise (px²) against the N(0, 1) prior
            c = np.linalg.solve(J.T @ J + noise * np.eye(J.shape[1]), J.T @ r)
            X = X0 + B @ c
        residual = np.linalg.norm(np.hstack([X, np.ones((k, 1))]) @ W - x, axis=1)
        bound = max(OUTLIER_FRACTION * face, 5.0 * 1.4826 * float(np.median(residual)))
        inliers = residual <= bound
    bound = max(OUTLIER_FRACTION * face, 5.0 * 1.4826 * float(np.median(residual)))
    bad = np.flatnonzero(residual > bound)
    return bad.tolist(), residual[bad].tolist()


def drop_inconsistent(model, landmarks, photo_size=None, n_modes: int = 10):
    """``landmarks`` (TLMS) without the inconsistent ones among the visible ones the model knows
    and, with ``photo_size`` (W, H), inside the photo (those outside are skipped later with their
    own note); the model's first ``n_modes`` shape and expression modes are taken into account.
    Returns (the landmarks, a note naming each dropped one or None)."""
    from .landmark_model import LandmarkModel
    W, H = photo_size if photo_size is not None else (np.inf, np.inf)
    usable = [i for i, lm in enumerate(landmarks)
              if lm.visible and lm.name in model.landmarks and np.all(np.isfinite(lm.point[:2]))
              and -1 <= lm.point[0] <= W and -1 <= lm.point[1] <= H]
    if len(usable) < MIN_POINTS:
        return list(landmarks), None
    lm_model = LandmarkModel(model, [landmarks[i].name for i in usable])
    modes = np.hstack([lm_model.basis[:, :n_modes], lm_model.expression_basis[:, :n_modes]])
    x = np.array([landmarks[i].point[:2] for i in usable], np.float64)
    bad, residual = inconsistent_landmarks(lm_model.mean, x, modes)
    if not bad:
        return list(landmarks), None
    dropped = {usable[j] for j in bad}
    names = ", ".join(f"{landmarks[usable[j]].name} ({r:.0f} px off)" for j, r in zip(bad, residual))
    note = (f"{len(bad)} target landmark{'s' if len(bad) > 1 else ''} inconsistent with the others under any pose "
            f"{'were' if len(bad) > 1 else 'was'} skipped: {names}")
    return [lm for i, lm in enumerate(landmarks) if i not in dropped], note
