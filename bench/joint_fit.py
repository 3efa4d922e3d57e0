"""Several photos of one person: the joint fit against single-view fits, and its speed.

    .venv/bin/python bench/joint_fit.py [--faces 5] [--seed 100] [--iterations 300] [--json out.json]
                                        [--variant in-model|out-of-model]

Targets: the built-in face (low mesh, 12 shape and 12 colour components, neutral), a random face
(coefficients N(0, 1), seeded ``--seed`` + k) rendered from yaw −0.6, 0 and +0.6 (pitch
N(0, 0.05)) at 128², each under its own random grey SH light, over a flat background; landmarks
those the camera sees. Per face: the three single-view fits and the joint fit, all with the
mode finder and ``--iterations`` image iterations per photo, seed 1. Errors against the true
shape: mean vertex distance (mm) over the face, and over the vertices a view does not see (its
far side: ``MoMoRenderer.vertex_visibility``) — for a single fit its own view's, for the joint
fit every view's. Speed: image-chain iterations per second (mode finder off, 2,000 iterations
per photo) of one photo alone and of the three jointly (an iteration of the joint chain moves one
photo, or the identity on all three), medians of 3 runs.

``--variant out-of-model``: the faces have 24 shape and 24 colour components (12 of each fitted)
and the photos N(0, 0.01²) sensor noise, rounded to 8 bits; errors against that truth.
"""
from __future__ import annotations

import argparse
import json
import time
import warnings

import numpy as np

from _common import package

YAWS = (-0.6, 0.0, 0.6)


def views(model, seed, options, n=12, out_of_model=False):
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.render.params import MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
    from momo_prt.core.render.renderer import MoMoRenderer
    rng = np.random.default_rng(seed)
    shape, color = tuple(rng.normal(0, 1, n)), tuple(rng.normal(0, 1, n))
    if out_of_model:        # components the fit does not have, and sensor noise
        shape, color = shape + tuple(rng.normal(0, 1, n)), color + tuple(rng.normal(0, 1, n))
    noise = np.random.default_rng(seed + 1000)
    r = MoMoRenderer(model)
    setups, seen = [], []
    for yaw in YAWS:
        L = np.zeros((9, 3))
        L[0], L[1:4] = 1.0, rng.normal(0, 0.3, (3, 1))
        p = RenderParameter.default_square().fit_to_image_size(128, 128).with_pose(
            Pose(1.0, (0, 0, -1000), yaw=yaw, pitch=float(rng.normal(0, 0.05)))).with_environment_map(
            SphericalHarmonicsLight(L)).with_momo(MoMoInstance(shape, color))
        img = r.render(p)
        img[img[..., 3] == 0, :3] = 0.4
        img[..., 3] = 1.0
        if out_of_model:
            img[..., :3] = np.round(np.clip(img[..., :3] + noise.normal(0, 0.01, img[..., :3].shape), 0, 1) * 255) / 255
        setups.append(FitSetup(model, img, [lm for lm in r.render_landmarks(p, occlusion=True) if lm.visible], options))
        seen.append(r.vertex_visibility(p))
    return setups, shape, seen


def errors(model, fitted, truth, seen):
    d = np.linalg.norm(model.instance(fitted).points - model.instance(truth).points, axis=1)
    return float(d.mean()), [float(d[~s].mean()) for s in seen]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--faces", type=int, default=5)
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--iterations", type=int, default=300)
    ap.add_argument("--json")
    ap.add_argument("--variant", choices=("in-model", "out-of-model"), default="in-model")
    args = ap.parse_args()
    package()
    warnings.simplefilter("ignore")
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.running.run import run_fit
    from momo_prt.core.synthetic import synthesize
    model = synthesize("low", 0, lambda p, t, n: 0.75 + 0.25 * np.tanh(n[:, 2])).face.neutral()
    opts = FitOptions(iterations=args.iterations, landmark_iterations=200, n_shape=12, n_color=12, seed=1,
                      mode_finder=True)
    rows = []
    for k in range(args.faces):
        setups, truth, seen = views(model, args.seed + k, opts, out_of_model=args.variant == "out-of-model")
        t0 = time.perf_counter()
        singles = [errors(model, run_fit(s).best.momo.shape, truth, [seen[v]]) for v, s in enumerate(setups)]
        t1 = time.perf_counter()
        joint = errors(model, run_fit(setups).best[0].momo.shape, truth, seen)
        t2 = time.perf_counter()
        row = {"seed": args.seed + k, "single": [e for e, _ in singles], "single_far": [f[0] for _, f in singles],
               "joint": joint[0], "joint_far": joint[1], "single_seconds": round(t1 - t0, 1),
               "joint_seconds": round(t2 - t1, 1)}
        rows.append(row)
        print(f"seed {row['seed']}: single views {['%.2f' % e for e in row['single']]} mm (far side "
              f"{['%.2f' % e for e in row['single_far']]}), joint {row['joint']:.2f} mm (far sides "
              f"{['%.2f' % e for e in row['joint_far']]}); {row['single_seconds']} s for the three, "
              f"{row['joint_seconds']} s joint", flush=True)
    best_single = [min(r["single"]) for r in rows]
    summary = {"median_best_single_mm": float(np.median(best_single)),
               "median_single_mm": float(np.median([e for r in rows for e in r["single"]])),
               "median_joint_mm": float(np.median([r["joint"] for r in rows])),
               "median_single_far_mm": float(np.median([e for r in rows for e in r["single_far"]])),
               "median_joint_far_mm": float(np.median([e for r in rows for e in r["joint_far"]]))}
    # speed: the chain alone
    fast = FitOptions(iterations=2000, landmark_iterations=0, n_shape=12, n_color=12, seed=1, mode_finder=False,
                      with_pose_initialization=False)
    setups, _, _ = views(model, args.seed, fast)
    speed = {}
    for name, run in (("one photo", lambda: run_fit(setups[1])), ("three photos", lambda: run_fit(setups))):
        times = []
        for _ in range(3):
            t = time.perf_counter()
            run()
            times.append(time.perf_counter() - t)
        iterations = 2000 * (3 if name == "three photos" else 1)
        speed[name] = iterations / float(np.median(times))
    summary["iterations_per_second"] = speed
    summary["speed_ratio"] = speed["three photos"] / speed["one photo"]
    print(json.dumps(summary, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "summary": summary}, f, indent=1)


if __name__ == "__main__":
    main()
