"""Out of the model: the 33 named landmarks against the detector's dense face mesh, with the
chain and with the mode finder — shape and expression errors against the truth.

    .venv/bin/python bench/dense_landmarks.py [--faces 4] [--seed 300] [--iterations 2000] [--yaw 0.4]
                                              [--variants named,dense,...] [--json out.json]

Targets: the built-in face (low mesh, with its dense correspondence, :mod:`core.detection.correspondence`),
a random face with 24 shape and 24 colour components and 5 expression components (N(0, 1) each,
seeded ``--seed`` + k) of which the fit has 12, 12 and 5; yaw uniform in ±``--yaw`` (0.4) rad, pitch
N(0, 0.05); an SH light with DC 1 and a random first band; 256², over a photo's background (the
astronaut's upper left corner, resized), N(0, 0.01²) sensor noise, 8 bits. The landmarks are
*detected* on each target by the offline detector (as on a photo), not projected. Per target and
variant two fits (seed 1), chain alone and with the mode finder (``+mode``); variants: ``named``
the named landmarks, ``dense`` named + dense with the face's outline sliding on the silhouette,
``dense-outline`` the same without the outline (``contour=False``). Errors:
mean vertex distance (mm) of the fitted identity to the true one (``shape``), and of the fitted
expression's displacement to the true one's (``expression``).
"""
from __future__ import annotations

import argparse
import json
import os
import time
import warnings

import numpy as np

from _common import REPO, package


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--faces", type=int, default=4)
    ap.add_argument("--seed", type=int, default=300)
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--yaw", type=float, default=0.4)
    ap.add_argument("--variants", default="named,dense-outline,dense")
    ap.add_argument("--json")
    a = ap.parse_args()
    package()
    warnings.simplefilter("ignore")
    from PIL import Image
    from momo_prt.core.detection import correspondence, detector
    from momo_prt.core.model.mesh_names import is_dense
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.fitting.running.run import run_fit
    from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
    from momo_prt.core.render.renderer import MoMoRenderer
    from momo_prt.core.synthetic import synthesize
    full = synthesize("low", 0, lambda p, t, n: 0.75 + 0.25 * np.tanh(n[:, 2])).face
    full = correspondence.with_dense_landmarks(full, correspondence.build(full, detector.mesh_and_facing))
    truth_model = full.truncate(24, 24, 5)
    fit_model = full.truncate(12, 12, 5)
    r = MoMoRenderer(truth_model)
    photo = Image.open(os.path.join(REPO, ".cache", "data", "astronaut.png")).convert("RGB").crop((0, 0, 160, 160))
    background = np.asarray(photo.resize((256, 256)), np.float64) / 255
    rows = []
    for k in range(a.faces):
        rng = np.random.default_rng(a.seed + k)
        shape, color, expr = rng.normal(0, 1, 24), rng.normal(0, 1, 24), rng.normal(0, 1, 5)
        L = np.zeros((9, 3))
        L[0], L[1:4] = 1.0, rng.normal(0, 0.25, (3, 1))
        p = RenderParameter.default_square().with_image_size(ImageSize(256, 256)).with_pose(
            Pose(1.0, (0, 0, -1000), yaw=float(rng.uniform(-a.yaw, a.yaw)), pitch=float(rng.normal(0, 0.05)))
        ).with_environment_map(SphericalHarmonicsLight(L)).with_momo(MoMoInstance(tuple(shape), tuple(color), tuple(expr)))
        img = r.render(p)
        rgb = np.where(img[..., 3:] > 0, img[..., :3], background)
        rgb = np.round(np.clip(rgb + rng.normal(0, 0.01, rgb.shape), 0, 1) * 255) / 255
        target = np.concatenate([rgb, np.ones((256, 256, 1))], axis=2)
        lms = detector.detect(rgb, names=set(fit_model.landmarks)).tlms()
        true_points = truth_model.instance(shape, None).points
        true_expr = truth_model.instance(shape, None, expr).points - true_points
        row = {"seed": a.seed + k, "yaw": round(p.pose.yaw, 3)}
        for variant, mode in [(v, m) for v in a.variants.split(",") for m in (False, True)]:
            use = [l for l in lms if variant != "named" or not is_dense(l.name)]
            o = FitOptions(iterations=a.iterations, n_shape=12, n_color=12, n_expression=5, seed=1, mode_finder=mode,
                           contour=variant != "dense-outline")
            t0 = time.perf_counter()
            best = run_fit(FitSetup(fit_model, target, use, o)).best
            seconds = time.perf_counter() - t0
            fitted = fit_model.instance(best.momo.shape, None).points
            fitted_expr = fit_model.instance(best.momo.shape, None, best.momo.expression).points - fitted
            key = f"{variant}{'+mode' if mode else ''}"
            row[key] = {"shape_mm": round(float(np.linalg.norm(fitted - true_points, axis=1).mean()), 3),
                        "expression_mm": round(float(np.linalg.norm(fitted_expr - true_expr, axis=1).mean()), 3),
                        "landmarks": len(use), "seconds": round(seconds, 1)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    summary = {key: {m: float(np.median([r[key][m] for r in rows])) for m in ("shape_mm", "expression_mm")}
               for key in [f"{v}{m}" for v in a.variants.split(",") for m in ("", "+mode")]}
    print(json.dumps(summary, indent=1))
    if a.json:
        json.dump({"rows": rows, "median": summary}, open(a.json, "w"), indent=1)


if __name__ == "__main__":
    main()
