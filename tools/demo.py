"""./run demo — the main job: the built-in face through the whole MoMo-PRT pipeline.

    .venv/bin/python tools/demo.py [--out out/demo] [--level medium] [--seed 0] [--samples 32]
                                   [--tm-components 10] [--tm-shapes 30] [--tm-expression-components 5] [--tm-spp 64]
                                   [--targets 4] [--candidates 20] [--iterations 1000]
                                   [--photo-iterations 2000] [--jobs 2] [--ict FaceXModel]

1. the synthetic model pair (face.h5 with baked-in occlusion, face_deluminated.h5);
2. the pair imported into Blender (demo.blend) and rendered (Workbench and Cycles);
3. the linear transfer model baked with Cycles (transfer_model.h5; bakes cached);
4. the deluminated model learnt from it (face_deluminated_learnt.h5, compared with the truth);
5. a small quantitative experiment (experiment_quantitative/report.md);
6. the qualitative experiment on the astronaut photo (experiment_qualitative/report.md);
   with ``--ict DIR`` (an ICT-FaceKit FaceXModel folder) also with ICT-FaceKit, side by side.

A second run reuses the bakes, the transfer model and the finished experiment targets.
"""
from __future__ import annotations

import argparse
import math
import os
import runpy
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def load_addon():
    """The checkout as ``momo_prt``, by cli.py's bootstrap."""
    return runpy.run_path(os.path.join(ROOT, "cli.py"))["load_package"]()


def log(msg):
    print(f"[demo] {msg}", file=sys.stderr, flush=True)


def setup_scene(bpy, width, height):
    sc = bpy.context.scene
    cam_data = bpy.data.cameras.new("Camera")
    cam_data.lens, cam_data.sensor_width = 85.0, 36.0
    cam = bpy.data.objects.new("Camera", cam_data)
    cam.location = (0.1, -1.05, 0.0)
    cam.rotation_euler = (math.pi / 2, 0.0, 0.0)   # looks along +y, up +z
    sc.collection.objects.link(cam)
    sc.camera = cam
    sun_data = bpy.data.lights.new("Sun", "SUN")
    sun_data.energy = 4.0
    sun = bpy.data.objects.new("Sun", sun_data)
    sun.rotation_euler = (math.radians(60), math.radians(-25), math.radians(-20))
    sc.collection.objects.link(sun)
    from momo_prt.blender.compat import node_tree
    world = bpy.data.worlds.new("World")
    bg = node_tree(world)[0].get("Background")
    bg.inputs["Color"].default_value = (0.25, 0.25, 0.25, 1.0)
    sc.world = world
    sc.render.resolution_x, sc.render.resolution_y = width, height
    sc.render.resolution_percentage = 100
    sc.render.image_settings.file_format = "PNG"
    sc.view_settings.view_transform = "Standard"   # show linear albedo without a filmic curve


def render(bpy, engine, path, samples):
    sc = bpy.context.scene
    sc.render.engine = engine
    if engine == "BLENDER_WORKBENCH":
        sh = sc.display.shading
        sh.light = "STUDIO"
        sh.color_type = "VERTEX"        # the albedo colour attribute
    else:
        sc.cycles.device = "CPU"
        sc.cycles.samples = samples
        sc.cycles.use_adaptive_sampling = False
        sc.cycles.use_denoising = False
    sc.render.filepath = path
    t = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    return time.perf_counter() - t


def main(argv=None):
    """The demo from its options to its last line: one linear script (the models, the .blend and
    renders, then :func:`pipeline`), long because each stage prints where its files are."""
    ap = argparse.ArgumentParser(description="momo_prt demo: synthetic face → Blender → renders")
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "demo"))
    ap.add_argument("--level", default="medium", choices=("low", "medium", "high"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--samples", type=int, default=32, help="Cycles samples per pixel of the renders")
    ap.add_argument("--tm-components", type=int, default=10)
    ap.add_argument("--tm-shapes", type=int, default=30)
    ap.add_argument("--tm-expression-components", type=int, default=5,
                    help="expression components of the transfer model (at most the model's)")
    ap.add_argument("--tm-spp", type=int, default=64, help="Cycles samples per transfer bake")
    ap.add_argument("--targets", type=int, default=4)
    ap.add_argument("--candidates", type=int, default=20)
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--photo-iterations", type=int, default=2000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--skip-experiments", action="store_true")
    ap.add_argument("--ict", metavar="DIR", help="an ICT-FaceKit FaceXModel folder (git clone "
                    "https://github.com/ICT-VGL/ICT-FaceKit): the qualitative experiment then also fits the "
                    "astronaut with it, side by side with the built-in face (experiment_qualitative/with_ict)")
    args = ap.parse_args(argv)
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)

    import bpy
    addon = load_addon()
    from momo_prt.blender.raycast import ambient_occlusion
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.synthetic import write_synthetic

    t0 = time.perf_counter()
    log(f"building the synthetic face (level {args.level}, seed {args.seed}) with ray-cast ambient occlusion …")
    paths = write_synthetic(out, args.level, args.seed, ambient_occlusion)
    model = read_model(paths["face"])
    log(f"  {model.n_vertices} vertices, {model.shape.rank} shape / {model.color.rank} colour modes, "
        f"{len(model.landmarks)} landmarks in {time.perf_counter() - t0:.1f} s")

    addon.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.momo_prt.import_model(filepath=paths["face"])
    mean_face = bpy.context.active_object
    mean_face.name = "mean face"
    bpy.ops.momo_prt.import_model(filepath=paths["face"])
    random_face = bpy.context.active_object
    random_face.name = "random face"
    random_face.location.x = 0.2
    bpy.ops.momo_prt.random_face(seed=args.seed + 1)
    setup_scene(bpy, 960, 600)
    blend = os.path.join(out, "demo.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)

    log("rendering with Workbench …")
    t_wb = render(bpy, "BLENDER_WORKBENCH", os.path.join(out, "face_workbench.png"), args.samples)
    log(f"rendering with Cycles ({args.samples} samples, CPU) …")
    t_cy = render(bpy, "CYCLES", os.path.join(out, "face_cycles.png"), args.samples)
    addon.unregister()
    reports = {} if args.skip_experiments else pipeline(args, out, paths)
    extra = "".join(f"\n  {k + ':':33s}{v}" for k, v in reports.items())
    print(f"""
momo_prt demo finished in {time.perf_counter() - t0:.1f} s
  model (with baked-in occlusion): {paths['face']}
  deluminated model (albedo):      {paths['deluminated']}
  Blender scene:                   {blend}
  Workbench render ({t_wb:.1f} s):      {os.path.join(out, 'face_workbench.png')}
  Cycles render ({t_cy:.1f} s):         {os.path.join(out, 'face_cycles.png')}
Open the scene with:  blender {blend}{extra}""")


def pipeline(args, out, paths):
    """Transfer model (Cycles), delumination, the two experiments; returns report paths. One linear
    script, long because each stage logs what it made."""
    from dataclasses import asdict

    from momo_prt.blender import cycles_bake
    from momo_prt.blender.images import read_image
    from momo_prt.core.prt.delumination import deluminate, principal_angles
    from momo_prt.core.experiments import qualitative, quantitative
    from momo_prt.core.experiments.report import write_report
    from momo_prt.core.files.landmarks import read_tlms
    from momo_prt.core.files.model_io import read_model, write_model
    from momo_prt.core.files.transfer_model_io import read_transfer_model, write_transfer_model
    from momo_prt.core.prt.transfer_model import build
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    import fetch_astronaut
    face, truth = read_model(paths["face"]), read_model(paths["deluminated"])
    tm_path = os.path.join(out, "transfer_model.h5")
    K, M = args.tm_components, args.tm_shapes
    tm = read_transfer_model(tm_path) if os.path.exists(tm_path) else None
    J = min(args.tm_expression_components, truth.expression.rank) if truth.has_expression else 0
    if tm is None or (tm.n_components, tm.n_expression_components, tm.shape_samples, tm.ray_samples) != (
            K, J, M, args.tm_spp):
        log(f"baking the transfer model with Cycles: K = {K} shape and J = {J} expression components, M = {M} "
            f"faces, {args.tm_spp} spp …")
        t = time.perf_counter()

        def bake(p, tri, n):
            return cycles_bake.bake_transfer(p, tri, n, samples=args.tm_spp, bands=3)
        tm = build(truth, K, M, bake, 3, args.tm_spp, "cycles", cache_dir=os.path.join(out, "bake-cache"),
                   progress=_bar("  bakes"), model_file=paths["deluminated"], n_expression=J)
        write_transfer_model(tm, tm_path)
        log(f"  {time.perf_counter() - t:.0f} s; held-out relative RMS: transfer {tm.held_out['transferRelRMS']:.3f},"
            f" shading {tm.held_out['shadingRelRMS']:.3f}")
    learnt_path = os.path.join(out, "face_deluminated_learnt.h5")
    if not os.path.exists(learnt_path):
        log("learning the deluminated colour model from face.h5 and the transfer model …")
        write_model(deluminate(face, tm), learnt_path)
    learnt = read_model(learnt_path)
    err = np.abs(learnt.color.mean - truth.color.mean) / truth.color.mean
    ang = np.degrees(principal_angles(np.asarray(learnt.color.basis)[:, :5], np.asarray(truth.color.basis)[:, :5]))
    log(f"  learnt vs true albedo: mean relative error {100 * err.mean():.2f} %, top-5 principal angles "
        f"{', '.join(f'{a:.1f}' for a in ang)}°")
    log(f"quantitative experiment: {args.targets} targets, {args.candidates} candidates, {args.iterations} iterations …")
    qdir = os.path.join(out, "experiment_quantitative")
    settings = quantitative.QuantitativeSettings(targets=args.targets, candidates=args.candidates,
                                                 iterations=args.iterations, seed=args.seed)
    t = time.perf_counter()
    results = quantitative.run(face, truth, tm, settings, qdir, jobs=args.jobs, progress=_bar("  targets"))
    summary = quantitative.summarize(results)
    report_q = write_report(quantitative.Setup(face, truth, tm, settings), results, summary, asdict(settings),
                            time.perf_counter() - t, qdir)
    print(quantitative.tutorial_printout(summary), file=sys.stderr)
    log(f"qualitative experiment on the astronaut photo ({args.photo_iterations} iterations per fit) …")
    fetch_astronaut.fetch(os.path.join(ROOT, ".cache", "data"))
    photo = read_image(os.path.join(ROOT, ".cache", "data", "astronaut.png"))      # the whole 512² photo
    qual = os.path.join(out, "experiment_qualitative")
    detected = qualitative.detected_landmarks(photo, truth, "astronaut.png")
    hand = read_tlms(os.path.join(ROOT, "data", "astronaut.tlms"), 2)
    log(f"  {len(detected)} landmarks detected (offline), against the {len(hand)} hand-placed ones")
    table = qualitative.compare_landmark_sets(face, truth, tm, photo, {"detected": detected, "hand-placed": hand},
                                              qual, args.photo_iterations, args.seed, robust_light=0.2)
    for name, row in table.items():
        log(f"  fitted to {name}: PRT image error {row['avgImageError']['prt']:.4f}, landmark error (photo px) "
            + ", ".join(f"vs {k} {v:.2f}" for k, v in row["prt_landmark_error_photo_px"].items()))
    reports = {"transfer model": tm_path, "learnt deluminated model": learnt_path,
               "quantitative report": report_q, "qualitative report": os.path.join(qual, "detected", "report.md"),
               "landmark sets": os.path.join(qual, "landmark_sets.md")}
    if args.ict:
        reports["with ICT-FaceKit"] = with_ict(args, out, face, truth, tm, photo, qual)
    return reports


def with_ict(args, out, face, truth, tm, photo, qual):
    """ICT-FaceKit converted (once), its transfer model baked with Embree (K = 10, every
    blendshape, 400 directions; bakes cached), and the qualitative experiment with both models."""
    from momo_prt.blender import baking
    from momo_prt.core.convert import convert
    from momo_prt.core.experiments import qualitative
    from momo_prt.core.files.model_io import read_model, write_model
    from momo_prt.core.files.transfer_model_io import read_transfer_model, write_transfer_model
    from momo_prt.core.prt.transfer_model import build
    path, tm_path = os.path.join(out, "ict_face.h5"), os.path.join(out, "ict_transfer_model.h5")
    if not os.path.exists(path):
        log(f"converting ICT-FaceKit from {args.ict} …")
        write_model(convert(args.ict, "ict").model, path)
    ict = read_model(path)
    if not os.path.exists(tm_path):
        J = ict.expression.rank
        log(f"baking ICT's transfer model with Embree: K = 10, J = {J} blendshapes, M = {2 * (10 + J)} faces …")
        bake = baking.bake_function("bvh", 400, 3, 0, method="auto")
        write_transfer_model(build(ict, 10, 2 * (10 + J), bake, 3, 400, "bvh", cache_dir=os.path.join(out, "bake-cache"),
                                   progress=_bar("  bakes"), model_file=path, n_expression=J), tm_path)
    log(f"qualitative experiment with the built-in face and ICT-FaceKit ({args.photo_iterations} iterations per fit) …")
    target = os.path.join(qual, "with_ict")
    qualitative.run(face, truth, tm, photo, None, target, args.photo_iterations, args.seed, robust_light=0.2,
                    compare=qualitative.ModelSet("ICT-FaceKit", ict, ict, read_transfer_model(tm_path)))
    return os.path.join(target, "report.md")


def _bar(label):
    from momo_prt.commands.common import progress_printer
    return progress_printer("[demo] " + label)


if __name__ == "__main__":
    main()
