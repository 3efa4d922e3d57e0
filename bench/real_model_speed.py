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
    a = ap.parse_args(argv)
    a.model = a.model or ict_model()
    if a.threads:
        from threadpoolctl import threadpool_limits
        threadpool_limits(a.threads)
    package()
    from momo_prt.blender.images import read_image
    from momo_prt.core.detection import detector
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.fitting.problem.metrics import landmark_error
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
    chain_iterations = 0
    for step in run.steps():
        now = time.perf_counter()
        phases[step.phase] = phases.get(step.phase, 0.0) + now - last
        chain_iterations += step.phase == "image"
        last = now
    fit_s = time.perf_counter() - start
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
    print(json.dumps(row), flush=True)
    if a.json:
        json.dump(row, open(a.json, "w"), indent=1)
    return row


if __name__ == "__main__":
    main()
