"""Speed on a real model: a photo fitted with ICT-FaceKit (or any converted model), stage by stage,
and the mode finder's parts timed alone.

    .venv/bin/python bench/real_model_speed.py MODEL.h5 [--photo astronaut.png] [--iterations 2000]
                                               [--segmentation] [--no-mode-finder] [--threads 1]
                                               [--repeat 5] [--json out.json]

The photo's landmarks are detected once (the offline detector), then one fit as ``cli.py fit
MODEL --image PHOTO --detect-landmarks --mode-finder`` runs it (in process: ``FitRun``), its wall
time split by phase (landmark stage, mode search and sharpening, image chain, polish; from the
steps' timestamps) with the chain's iterations per second. At the mode the fit found, each part
of one mode-finder step is timed alone (median of ``--repeat``): the pixels' linearisation, the
residual parts, the normal equations, the appearance solve (one candidate), one chain render.

``--threads N`` limits BLAS to N threads (threadpoolctl) for the whole run; the figures of issue
"fast on real models" are taken with 1 and 2.

``--curve``: time to quality — the best state's image error (mean RGB distance over the face,
fitting image) and landmark error (px) at every mode-finder step and every 100 chain iterations,
against the fit's own seconds (the measuring itself, on a second renderer, not counted), kept in
the JSON; ``--plot PNG [--compare OTHER.json]`` draws it, beside another run's (e.g. an earlier
checkout's, this script copied into it).
"""
from __future__ import annotations

import argparse
import json
import os
import time

from _common import REPO, ict_model, median_time, package


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("model", nargs="?", help="a converted model (default: ICT-FaceKit's test subset, converted once)")
    ap.add_argument("--photo", default=os.path.join(REPO, ".cache", "data", "astronaut.png"))
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--segmentation", action="store_true")
    ap.add_argument("--no-mode-finder", action="store_true")
    ap.add_argument("--threads", type=int, default=0, help="BLAS threads (0: the machine's)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json")
    ap.add_argument("--curve", action="store_true")
    ap.add_argument("--plot")
    ap.add_argument("--compare", help="another run's --json (with --curve), drawn beside this one")
    ap.add_argument("--label", default="this checkout")
    a = ap.parse_args(argv)
    a.model = a.model or ict_model()
    if a.threads:
        from threadpoolctl import threadpool_limits
        threadpool_limits(a.threads)
    package()
    from momo_prt.blender.images import read_image
    from momo_prt.core.detection import detector
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.fitting.problem.metrics import avg_image_error, landmark_error
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.fitting.running.run import FitRun
    from momo_prt.core.fitting.mode.photo_system import PhotoSystem
    model = read_model(a.model)
    image = read_image(a.photo)
    t0 = time.perf_counter()
    tlms = detector.detect(image, names=set(model.landmarks), source=a.photo).tlms()
    detect_s = time.perf_counter() - t0
    o = FitOptions(iterations=a.iterations, mode_finder=not a.no_mode_finder, segmentation=a.segmentation)
    t0 = time.perf_counter()
    setup = FitSetup(model, image, tuple(tlms), o)
    setup.renderer, setup.initial_parameters
    setup_s = time.perf_counter() - t0
    run = FitRun(setup)
    phases, last, start = {}, time.perf_counter(), time.perf_counter()
    chain_iterations, curve, measuring = 0, [], 0.0
    for step in run.steps():
        now = time.perf_counter()
        phases[step.phase] = phases.get(step.phase, 0.0) + now - last
        chain_iterations += step.phase == "image"
        if a.curve and step.best is not None and (step.phase in ("mode", "sharpen", "polish") or
                                                  (step.phase == "image" and step.iteration % 100 == 0)):
            shown = setup.view_renderer.render(step.best)
            curve.append((round(now - start - measuring, 3), step.phase, avg_image_error(shown, setup.target),
                          landmark_error(setup.view_renderer, step.best, setup.landmarks)))
            measuring += time.perf_counter() - now
        last = time.perf_counter()
    fit_s = time.perf_counter() - start - measuring
    best = run.best
    row = {"model": os.path.basename(a.model), "photo": os.path.basename(a.photo), "threads": a.threads or "all",
           "mode_finder": not a.no_mode_finder, "segmentation": a.segmentation, "detect_s": round(detect_s, 2),
           "setup_s": round(setup_s, 2), "fit_s": round(fit_s, 2),
           "phases_s": {k: round(v, 2) for k, v in phases.items()},
           "chain_it_per_s": round(chain_iterations / phases["image"], 1) if phases.get("image") else None,
           "landmark_error_px": round(landmark_error(setup.renderer, best, setup.landmarks), 2)}
    # the mode finder's parts at the fit's result
    terms = run.problem.photos[0].terms
    system = PhotoSystem(terms)
    blocks = system.blocks(best)
    from momo_prt.core.fitting.mode.jacobian import linearise_pixels
    renderer = system.renderer
    parts_holder = {}

    def lin():
        linearise_pixels(renderer, best, blocks)

    def parts():
        parts_holder["p"] = system.parts(best, blocks)[1]

    def normal():
        system.normal_equations(parts_holder["p"])

    def appearance():
        system.solve_appearance(best, blocks)

    moved = iter(range(1, 10 ** 6))

    def render():                       # a new state each time: the renderer's caches miss
        terms.log_image(best.with_pose(best.pose.copy_with(yaw=best.pose.yaw + 1e-5 * next(moved))))
    timings = {}
    for name, fn in (("linearise_pixels", lin), ("parts", parts), ("normal_equations", normal),
                     ("solve_appearance", appearance), ("chain_render", render)):
        timings[name] = round(median_time(fn, a.repeat)[0] * 1000, 1)
    row["parts_ms"] = timings
    row["pixels"] = int(renderer.visibility(best).count)
    row["parameters"] = int(blocks.size)
    row["label"] = a.label
    print(json.dumps(row), flush=True)
    row["curve"] = curve
    if a.json:
        json.dump(row, open(a.json, "w"), indent=1)
    if a.plot:
        _plot([json.load(open(a.compare))] if a.compare else [], row, a.plot)
    return row


def _plot(others, row, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for run, style in zip(others + [row], ["--", "-"] if others else ["-"]):
        t, img, lm = ([c[i] for c in run["curve"]] for i in (0, 2, 3))
        label = f"{run.get('label', '')}: {run['fit_s']:.0f} s"
        axes[0].plot(t, img, style, label=label)
        axes[1].plot(t, lm, style, label=label)
    axes[0].set_ylabel("image error (mean RGB distance)")
    axes[1].set_ylabel("landmark error (px)")
    for ax in axes:
        ax.set_xlabel("seconds")
        ax.legend(fontsize=8)
    fig.suptitle(f"{row['model']} on {row['photo']}: the best state along the fit", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=80)


if __name__ == "__main__":
    main()
