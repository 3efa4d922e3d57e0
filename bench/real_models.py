"""Real face models: conversion and import timings, fits of real photos with ICT-FaceKit against
the built-in face, and recovery on synthetic ICT targets.

    .venv/bin/python bench/real_models.py convert   [--ict DIR] [--sfm FILE]
    .venv/bin/python bench/real_models.py photos    --builtin DIR [--ict-model ICT.h5] [--iterations 10000]
                                                    [--out DIR] [--plot docs/images/real_models_shapes.png]
    .venv/bin/python bench/real_models.py recovery  --ict-model ICT.h5 [--targets 6] [--seed 3] [--jobs 2]

``convert``: wall time of ``core.convert`` (ICT face region with 40 identity modes; ICT with 100
modes — the 60 missing of the test subset stood in by copies of the first, the same files to read;
the head region; the Surrey model), writing the HDF5 file, and importing it into Blender (the bpy
wheel: File > Import, mesh, parts). ICT defaults to ../shared's subset unpacked into .cache/bench.

``photos``: the astronaut (scikit-image, public domain) and Grace Hopper (matplotlib's sample
data, US Navy photo, public domain), landmarks detected per model; one local-shading fit of
``--iterations`` per photo and model (the built-in face: ``DIR/face.h5`` as ``./run cli synth``
writes it); image error (mean RGB distance on the face, fitting crop), landmark error (photo px),
wall time; ``--plot``: the fitted shapes as clay, front and turned, one row per photo and model.

``recovery``: noise-free targets of the ICT model (10 shape, 10 colour components, its 53
blendshapes: 4 random ones at weights U(0.2, 0.8)), random pose and light as
``calibration_targets``, 8-bit; fits with the chain alone (10,000) and with the mode finder;
shape error of the fitted face region (mean vertex distance of the identity, mm), expression
error (mean vertex distance of the blendshape part, mm), image error relative to the truth's.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time

from _common import REPO, SHARED, cache_dir, ict_folder, package

def ict_100(folder):
    """A copy of the folder (links) with identity040–099 standing in for the modes the subset lacks."""
    out = os.path.join(cache_dir(), "ict100", "FaceXModel")
    if not os.path.isdir(out):
        os.makedirs(out)
        for f in os.listdir(folder):
            os.symlink(os.path.join(folder, f), os.path.join(out, f))
        for k in range(40, 100):
            os.symlink(os.path.join(folder, f"identity{k % 40:03d}.obj"), os.path.join(out, f"identity{k:03d}.obj"))
    return out


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def bench_convert(a):
    package()
    from momo_prt.core.convert import convert
    from momo_prt.core.files.model_io import write_model
    folder = a.ict or ict_folder()
    rows = []
    for label, source, kw in (("ICT face, 40 modes", folder, {}), ("ICT face, 100 modes", ict_100(folder), {}),
                              ("ICT head, 40 modes", folder, {"region": "head"}),
                              ("Surrey (SFM 3448)", a.sfm or os.path.join(SHARED, "eos-sfm", "sfm_shape_3448.bin"), {})):
        times = []
        for _ in range(a.repeat):
            c, t = timed(lambda: convert(source, **kw))
            times.append(t)
        path = os.path.join(cache_dir(), label.split(",")[0].replace(" ", "_") + ".h5")
        _, tw = timed(lambda: write_model(c.model, path))
        ti = import_seconds(path)
        m = c.model
        rows.append({"source": label, "vertices": m.n_vertices, "components": m.ranks(), "parts": len(m.parts),
                     "convert_s": statistics.median(times), "write_s": tw, "import_s": ti,
                     "file_mb": os.path.getsize(path) / 1e6})
        print(json.dumps(rows[-1]))
    print("\n| source | vertices | shape / colour / expression | parts | convert (s) | write (s) | Blender import (s) | file (MB) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        c = r["components"]
        print(f"| {r['source']} | {r['vertices']:,} | {c['shape']} / {c['color']} / {c['expression']} | {r['parts']} | "
              f"{r['convert_s']:.1f} | {r['write_s']:.2f} | {r['import_s']:.2f} | {r['file_mb']:.0f} |")


def import_seconds(path):
    """File > Import of ``path`` in the bpy wheel (median of 3, factory settings each time)."""
    import bpy
    pkg = package()
    try:
        pkg.register()
    except ValueError:
        pass
    times = []
    for _ in range(3):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        try:
            pkg.register()
        except ValueError:
            pass
        from momo_prt.blender import faces
        faces.forget_models()
        _, t = timed(lambda: bpy.ops.momo_prt.import_model(filepath=path))
        times.append(t)
    return statistics.median(times)


PHOTOS = {
    "astronaut": os.path.join(REPO, ".cache", "data", "astronaut.png"),
    "grace_hopper": None,      # matplotlib's sample data
}


def photo_path(name):
    if name == "grace_hopper":
        import matplotlib
        return os.path.join(os.path.dirname(matplotlib.__file__), "mpl-data", "sample_data", "grace_hopper.jpg")
    if not os.path.exists(PHOTOS[name]):
        raise SystemExit(f"{PHOTOS[name]} not found: run tools/fetch_astronaut.py first")
    return PHOTOS[name]


def bench_photos(a):
    package()
    import numpy as np
    from momo_prt.core.experiments import qualitative
    from momo_prt.core.experiments.report import save_png
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.fitting.problem.metrics import avg_image_error, landmark_error
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.running.run import FitRun
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.render.params import RenderParameter
    from PIL import Image
    models = {"built-in": read_model(os.path.join(a.builtin, "face.h5")), "ICT-FaceKit": read_model(a.ict_model)}
    rows, clay = [], []
    for photo in ("astronaut", "grace_hopper"):
        img = np.asarray(Image.open(photo_path(photo)).convert("RGB"), np.float64) / 255.0
        target = np.concatenate([img, np.ones(img.shape[:2] + (1,))], axis=2)
        fits = []
        for name, model in models.items():
            lms = qualitative.detected_landmarks(target, model, photo)
            H, W = target.shape[:2]
            setup = FitSetup(model, target, lms, FitOptions(iterations=a.iterations, robust_light=0.2),
                             None, RenderParameter.default_square().fit_to_image_size(W, H))
            run, t = timed(lambda: FitRun(setup))
            t0 = time.perf_counter()
            run.run()
            t = time.perf_counter() - t0
            best = run.best
            r = setup.view_renderer
            photo_p = setup.to_photo(best)
            from momo_prt.core.render.renderer import MoMoRenderer
            row = {"photo": photo, "model": name, "landmarks": len(lms),
                   "image_error": avg_image_error(r.render(best), setup.target),
                   "landmark_error_photo_px": landmark_error(MoMoRenderer(setup.work), photo_p, lms),
                   "seconds": t, "iterations": a.iterations}
            rows.append(row)
            print(json.dumps(row))
            fits.append((setup, best))
            if a.out:
                os.makedirs(a.out, exist_ok=True)
                run.write(os.path.join(a.out, f"{photo}_{name}"), save_png)
        clay.append([(photo, name, qualitative.shapes_side_by_side([f])) for name, f in zip(models, fits)])
    print("\n| photo | model | landmarks | image error | landmark error (photo px) | fit (s) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['photo']} | {r['model']} | {r['landmarks']} | {r['image_error']:.4f} | "
              f"{r['landmark_error_photo_px']:.2f} | {r['seconds']:.1f} |")
    if a.plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, axes = plt.subplots(len(models), len(clay), figsize=(4.2 * len(clay), 2.3 * len(models)))
        for j, column in enumerate(clay):
            for i, (photo, name, img) in enumerate(column):
                r = next(x for x in rows if x["photo"] == photo and x["model"] == name)
                ax = axes[i][j]
                ax.imshow(img)
                ax.set_axis_off()
                ax.set_title(f"{photo} · {name}: image error {r['image_error']:.3f}", fontsize=8)
        fig.suptitle(f"Fitted shapes, {a.iterations:,} iterations, local shading (bench/real_models.py photos)",
                     fontsize=9)
        fig.tight_layout()
        fig.savefig(a.plot, dpi=110)
        print("wrote", a.plot)


def recovery_targets(model, count, seed):
    import numpy as np
    from momo_prt.core.model.rendered_parts import with_rendered_parts
    from momo_prt.core.render.params import MoMoInstance
    from momo_prt.core.render.renderer import MoMoRenderer
    from momo_prt.core.uncertainty.posterior import calibration_targets
    rng = np.random.default_rng(seed + 99)
    out = []
    r = MoMoRenderer(with_rendered_parts(model))      # its eyes and mouth, as the fit renders them
    for img, lms, truth in calibration_targets(model.neutral(), count, seed):
        w = np.zeros(model.expression.rank)
        w[rng.choice(w.size, 4, replace=False)] = rng.uniform(0.2, 0.8, 4)
        truth = truth.with_momo(MoMoInstance(truth.momo.shape, truth.momo.color, tuple(w), truth.momo.model_uri))
        img = r.render(truth)
        img[img[..., 3] == 0, :3] = (0.35, 0.4, 0.45)
        img[..., 3] = 1.0
        out.append((np.round(img * 255) / 255, r.render_landmarks(truth), truth))
    return out


def recovery_fit(model, target, mode_finder, iterations):
    from momo_prt.core.fitting.problem.metrics import avg_image_error, ground_truth_errors
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.running.run import FitRun
    from momo_prt.core.fitting.problem.setup import FitSetup
    img, lms, truth = target
    setup = FitSetup(model, img, lms, FitOptions(iterations=iterations, n_shape=10, n_color=10, mode_finder=mode_finder))
    run = FitRun(setup)
    t0 = time.perf_counter()
    run.run()
    e = ground_truth_errors(setup.view_renderer, run.best, truth, img)
    return {"seconds": time.perf_counter() - t0, "shape_mm": e["avgShapeError"],
            "expression_mm": e.get("avgExpressionError"), "image": e["avgImageError"],
            "truth_image": avg_image_error(setup.view_renderer.render(truth), img)}


def bench_recovery(a):
    package()
    import numpy as np
    from momo_prt.core.files.model_io import read_model
    model = read_model(a.ict_model)
    model = model.truncate(10, 10, model.expression.rank)
    targets = recovery_targets(model, a.targets, a.seed)

    def work(k):
        return {"chain": recovery_fit(model, targets[k], False, 10000), "mode finder": recovery_fit(model, targets[k], True, None)}
    if a.jobs > 1:
        import sys
        sys.path.insert(0, os.path.join(REPO, "tests"))
        from conftest import in_two_processes_of_one_thread
        results = in_two_processes_of_one_thread(work, range(len(targets)))
    else:
        results = [work(k) for k in range(len(targets))]
    for k, r in enumerate(results):
        print(k, json.dumps(r))
    print("\n| fit | image error / truth's | shape error median (mm) | worst | expression error median (mm) | wall (s) |")
    print("|---|---|---|---|---|---|")
    for way in ("chain", "mode finder"):
        rs = [r[way] for r in results]
        print(f"| {way} | {np.median([x['image'] / x['truth_image'] for x in rs]):.2f}× | "
              f"{np.median([x['shape_mm'] for x in rs]):.2f} | {max(x['shape_mm'] for x in rs):.2f} | "
              f"{np.median([x['expression_mm'] for x in rs]):.2f} | {np.median([x['seconds'] for x in rs]):.1f} |")


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="what", required=True)
    c = sub.add_parser("convert")
    c.add_argument("--ict")
    c.add_argument("--sfm")
    c.add_argument("--repeat", type=int, default=1)
    p = sub.add_parser("photos")
    p.add_argument("--builtin", required=True)
    p.add_argument("--ict-model", default=os.path.join(cache_dir(), "ICT_face.h5"))
    p.add_argument("--iterations", type=int, default=10000)
    p.add_argument("--out", default="")
    p.add_argument("--plot", default="")
    r = sub.add_parser("recovery")
    r.add_argument("--ict-model", default=os.path.join(cache_dir(), "ICT_face.h5"))
    r.add_argument("--targets", type=int, default=6)
    r.add_argument("--seed", type=int, default=3)
    r.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    {"convert": bench_convert, "photos": bench_photos, "recovery": bench_recovery}[a.what](a)


if __name__ == "__main__":
    main()
