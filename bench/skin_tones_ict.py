"""Light and dark skin with a real model, as a user fits a photo: ICT-FaceKit renders whose albedo
is a Monk Skin Tone swatch, on photo backgrounds, landmarks detected, fitted at the defaults.

    .venv/bin/python bench/skin_tones_ict.py [MODEL.h5] [--mst 1,3,5,7,9,10] [--variants mode,chain]
                                             [--seed 700] [--json out.json] [--figure out.png]

No dark-skinned photo is among the offline test material; these renders stand in for one. Per
swatch: a random identity (N(0, 1) in every identity mode), yaw 0.25 rad, three random ARKit
blendshapes at U(0, 0.4), its albedo the swatch on every vertex (the colour model's coefficients
of least squares: the skin-tone modes hold every constant colour), eyes and mouth rendered, under
a white SH light (DC 1, first band N(0, 0.3²)) at 512² over a crop of the astronaut photo without
her face, N(0, 0.01²) noise, 8 bits. Variants: ``mode`` (``cli.py fit``'s defaults: the mode finder,
2,000 chain iterations) and ``chain`` (``--no-mode-finder``: the chain alone, 10,000). Reported per
fit: the cheeks' fitted albedo (mean over the vertices of mesh points 205 and 425) against the
swatch, in the photo's sRGB values, and its error; the fitted light's DC term and exposure against
the truth's (1: the light does not compensate for the albedo); the landmark error; seconds.
"""
from __future__ import annotations

import argparse
import json
import os
import time
import warnings

import numpy as np

from _common import REPO, ict_model, package

CHEEKS = (205, 425)
BACKGROUND = (0, 0, 180, 180)       # the astronaut photo's flag corner, scaled to 768²


def render(model, albedo, rng, background):
    from momo_prt.core.detection import correspondence, detector
    from momo_prt.core.model.rendered_parts import with_rendered_parts
    from momo_prt.core.render.params import MoMoInstance, SphericalHarmonicsLight
    from momo_prt.core.render.renderer import MoMoRenderer
    shown = with_rendered_parts(model)
    r = MoMoRenderer(shown)
    n = model.color.mean.size // 3
    color = model.color.coefficients(np.tile(albedo, n))
    expr = np.zeros(model.expression.rank)
    expr[rng.choice(model.expression.rank, 3, replace=False)] = rng.uniform(0, 0.4, 3)
    L = np.zeros((9, 3))
    L[0], L[1:4] = 1.0, rng.normal(0, 0.3, (3, 1))
    p = correspondence.view(model, 0.25).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance(tuple(rng.normal(0, 1, model.shape.rank)), tuple(color), tuple(expr)))
    img = r.render(p)
    H, W = img.shape[:2]
    y0, x0 = rng.integers(0, background.shape[0] - H + 1), rng.integers(0, background.shape[1] - W + 1)
    rgb = np.where(img[..., 3:] > 0, img[..., :3], background[y0:y0 + H, x0:x0 + W])
    rgb = np.round(np.clip(rgb + rng.normal(0, 0.01, rgb.shape), 0, 1) * 255) / 255
    lms = detector.detect(rgb, names=set(model.landmarks)).tlms()
    truth_albedo = r.colors(p.momo).reshape(-1, 3)
    return np.concatenate([rgb, np.ones((H, W, 1))], 2), lms, p, truth_albedo


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("model", nargs="?")
    ap.add_argument("--mst", default="1,3,5,7,9,10")
    ap.add_argument("--variants", default="mode,chain")
    ap.add_argument("--seed", type=int, default=700)
    ap.add_argument("--json")
    ap.add_argument("--figure")
    a = ap.parse_args()
    a.model = a.model or ict_model()
    package()
    warnings.simplefilter("ignore")
    from PIL import Image
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.fitting.problem.metrics import landmark_error
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.fitting.running.run import run_fit
    from momo_prt.core.model.mesh_names import mesh_name
    from momo_prt.core.model.skin_tones import monk_albedos
    from momo_prt.core.render.exposure import exposure
    from momo_prt.core.render.renderer import MoMoRenderer
    model = read_model(a.model)
    photo = Image.open(os.path.join(REPO, ".cache", "data", "astronaut.png")).convert("RGB")
    background = np.asarray(photo.crop(BACKGROUND).resize((768, 768)), np.float64) / 255
    cheeks = [model.landmarks[mesh_name(i)].vertex for i in CHEEKS]
    renderer = MoMoRenderer(model)
    swatches = monk_albedos()
    rows, shown = [], []
    for k in (int(v) for v in a.mst.split(",")):
        rng = np.random.default_rng(a.seed + k)
        img, lms, truth, truth_albedo = render(model, swatches[k - 1], rng, background)
        true_cheek = truth_albedo[cheeks].mean(0)
        true_exposure = exposure(truth.environment_map.array)
        for variant in a.variants.split(","):
            o = FitOptions(mode_finder=variant == "mode")
            t0 = time.perf_counter()
            setup = FitSetup(model, img, tuple(lms), o)
            result = run_fit(setup)
            seconds = time.perf_counter() - t0
            best = setup.to_photo(result.best)          # the whole render's frame
            cheek = renderer.colors(best.momo).reshape(-1, 3)[cheeks].mean(0)
            row = {"mst": k, "variant": variant, "swatch": [round(float(v), 3) for v in swatches[k - 1]],
                   "true_cheek": [round(float(v), 3) for v in true_cheek],
                   "fitted_cheek": [round(float(v), 3) for v in cheek],
                   "cheek_error": round(float(np.abs(cheek - true_cheek).mean()), 3),
                   "cheek_ratio": [round(float(v), 2) for v in cheek / true_cheek],
                   "light_dc": [round(float(v), 3) for v in best.environment_map.array[0]],
                   "exposure": [round(float(v), 3) for v in exposure(best.environment_map.array)],
                   "true_exposure": [round(float(v), 3) for v in true_exposure],
                   "landmark_error_px": round(float(landmark_error(renderer, best, lms)), 2),
                   "seconds": round(seconds, 1)}
            rows.append(row)
            print(json.dumps(row), flush=True)
            shown.append((k, variant, img, renderer.render(best)))
    print("| MST | swatch | fit | cheek albedo (truth) | error | fitted ÷ true | exposure (truth) | landmarks px | s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['mst']} | {', '.join(f'{v:.2f}' for v in r['swatch'])} | {r['variant']} | "
              f"{', '.join(f'{v:.2f}' for v in r['fitted_cheek'])} ({', '.join(f'{v:.2f}' for v in r['true_cheek'])}) | "
              f"{r['cheek_error']:.3f} | {', '.join(f'{v:.2f}' for v in r['cheek_ratio'])} | "
              f"{', '.join(f'{v:.2f}' for v in r['exposure'])} ({', '.join(f'{v:.2f}' for v in r['true_exposure'])}) | "
              f"{r['landmark_error_px']} | {r['seconds']} |")
    if a.json:
        json.dump(rows, open(a.json, "w"), indent=1)
    if a.figure:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, axes = plt.subplots(2, len(shown), figsize=(2 * len(shown), 4.2), squeeze=False)
        for j, (k, variant, img, fit) in enumerate(shown):
            axes[0, j].imshow(np.clip(img[..., :3], 0, 1))
            axes[0, j].set_title(f"MST {k}: render", fontsize=8)
            comp = np.where(fit[..., 3:] > 0, fit[..., :3], img[..., :3])
            axes[1, j].imshow(np.clip(comp, 0, 1))
            axes[1, j].set_title(f"{variant} fit", fontsize=8)
            for ax in axes[:, j]:
                ax.axis("off")
        fig.tight_layout()
        fig.savefig(a.figure, dpi=110)


if __name__ == "__main__":
    main()
