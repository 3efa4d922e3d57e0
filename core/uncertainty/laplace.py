"""The fit's posterior linearised at given parameters (Laplace approximation): what a perfectly
mixing sampler would show there, as an independent check of the sampled spreads.

Parameters: the shape coefficients, and with ``with_pose`` also the pose angles (yaw, pitch,
roll; rad), the translation (mm) and the focal length (mm). Information matrix

    Λ = prior + J_lᵀJ_l / σ_l² + J_iᵀJ_i / (σ² · T)

with central-difference Jacobians of the visible landmarks' window positions (J_l, px) and of
the rendered RGB (J_i; only pixels on the face in both renderings), T = image pixels / effective
pixels (the sampling phase's temperature), the prior N(0, I) on the shape and, for the focal
length, the sampling phase's log-normal prior as a Gaussian of std ``FOCAL_LOG_SDEV``·f at f
(none on the angles and the translation). The light, the colour and the camera's other
parameters stay fixed. Per-vertex std of the position (√ of the trace of each vertex's 3 × 3
covariance) in the placed frame (core/uncertainty/posterior.py: turned by the pose, centred) and in the
model frame.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..model.priors import FOCAL_LOG_SDEV
from ..render import projection


# central-difference steps: shape (prior std units), angles (rad), translation (mm), focal length (mm)
SHAPE_STEP, ANGLE_STEP, SHIFT_STEP, DEPTH_STEP, FOCAL_STEP = 0.02, 1e-3, 0.5, 2.0, 0.01


def _with_vector(truth, x, K, with_pose):
    p = truth.with_momo(truth.momo.copy_with(shape=tuple(x[:K])))
    if not with_pose:
        return p
    yaw, pitch, roll, tx, ty, tz, f = x[K:]
    return p.with_pose(replace(truth.pose, translation=(tx, ty, tz), yaw=yaw, pitch=pitch, roll=roll)).with_camera(
        replace(truth.camera, focal_length=f))


def _frames(model, p):
    x = model.shape_points(p.momo.shape, None)
    turned = x @ projection.model_view(p)[:3, :3].T
    return turned - turned.mean(0), x


def laplace_position_std(renderer, params, landmark_names, effective_pixels, with_pose=True,
                         pixel_sdev=0.043, lm_sdev=2.0) -> dict:
    """{effective pixels: {"placed": (N,), "model": (N,)}} per-vertex std of the posterior
    linearised at ``params`` (see the module docstring) for each entry of ``effective_pixels``
    (None: the landmarks and the prior only, no image term)."""
    model = renderer.model
    K = len(params.momo.shape)
    P = params.pose
    x0 = np.asarray(params.momo.shape, np.float64)
    steps = [SHAPE_STEP] * K
    if with_pose:
        x0 = np.concatenate([x0, [P.yaw, P.pitch, P.roll, *P.translation, params.camera.focal_length]])
        steps += [ANGLE_STEP] * 3 + [SHIFT_STEP] * 2 + [DEPTH_STEP, FOCAL_STEP]
    Ji, Jl, Jp, Jm = [], [], [], []
    for k, h in enumerate(steps):
        e = np.zeros_like(x0)
        e[k] = h
        hi, lo = _with_vector(params, x0 + e, K, with_pose), _with_vector(params, x0 - e, K, with_pose)
        ih, il = renderer.render(hi), renderer.render(lo)
        d = (ih[..., :3] - il[..., :3]) / (2 * h)
        d[~((ih[..., 3] > 0) & (il[..., 3] > 0))] = 0.0          # pixels on the face either side
        Ji.append(d.ravel())
        Jl.append(((renderer.landmark_window(hi, landmark_names)[1][:, :2]
                    - renderer.landmark_window(lo, landmark_names)[1][:, :2]) / (2 * h)).ravel())
        (ph, mh), (pl, ml) = _frames(model, hi), _frames(model, lo)
        Jp.append((ph - pl) / (2 * h))
        Jm.append((mh - ml) / (2 * h))
    Ji, Jl = np.array(Ji).T, np.array(Jl).T
    Jp, Jm = np.array(Jp).transpose(1, 2, 0), np.array(Jm).transpose(1, 2, 0)
    prior = np.zeros(x0.size)
    prior[:K] = 1.0
    if with_pose:
        prior[-1] = 1.0 / (FOCAL_LOG_SDEV * params.camera.focal_length) ** 2
    pixels = params.image_size.width * params.image_size.height
    out = {}
    for n in effective_pixels:
        info = np.diag(prior) + Jl.T @ Jl / lm_sdev ** 2
        if n is not None:
            info = info + Ji.T @ Ji / pixel_sdev ** 2 / (pixels / n)
        C = np.linalg.inv(info)
        out[n] = {frame: np.sqrt(np.einsum("vip,pq,viq->v", J, C, J)) for frame, J in (("placed", Jp), ("model", Jm))}
    return out


__all__ = ["laplace_position_std"]
