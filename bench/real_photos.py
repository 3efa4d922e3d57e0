"""Real photos fitted with a real face model: the 33 named landmarks against the detector's dense
face mesh, what the albedo reaches on the cheeks, the light, the time; a figure to look at.

    .venv/bin/python bench/real_photos.py MODEL.h5 [--iterations 2000] [--out bench-out/real_photos]
                                                   [--photos a.png,b.jpg] [--json out.json]

MODEL: a converted model with its dense correspondence (``cli.py convert`` stores it: landmarks
``mediapipe.NNN``), e.g. ICT-FaceKit. Photos: the astronaut (tools/fetch_astronaut.py) and Grace
Hopper (matplotlib's sample data), or ``--photos``. Per photo the detector runs once; every fifth
dense point (mesh index divisible by 5) is held out of every fit and measured after it (mean
distance in photo pixels of the visible ones: a landmark error the fit did not see). Variants, each
``cli.py fit`` (a fresh process, timed whole: reading, fitting, writing):

* ``named``: the 33 named landmarks (the fit before the dense correspondence);
* ``dense``: the named ones and the dense points not held out;
* ``dense+mode``: the same with the mode finder;
* ``dense+seg``, ``dense+seg+mode``: the two with the occlusion segmentation (``--segmentation``);
  ``dense+seg+mode+hold``: the mode finder holding the distance (``--mode-finder-hold-distance``);
  ``dense+mode+full``, ``dense+seg+mode+full``: the mode finder without its coarse stage
  (``--no-mode-finder-coarse``);
* ``dense-outline``, ``dense+seg-outline``: ``dense`` and ``dense+seg`` without the face's outline
  (``--no-contour``);
* ``dense+free-light``, ``dense+seg+free-light``, ``dense+mode+free-light``,
  ``dense+seg+mode+free-light``: any SH light, physical or not (``--no-physical-light``);
* ``VARIANT:FLAGS``: a variant with more ``cli.py fit`` flags, e.g. ``dense:--pixel-sdev=0.1``
  (several: ``dense:--pixel-sdev=0.1 --lm-sdev=3``);
* ``before`` (with ``--before CHECKOUT --before-model MODEL``): another checkout's ``cli.py fit``
  of its own model (e.g. the commit before these changes and ICT converted by it) with the named
  landmarks.

The outline's points (``mesh_names.CONTOUR``) are fitted as sliding points (every fourth held
out), not counted in the held-out landmark error: ``outline_held_out_px`` is the held-out ones'
distance from the fitted silhouette along the photo's outline normal, ``outline_px`` all of them'.
Reported: held-out landmark error (px), the fit's image error (avgImageError), seconds, the
albedo the fit reaches on the cheeks (mean over the vertices of mesh points 205 and 425) against
the photo's skin there (9×9 pixels around the detected points: albedo × shading), both in the
photo's sRGB values as the fit compares them, the light's DC term and its exposure
(:mod:`core.render.exposure`), the image term's temperature for the geometry (``summary.json``'s
``image_temperature``, :mod:`core.fitting.problem.image_evidence`). The figure (``real_photos.png``): per photo and variant, the
photo, the fit over it, the albedo, and the fitted head (its albedo, a soft frontal light) from
0°, 45° and 90°.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

from _common import REPO, ict_model, package

CHEEKS = (205, 425)
VARIANTS = {"named": [], "dense": [], "dense+mode": ["--mode-finder"], "dense+seg": ["--segmentation"],
            "dense+seg+mode": ["--segmentation", "--mode-finder"],
            "dense+seg+mode+hold": ["--segmentation", "--mode-finder", "--mode-finder-hold-distance"],
            "dense+mode+full": ["--mode-finder", "--no-mode-finder-coarse"],
            "dense+seg+mode+full": ["--segmentation", "--mode-finder", "--no-mode-finder-coarse"],
            "dense-outline": ["--no-contour"], "dense+seg-outline": ["--segmentation", "--no-contour"],
            "dense+seg+mode-outline": ["--segmentation", "--mode-finder", "--no-contour"],
            "dense+free-light": ["--no-physical-light"], "dense+seg+free-light": ["--segmentation", "--no-physical-light"],
            "dense+mode+free-light": ["--mode-finder", "--no-physical-light"],
            "dense+seg+mode+free-light": ["--segmentation", "--mode-finder", "--no-physical-light"]}
HELD_OUTLINE = 4        # every fourth point of the outline (CONTOUR's order) is held out


def photos_default():
    import matplotlib.cbook as cbook
    return [os.path.join(REPO, ".cache", "data", "astronaut.png"), cbook.get_sample_data("grace_hopper.jpg", asfileobj=False)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("model", nargs="?", help="a converted model (default: ICT-FaceKit's test subset, converted once)")
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--out", default=os.path.join(REPO, "bench-out", "real_photos"))
    ap.add_argument("--photos", default="")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--before", help="another checkout: its cli.py fits the 'before' variant")
    ap.add_argument("--before-model", help="the model the --before checkout fits (converted by it)")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    a.model = a.model or ict_model()
    package()
    from momo_prt.core.detection import detector
    from momo_prt.core.detection.correspondence import view
    from momo_prt.core.model.mesh_names import CONTOUR, is_contour, is_dense, mesh_index, mesh_name
    from momo_prt.core.fitting.problem.contour import ContourTerm
    from momo_prt.blender.images import read_image
    from momo_prt.core.files.landmarks import write_tlms
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.files.params_io import read_rps
    from momo_prt.core.render.params import SphericalHarmonicsLight
    from momo_prt.core.render.exposure import exposure
    from momo_prt.core.render.renderer import MoMoRenderer
    model = read_model(a.model)
    if not any(is_dense(n) for n in model.landmarks):
        sys.exit(f"{a.model}: has no dense correspondence (convert it again: cli.py convert … --dense-landmarks)")
    renderer = MoMoRenderer(model)
    os.makedirs(a.out, exist_ok=True)
    photos = [p for p in a.photos.split(",") if p] or photos_default()
    rows, figure = [], []
    for path in photos:
        image = read_image(path)
        face = detector.detect(image, names=set(model.landmarks), source=path)
        tlms = face.tlms()
        held_outline_names = {mesh_name(i) for i in CONTOUR[::HELD_OUTLINE]}
        held = [l for l in tlms if is_dense(l.name) and not is_contour(l.name) and mesh_index(l.name) % 5 == 0]
        named = [l for l in tlms if not is_dense(l.name)]
        dense = [l for l in tlms if is_dense(l.name) and mesh_index(l.name) % 5 != 0 and not is_contour(l.name)]
        outline = [l for l in tlms if is_contour(l.name)]
        dense += [l for l in outline if l.name not in held_outline_names]
        stem = os.path.splitext(os.path.basename(path))[0]
        srgb = np.asarray(image, np.float64)[..., :3]
        skin = []
        for i in CHEEKS:
            x, y = (int(round(v)) for v in face.mesh[i, :2])
            skin.append(srgb[max(y - 4, 0):y + 5, max(x - 4, 0):x + 5].reshape(-1, 3).mean(0))
        skin = np.mean(skin, axis=0)
        cheek_vertices = [model.landmarks[mesh_name(i)].vertex for i in CHEEKS if mesh_name(i) in model.landmarks]
        variants = a.variants.split(",") + (["before"] if a.before else [])
        for variant in variants:
            lms = named if variant in ("named", "before") else named + dense
            cli, fitted = ((os.path.join(a.before, "cli.py"), a.before_model) if variant == "before"
                           else (os.path.join(REPO, "cli.py"), a.model))
            folder = os.path.join(a.out, f"{stem}-{variant}".replace(" ", "_"))
            lm_file = folder + ".tlms"
            write_tlms(lm_file, lms)
            t0 = time.perf_counter()
            base, _, extra = variant.partition(":")
            r = subprocess.run([sys.executable, cli, "fit", fitted, "--image", path,
                                "--landmarks", lm_file, "--out", folder, "--iterations", str(a.iterations),
                                *VARIANTS.get(base, []), *extra.split()], capture_output=True, text=True)
            seconds = time.perf_counter() - t0
            if r.returncode != 0:
                sys.exit(f"{path} {variant}: {r.stderr.strip().splitlines()[-1]}")
            summary = json.load(open(os.path.join(folder, "summary.json")))
            best = read_rps(os.path.join(folder, "fit.rps"))
            fit_renderer = renderer if variant != "before" else MoMoRenderer(read_model(fitted))
            names = [l.name for l in held if l.visible]
            _, win = renderer.landmark_window(best.with_momo(best.momo.copy_with(
                color=tuple(best.momo.color[:model.color.rank]))), names)     # same mesh: the held-out points
            target = np.array([l.point for l in held if l.visible])
            held_err = float(np.linalg.norm(win[:, :2] - target, axis=1).mean())
            on_outline = [l for l in outline if l.visible]
            outline_res = np.abs(ContourTerm(model, [l.name for l in on_outline],
                                             [l.point[:2] for l in on_outline], 1.0).residuals(best))
            outline_held = float(np.mean([r for l, r in zip(on_outline, outline_res) if l.name in held_outline_names]))
            albedo = fit_renderer.colors(best.momo).reshape(-1, 3)[cheek_vertices].mean(0)
            row = {"photo": stem, "variant": variant, "landmarks_fitted": len(lms), "held_out": len(names),
                   "held_out_error_px": round(held_err, 2), "outline_held_out_px": round(outline_held, 2),
                   "outline_px": round(float(outline_res.mean()), 2), "image_error": round(summary["avgImageError"], 4),
                   "seconds": round(seconds, 1), "cheek_albedo": [round(v, 3) for v in albedo],
                   "photo_skin": [round(v, 3) for v in skin],
                   "light_dc": [round(v, 3) for v in best.environment_map.array[0]],
                   "exposure": [round(v, 3) for v in exposure(best.environment_map.array)],
                   "image_temperature": summary.get("image_temperature")}
            rows.append(row)
            print(json.dumps(row), flush=True)
            L = np.zeros((9, 3))
            L[0], L[2] = 1.0, 0.3
            heads = []
            for yaw in (0.0, np.pi / 4, np.pi / 2):
                q = view(model, -yaw).with_momo(best.momo).with_environment_map(SphericalHarmonicsLight(L))
                img = fit_renderer.render(q)
                heads.append(np.where(img[..., 3:] > 0, img[..., :3], 0.85))
            figure.append((f"{stem} · {variant}", image, os.path.join(folder, "fit.png"),
                           os.path.join(folder, "albedo.png"), heads, row))
    _plot(figure, os.path.join(a.out, "real_photos.png"))
    if a.json:
        json.dump(rows, open(a.json, "w"), indent=1)
    return rows


def _plot(figure, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(len(figure), 7, figsize=(17.5, 2.7 * len(figure)))
    axes = np.atleast_2d(axes)
    for ax_row, (title, photo, fit_png, albedo_png, heads, row) in zip(axes, figure):
        seg_png = os.path.join(os.path.dirname(fit_png), "segmentation.png")
        seg = plt.imread(seg_png) if os.path.exists(seg_png) else np.ones((8, 8, 3))
        ims = [photo, plt.imread(fit_png), plt.imread(albedo_png), seg, *heads]
        labels = ["photo", "fit", "albedo", "segmentation" if os.path.exists(seg_png) else "(no segmentation)",
                  "0°", "45°", "90°"]
        for ax, im, lab in zip(ax_row, ims, labels):
            ax.imshow(np.clip(im, 0, 1))
            ax.set_xticks([]), ax.set_yticks([])
            ax.set_title(lab, fontsize=8)
        ax_row[0].set_ylabel(f"{title}\nheld-out {row['held_out_error_px']} px\nimage {row['image_error']}, "
                             f"{row['seconds']} s", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=70)


if __name__ == "__main__":
    main()
