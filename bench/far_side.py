"""Issue 17's far-side check, taken apart: at yaw 0.6, is the part of the face the camera does not
see more uncertain than the part it sees — in the sampled posterior, and in the posterior's
linearisation (Laplace) at the truth?

    .venv/bin/python bench/far_side.py [--targets 3] [--components 60] [--effective-pixels 8,32,256,2048]
                                       [--refine]

Targets: the built-in face (low mesh, ``--components`` shape and 10 colour components, no
expression), coefficients N(0, 1), yaw 0.6 rad, a random SH light, 128², the landmarks a detector
would see (``render_landmarks(occlusion=True)``). Vertices are split by the truth's
``vertex_visibility`` into seen and hidden (occluded, facing away or beyond the silhouette).

Per target it prints (medians over the vertices of each part, mm):

* **sampled**: the fit with the default sampling settings (8 effective pixels, burn-in 2000,
  100 samples every 20th state) — position std of seen / hidden vertices in the placed frame
  (core/uncertainty.py) and in the model frame, and the true error of the placed posterior mean;
* **Laplace with the pose**: the posterior of shape, angles, translation and focal length (with
  the sampling phase's focal-length prior) linearised at the truth, at each effective pixel count:
  std of seen / hidden vertices in the placed frame, and in the model frame;
* **Laplace**: the shape posterior linearised at the true parameters with everything else fixed —
  covariance (I + J_lᵀJ_l/σ_l² + J_iᵀJ_i/(σ²·T))⁻¹ with central-difference Jacobians of the
  landmarks (J_l, σ_l = 2 px) and of the image (J_i, σ = 0.043; T = pixels / effective pixels) —
  per-vertex std of seen / hidden vertices for landmarks only and each effective pixel count, and
  raw (T = 1). This is what a perfectly mixing sampler would show at that temperature;
* **gap**: the raw image log-likelihood of the truth minus that of the fit's best (nats): how far
  the fit is from the posterior's mode; with ``--refine`` also after a Gauss–Newton
  (``scipy.optimize.least_squares``) refinement of all parameters from the best.
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace

from _common import package


def target(model, renderer, seed):
    import numpy as np
    from momo_prt.core.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
    rng = np.random.default_rng(1000 + seed)
    L = np.zeros((9, 3))
    L[0] = rng.uniform(0.8, 1.1, 3)
    L[1:4] = rng.normal(0, 0.25, (3, 1)) * np.ones(3)
    truth = RenderParameter.default_square().with_image_size(ImageSize(128, 128)).with_pose(
        Pose(1.0, (0, 0, -1000), yaw=0.6)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance(tuple(rng.normal(0, 1, model.shape.rank)), tuple(rng.normal(0, 1, model.color.rank))))
    img = renderer.render(truth)
    img[img[..., 3] == 0, :3] = [0.35, 0.4, 0.45]
    img[..., 3] = 1.0
    return img, renderer.render_landmarks(truth, occlusion=True), truth


def laplace_std(model, renderer, truth, landmarks, effective_pixels, pixel_sdev=0.043, lm_sdev=2.0, step=0.02):
    """{label: per-vertex std (N,)} of the shape posterior linearised at ``truth``."""
    import numpy as np
    from momo_prt.core.params import MoMoInstance
    K = model.shape.rank
    names = [lm.name for lm in landmarks if lm.visible]
    a0 = np.asarray(truth.momo.shape, np.float64)

    def at(a):
        p = truth.with_momo(MoMoInstance(tuple(a), truth.momo.color))
        return renderer.render(p), renderer.landmark_window(p, names)[1][:, :2]
    Ji, Jl = [], []
    for k in range(K):
        e = np.zeros(K)
        e[k] = step
        (ip, lp), (im, lm) = at(a0 + e), at(a0 - e)
        both = (ip[..., 3] > 0) & (im[..., 3] > 0)          # pixels on the face either side
        d = (ip[..., :3] - im[..., :3]) / (2 * step)
        d[~both] = 0.0
        Ji.append(d.ravel())
        Jl.append(((lp - lm) / (2 * step)).ravel())
    Ji, Jl = np.array(Ji).T, np.array(Jl).T
    basis = (np.asarray(model.shape.basis)[:, :K] * np.asarray(model.shape.std)[:K]).reshape(-1, 3, K)
    pixels = truth.image_size.width * truth.image_size.height
    out = {}
    for n in [None, *effective_pixels, float(pixels)]:
        info = np.eye(K) + Jl.T @ Jl / lm_sdev ** 2
        if n is not None:
            info = info + Ji.T @ Ji / pixel_sdev ** 2 / (pixels / n)
        C = np.linalg.inv(info)
        label = "landmarks" if n is None else ("raw" if n == pixels else f"{n:g} px")
        out[label] = np.sqrt(np.einsum("vik,kl,vil->v", basis, C, basis))
    return out


def laplace_with_pose_std(model, renderer, truth, landmarks, effective_pixels, pixel_sdev=0.043, lm_sdev=2.0):
    """{label: (placed std (N,), model-frame std (N,))} of the posterior of shape, angles,
    translation and focal length (log-normal focal prior of the sampling phase) linearised at
    ``truth``."""
    import numpy as np
    from dataclasses import replace
    from momo_prt.core import projection as pj
    from momo_prt.core.fitting.fitter import FOCAL_LOG_SDEV
    from momo_prt.core.params import MoMoInstance, Pose
    K = model.shape.rank
    names = [lm.name for lm in landmarks if lm.visible]
    P = truth.pose
    x0 = np.concatenate([truth.momo.shape, [P.yaw, P.pitch, P.roll, *P.translation, truth.camera.focal_length]])

    def at(x):
        yaw, pitch, roll, tx, ty, tz, f = x[K:]
        return truth.with_momo(MoMoInstance(tuple(x[:K]), truth.momo.color)).with_pose(
            Pose(1.0, (tx, ty, tz), yaw=yaw, pitch=pitch, roll=roll)).with_camera(replace(truth.camera, focal_length=f))

    def frames(p):
        x = model.shape_points(p.momo.shape, None)
        cam = x @ pj.model_view(p)[:3, :3].T
        return cam - cam.mean(0), x
    steps = np.concatenate([np.full(K, 0.02), [1e-3] * 3, [0.5, 0.5, 2.0, 0.01]])
    Ji, Jl, Jp, Jm = [], [], [], []
    for k, h in enumerate(steps):
        e = np.zeros_like(x0)
        e[k] = h
        hi, lo = at(x0 + e), at(x0 - e)
        ih, il = renderer.render(hi), renderer.render(lo)
        d = (ih[..., :3] - il[..., :3]) / (2 * h)
        d[~((ih[..., 3] > 0) & (il[..., 3] > 0))] = 0.0
        Ji.append(d.ravel())
        Jl.append(((renderer.landmark_window(hi, names)[1][:, :2] - renderer.landmark_window(lo, names)[1][:, :2])
                   / (2 * h)).ravel())
        (ph, mh), (pl, ml) = frames(hi), frames(lo)
        Jp.append((ph - pl) / (2 * h))
        Jm.append((mh - ml) / (2 * h))
    Ji, Jl = np.array(Ji).T, np.array(Jl).T
    Jp, Jm = np.array(Jp).transpose(1, 2, 0), np.array(Jm).transpose(1, 2, 0)
    prior = np.zeros(x0.size)
    prior[:K] = 1.0
    prior[-1] = 1.0 / (FOCAL_LOG_SDEV * truth.camera.focal_length) ** 2
    pixels = truth.image_size.width * truth.image_size.height
    out = {}
    for n in effective_pixels:
        C = np.linalg.inv(np.diag(prior) + Jl.T @ Jl / lm_sdev ** 2 + Ji.T @ Ji / pixel_sdev ** 2 / (pixels / n))
        out[f"{n:g} px"] = tuple(np.sqrt(np.einsum("vip,pq,viq->v", J, C, J)) for J in (Jp, Jm))
    return out


def refine(model, renderer, img, landmarks, start, sdev=0.043, lm_sdev=2.0):
    """Gauss–Newton (trust region, finite-difference Jacobian) on pixel, landmark and prior
    residuals over shape, colour, pose, focal length and light, from ``start``."""
    import numpy as np
    from scipy.optimize import least_squares
    from momo_prt.core.params import MoMoInstance, Pose, SphericalHarmonicsLight
    K, Kc = model.shape.rank, model.color.rank
    names = [lm.name for lm in landmarks if lm.visible]
    txy = np.array([lm.point for lm in landmarks if lm.visible])
    tgt = img[..., :3].reshape(-1, 3)

    def unpack(x):
        yaw, pitch, roll, tx, ty, tz, f = x[K + Kc:K + Kc + 7]
        return start.with_momo(MoMoInstance(tuple(x[:K]), tuple(x[K:K + Kc]))).with_pose(
            Pose(1.0, (tx, ty, tz), yaw=yaw, pitch=pitch, roll=roll)).with_camera(
            replace(start.camera, focal_length=f)).with_environment_map(
            SphericalHarmonicsLight(x[K + Kc + 7:].reshape(-1, 3)))

    def residual(x):
        p = unpack(x)
        ren = renderer.render(p).reshape(-1, 4)
        pix = (ren[:, 3:] * (ren[:, :3] - tgt)).ravel() / sdev
        lms = (renderer.landmark_window(p, names)[1][:, :2] - txy).ravel() / lm_sdev
        return np.concatenate([pix, lms, x[:K + Kc]])
    P = start.pose
    x0 = np.concatenate([start.momo.shape[:K], start.momo.color[:Kc],
                         [P.yaw, P.pitch, P.roll, *P.translation, start.camera.focal_length],
                         np.asarray(start.environment_map.coefficients, np.float64).ravel()])
    return unpack(least_squares(residual, x0, x_scale="jac", max_nfev=40, diff_step=1e-4).x)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--targets", type=int, default=3)
    ap.add_argument("--components", type=int, default=60)
    ap.add_argument("--effective-pixels", default="8,32,256,2048")
    ap.add_argument("--refine", action="store_true")
    a = ap.parse_args()
    package()
    import numpy as np
    from momo_prt.core import uncertainty as un
    from momo_prt.core.fitting.evaluators import ImageEvaluator
    from momo_prt.core.fitting.options import FitOptions
    from momo_prt.core.fitting.setup import FitSetup
    from momo_prt.core.renderer import MoMoRenderer
    from momo_prt.core.synthetic import synthesize
    model = synthesize("low", 0, lambda p, t, n: 0.75 + 0.25 * np.tanh(n[:, 2])).face.truncate(
        a.components, 10, 0).neutral()
    renderer = MoMoRenderer(model)
    eff = [float(x) for x in a.effective_pixels.split(",")]
    print(f"built-in low face, {model.shape.rank} shape / {model.color.rank} colour components, yaw 0.6, 128²; "
          "std and error: medians over the seen / hidden vertices (mm)")
    for seed in range(a.targets):
        t0 = time.perf_counter()
        img, lms, truth = target(model, renderer, seed)
        seen = renderer.vertex_visibility(truth)
        o = FitOptions(iterations=1000, landmark_iterations=300, n_shape=model.shape.rank, n_color=10,
                       n_expression=0, seed=1, samples=100, sample_every=20)
        res = FitSetup(model, img, lms, o).run()
        s = un.summarise(model, res.best, [res.samples])
        x_true = model.shape_points(truth.momo.shape, None)
        err = np.linalg.norm(s.mean_points - un.placed_points(x_true, truth.pose, res.best.pose,
                                                              model.shape_points(res.best.momo.shape, None)), axis=1)

        def pair(v):
            return f"{np.median(v[seen]):.2f} / {np.median(v[~seen]):.2f}"
        c = un.calibration(model, s, truth)
        print(f"\ntarget {seed}: {int((~seen).sum())} of {seen.size} vertices hidden, "
              f"{sum(lm.visible for lm in lms)} of {len(lms)} landmarks seen")
        print(f"  sampled (defaults): placed std {pair(s.position_std)} (model frame {pair(s.model_position_std)}), "
              f"error of the posterior mean {pair(err)}, coverage {c['coverage']:.2f} "
              f"(model frame {c['model_frame']['coverage']:.2f})")
        print("  Laplace with the pose at the truth, placed (model frame): " + ", ".join(
            f"{k} {pair(p)} ({pair(m)})" for k, (p, m) in laplace_with_pose_std(model, renderer, truth, lms, eff).items()))
        lap = laplace_std(model, renderer, truth, lms, eff)
        print("  Laplace at the truth: " + ", ".join(f"{k} {pair(v)}" for k, v in lap.items()))
        ev = ImageEvaluator(img)
        truth_ll, best_ll = ev.log_value(renderer.render(truth)), ev.log_value(renderer.render(res.best))

        def shape_error(p):
            return np.median(np.linalg.norm(model.shape_points(p.momo.shape, None)
                                            - model.shape_points(truth.momo.shape, None), axis=1))
        line = (f"  gap: truth − best raw image log-likelihood {truth_ll - best_ll:.0f} nats "
                f"(best's median shape error {shape_error(res.best):.2f} mm)")
        if a.refine:
            r = refine(model, renderer, img, lms, res.best)
            line += (f"; after a Gauss–Newton refinement {truth_ll - ev.log_value(renderer.render(r)):.0f} nats, "
                     f"{shape_error(r):.2f} mm")
        print(line + f"  [{time.perf_counter() - t0:.0f} s]", flush=True)


if __name__ == "__main__":
    main()
