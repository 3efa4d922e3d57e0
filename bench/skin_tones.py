"""Light and dark skin on the built-in face, in model: how far each colour model's cheeks are from
every Monk swatch (σ), and what a fit reaches on faces whose cheeks have a swatch's albedo.

    .venv/bin/python bench/skin_tones.py [--level low] [--components 30] [--iterations 600]
                                         [--mode-finder] [--mst 2,6,9] [--json out.json]

Per colour model (the default one and ``synth --skin-tones``): the standardised distance of least
norm at which the cheeks' mean albedo is each MST swatch; then per swatch a target (the face at
yaw 0.3, 128², an SH light of DC 1 and a first band ±0.3, the cheeks' coefficients of least norm,
the rest of the face at the mean) fitted from the landmarks (the chain alone unless
``--mode-finder``): the cheeks' fitted albedo against the truth's and the light's DC term.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from _common import package

package()
from momo_prt.core import synthetic  # noqa: E402
from momo_prt.core.fitting.problem.options import FitOptions  # noqa: E402
from momo_prt.core.fitting.problem.setup import FitSetup  # noqa: E402
from momo_prt.core.fitting.running.run import FitRun  # noqa: E402
from momo_prt.core.model.skin_tones import monk_albedos  # noqa: E402
from momo_prt.core.render.renderer import MoMoRenderer  # noqa: E402


def fit(face, cheeks, albedo, args):
    model = face.truncate(10, args.components, 0).neutral()
    img, lms, truth = synthetic.skin_tone_target(model, cheeks, albedo)
    o = FitOptions(iterations=args.iterations, landmark_iterations=200, n_shape=10, n_color=args.components,
                   n_expression=0, mode_finder=args.mode_finder)
    t0 = time.perf_counter()
    run = FitRun(FitSetup(model, img, lms, o))
    run.run()
    r = MoMoRenderer(model)
    cheek = lambda p: r.colors(p.momo).reshape(-1, 3)[cheeks].mean(0)      # noqa: E731
    return {"sigma": round(float(np.linalg.norm(truth.momo.color)), 2), "true": np.round(cheek(truth), 3).tolist(),
            "fitted": np.round(cheek(run.best), 3).tolist(),
            "light_dc": np.round(run.best.environment_map.array[0], 2).tolist(),
            "seconds": round(time.perf_counter() - t0, 1)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--level", default="low", choices=("low", "medium", "high"))
    ap.add_argument("--components", type=int, default=30)
    ap.add_argument("--iterations", type=int, default=600)
    ap.add_argument("--mode-finder", action="store_true")
    ap.add_argument("--mst", default="2,6,9")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    ao = lambda p, t, n: 0.75 + 0.25 * np.tanh(n[:, 2])      # noqa: E731
    cheeks = synthetic.cheek_vertices(args.level)
    out = {}
    for name, skin in (("default", False), ("skin tones", True)):
        face = synthetic.synthesize(args.level, 0, ao, skin_tones=skin).deluminated
        reach = [round(float(np.linalg.norm(synthetic.cheek_coefficients(face.color, cheeks, a))), 2)
                 for a in monk_albedos()]
        print(f"{name}: σ of MST 1–10 on the cheeks", reach)
        out[name] = {"reach_sigma": reach, "fits": {}}
        for k in (int(m) for m in args.mst.split(",")):
            res = fit(face, cheeks, monk_albedos()[k - 1], args)
            out[name]["fits"][f"MST {k}"] = res
            print(f"  MST {k}: true {res['true']} fitted {res['fitted']} light DC {res['light_dc']} ({res['seconds']} s)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
