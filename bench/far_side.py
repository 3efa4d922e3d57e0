"""The far-side check, taken apart: at yaw 0.6, is the part of the face the camera does not
see more uncertain than the part it sees — in the sampled posterior, and in the posterior's
linearisation (Laplace) at the truth?

    .venv/bin/python bench/far_side.py [--targets 3] [--components 60] [--effective-pixels 8,32,256,2048] [--mode-finder]
                                       [--refine]

Targets: the built-in face (low mesh, ``--components`` shape and 10 colour components, no
expression), coefficients N(0, 1), yaw 0.6 rad, a random SH light, 128², the landmarks a detector
would see (``render_landmarks(occlusion=True)``). Vertices are split by the truth's
``vertex_visibility`` into seen and hidden (occluded, facing away or beyond the silhouette).

Per target it prints (medians over the vertices of each part, mm):

* **sampled**: the fit with the default sampling settings (8 effective pixels, burn-in 2000,
  100 samples every 20th state) — position std of seen / hidden vertices in the placed frame
  (core/uncertainty/posterior.py) and in the model frame, and the true error of the placed posterior mean;
* **Laplace with the pose** (``core.uncertainty.laplace``): the posterior of shape, angles, translation and
  focal length (with the sampling phase's focal-length prior) linearised at the truth, at each
  effective pixel count: std of seen / hidden vertices in the placed frame, and in the model frame;
* **Laplace**: the shape posterior alone linearised at the truth, everything else fixed — per-vertex
  std (model frame) of seen / hidden vertices for landmarks only, each effective pixel count, and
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


def refine(model, renderer, img, landmarks, start, sdev=0.043, lm_sdev=2.0):
    """Gauss–Newton (trust region, finite-difference Jacobian) on pixel, landmark and prior
    residuals over shape, colour, pose, focal length and light, from ``start``."""
    import numpy as np
    from scipy.optimize import least_squares
    from momo_prt.core.render.params import MoMoInstance, Pose, SphericalHarmonicsLight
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
    """The benchmark as one linear script: its options, then each measurement printed as it is made."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--targets", type=int, default=3)
    ap.add_argument("--components", type=int, default=60)
    ap.add_argument("--effective-pixels", default="8,32,256,2048")
    ap.add_argument("--refine", action="store_true")
    ap.add_argument("--mode-finder", action="store_true", help="fits with the mode finder (the chain starts at the mode)")
    a = ap.parse_args()
    package()
    import numpy as np
    from momo_prt.core.uncertainty import posterior as un
    from momo_prt.core.fitting.problem.evaluators import ImageEvaluator
    from momo_prt.core.uncertainty.laplace import laplace_position_std
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.fitting.running.run import run_fit
    from momo_prt.core.render.renderer import MoMoRenderer
    from momo_prt.core.synthetic import synthesize
    model = synthesize("low", 0, lambda p, t, n: 0.75 + 0.25 * np.tanh(n[:, 2])).face.truncate(
        a.components, 10, 0).neutral()
    renderer = MoMoRenderer(model)
    eff = [float(x) for x in a.effective_pixels.split(",")]
    print(f"built-in low face, {model.shape.rank} shape / {model.color.rank} colour components, yaw 0.6, 128²; "
          "std and error: medians over the seen / hidden vertices (mm)")
    for seed in range(a.targets):
        t0 = time.perf_counter()
        img, lms, truth, seen = un.far_side_target(model, seed)
        o = FitOptions(iterations=1000, landmark_iterations=300, n_shape=model.shape.rank, n_color=10,
                       n_expression=0, seed=1, samples=100, sample_every=20, mode_finder=a.mode_finder)
        res = run_fit(FitSetup(model, img, lms, o))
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
        names = [lm.name for lm in lms if lm.visible]
        pixels = float(truth.image_size.width * truth.image_size.height)
        with_pose = laplace_position_std(renderer, truth, names, eff)
        print("  Laplace with the pose at the truth, placed (model frame): " + ", ".join(
            f"{n:g} px {pair(v['placed'])} ({pair(v['model'])})" for n, v in with_pose.items()))
        shape_only = laplace_position_std(renderer, truth, names, [None, *eff, pixels], with_pose=False)
        print("  Laplace of the shape alone at the truth: " + ", ".join(
            f"{'landmarks' if n is None else ('raw' if n == pixels else f'{n:g} px')} {pair(v['model'])}"
            for n, v in shape_only.items()))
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
