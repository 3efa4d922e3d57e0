"""The command line of momo_prt: the same code as the Blender operators (cli.py starts it).

Commands: info, synth, instance, render, params, bake, transfer-model, deluminate, fit,
experiment, landmarks, texture. Exit status: 0 success, 2 bad arguments (with usage), 1 on an error, reported as
one line ``error: ...`` on stderr (a traceback only with --debug), 130 when interrupted.
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import time

from .core.errors import MomoError
from .core.fitting import options as fit_options


def _floats(text: str):
    if text is None or text == "":
        return []
    try:
        return [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got '{text}'") from None


def cmd_info(args):
    from .core import model_io as io
    model = io.read_model(args.model)
    print(json.dumps(io.model_info(model)))
    return 0


def cmd_synth(args):
    from .blender import baking
    from .core import synthetic
    baking.require_ray_casting()
    from .blender import raycast
    t0 = time.perf_counter()
    paths = synthetic.write_synthetic(args.out, args.level, args.seed, raycast.ambient_occlusion)
    print(json.dumps({**paths, "level": args.level, "seed": args.seed,
                      "seconds": round(time.perf_counter() - t0, 3)}))
    return 0


def cmd_instance(args):
    from .core import model_io as io
    from .core import ply
    model = io.read_model(args.model)
    expression = args.expression if model.has_expression else None
    if args.expression and not model.has_expression:
        _fail(f"{args.model}: the model has no expression model (--expression given)")
    inst = model.instance(args.shape or None, args.color or None, expression or None)
    ply.write_ply(args.out, inst.points, inst.triangles, inst.colors)
    print(json.dumps({"out": os.path.abspath(args.out), "vertices": model.n_vertices,
                      "triangles": model.n_triangles}))
    return 0


def _size(text: str):
    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 128x128, got '{text}'") from None


def _bpy_module(name, what):
    try:
        return importlib.import_module(f".blender.{name}", __package__)
    except ImportError:
        _fail(f"{what} needs Blender's image API: run it with blender -b -P cli.py or the bpy venv")


def cmd_render(args):
    from .core import model_io as io
    from .core import params_io as pio
    from .core import renderer as rend
    from .core import landmarks as lmio
    images = _bpy_module("images", "render")
    model = io.read_model(args.model)
    params = pio.read_rps(args.params)
    momo = params.momo
    if args.shape is not None:
        momo = momo.copy_with(shape=tuple(args.shape))
    if args.color is not None:
        momo = momo.copy_with(color=tuple(args.color))
    if args.expression is not None:
        momo = momo.copy_with(expression=tuple(args.expression))
    for name, values, rank in (("shape", momo.shape, model.shape.rank), ("color", momo.color, model.color.rank),
                               ("expression", momo.expression, model.ranks()["expression"])):
        if len(values) > rank:
            _fail(f"{len(values)} {name} coefficients for a model with {rank} {name} components")
    params = params.with_momo(momo)
    if args.size:
        params = params.fit_to_image_size(*args.size)
    if args.transfer_model:
        from .core import transfer_model as tmod
        renderer = rend.PRTRenderer(model, tmod.read_transfer_model(args.transfer_model))
    else:
        renderer = rend.MoMoRenderer(model)
    image = renderer.render(params)
    images.write_png(args.out, image)
    out = {"out": os.path.abspath(args.out), "width": params.image_size.width, "height": params.image_size.height,
           "face_pixels": int(image[..., 3].sum())}
    if args.landmarks_out:
        lmio.write_tlms(args.landmarks_out, renderer.render_landmarks(params, occlusion=args.landmark_visibility))
        out["landmarks"] = os.path.abspath(args.landmarks_out)
    print(json.dumps(out))
    return 0


def progress_printer(label):
    """report(done, total): a one-line percentage on stderr, rewritten in place."""
    state = {"last": -1}

    def report(done, total):
        pct = int(100 * done / max(total, 1))
        if pct != state["last"]:
            state["last"] = pct
            print(f"\r{label}: {done}/{total} ({pct}%)", end="" if done < total else "\n", file=sys.stderr,
                  flush=True)
    return report


def _baker(backend, samples, bands, bounces, progress=None, jobs=1, method="auto"):
    """bake(points, triangles, normals) -> transfer for the chosen backend (blender.baking)."""
    from .blender import baking
    baking.check(backend, bounces)
    baking.require_ray_casting()
    return baking.bake_function(backend, samples, bands, bounces, method=method, jobs=jobs, progress=progress)


def cmd_bake(args):
    from .core import model_io as io
    from .core import transfer_model as tmod
    from .core import transfer as tr
    from .core import mesh
    tr.check_bands(args.bands)
    tr.check_samples(args.samples)
    if args.backend == "bvh" and args.ray_method != "loop" and args.jobs > 1:
        print(f"note: --jobs ignored with --ray-method {args.ray_method} (it uses all cores itself)", file=sys.stderr)
    bake = _baker(args.backend, args.samples, args.bands, args.bounces, progress=progress_printer("bake"), jobs=args.jobs,
                  method=args.ray_method)
    model = io.read_model(args.model)
    if len(args.shape) > model.shape.rank:
        _fail(f"{len(args.shape)} shape coefficients for a model with {model.shape.rank} shape components")
    pts = model.shape_points(args.shape or None)
    t = bake(pts, model.triangles, mesh.vertex_normals(pts, model.triangles))
    import numpy as np
    tm = tmod.LinearTransferModel(t.astype(np.float32), np.zeros((0,) + t.shape, np.float32), args.bands,
                                  tmod.model_fingerprint(model, 0), args.bounces, args.samples, args.backend, 1, 0,
                                  0.0, os.path.abspath(args.model))
    tmod.write_transfer_model(tm, args.out)
    ao = tr.ambient_occlusion(t)
    print(json.dumps({"out": os.path.abspath(args.out), "vertices": model.n_vertices, "coefficients": t.shape[1],
                      "ambient_occlusion": {"min": float(ao.min()), "mean": float(ao.mean())}}))
    return 0


def cmd_transfer_model(args):
    from .core import model_io as io
    from .core import transfer_model as tmod
    from .core import transfer as tr
    tr.check_bands(args.bands)
    tr.check_samples(args.samples)
    bake = _baker(args.backend, args.samples, args.bands, 0, method=args.ray_method)
    model = io.read_model(args.model)
    K = args.components
    rank = model.expression.rank if model.has_expression else 0
    J = min(5, rank) if args.expression_components is None else args.expression_components
    if J and not rank:
        print(f"note: {args.model} has no expression model: --expression-components ignored", file=sys.stderr)
        J = 0
    M = args.shapes if args.shapes is not None else 2 * (K + J)
    if args.backend == "cycles" and args.jobs > 1:
        print("note: --jobs ignored with the Cycles backend (Cycles uses all cores itself)", file=sys.stderr)
        args.jobs = 1
    cache = args.cache or os.path.join(os.path.dirname(os.path.abspath(args.out)), ".transfer-cache")
    t0 = time.perf_counter()
    extra = {}
    if args.scheduler or args.cluster:
        if args.backend != "bvh" or args.ray_method not in ("auto", "embree"):
            _fail("--scheduler/--cluster bake with Embree on the workers: use --backend bvh with --ray-method "
                  "auto or embree")
        client = _cluster_client(args)
        try:
            tm, sent = tmod.build_on_cluster(client, model, args.model, K, M, args.bands, args.samples, args.backend,
                                             args.seed, args.ridge, cache, os.path.abspath(args.model), J,
                                             progress=_cluster_progress("bakes"))
        finally:
            _close_client(client)
        extra = {"tasks_sent": sent}
    else:
        tm = tmod.build(model, K, M, bake, args.bands, args.samples, args.backend, args.seed, args.ridge,
                        cache_dir=cache, progress=progress_printer("bakes"), jobs=args.jobs,
                        model_file=os.path.abspath(args.model), n_expression=J)
    tmod.write_transfer_model(tm, args.out)
    print(json.dumps({"out": os.path.abspath(args.out), "components": K, "expression_components": J, "shapes": M,
                      "held_out": tm.held_out,
                      "seconds": round(time.perf_counter() - t0, 2), "cache": cache, **extra}))
    return 0


def _cluster_client(args):
    from .core import cluster
    if args.scheduler and args.cluster:
        _fail("give --scheduler or --cluster, not both")
    return cluster.connect(scheduler=args.scheduler, cluster=args.cluster)


def _close_client(client):
    cluster = getattr(client, "cluster", None)
    client.close()
    if cluster is not None:
        cluster.close()


def _cluster_progress(label):
    from .core import cluster
    return cluster.progress_line(label)


def _cluster_arguments(s, what):
    s.add_argument("--scheduler", metavar="ADDRESS",
                   help=f"run {what} on a running Dask scheduler (e.g. tcp://host:8786; needs dask and distributed)")
    s.add_argument("--cluster", metavar="local[:N]", help=f"run {what} on a local Dask cluster of N worker processes")


def cmd_deluminate(args):
    from .core import model_io as io
    from .core import transfer_model as tmod
    from .core import delumination as dl
    model = io.read_model(args.model)
    tm = tmod.read_transfer_model(args.transfer_model)
    out = dl.deluminate(model, tm, args.samples, args.seed, args.floor, progress=progress_printer("deluminate"),
                        method=args.method)
    io.write_model(out, args.out)
    print(json.dumps({"out": os.path.abspath(args.out), "color_components": out.color.rank,
                      "mean_albedo_change": float((out.color.mean / model.color.mean - 1).mean())}))
    return 0


def cmd_fit(args):
    import signal
    from .core import model_io as io
    from .core import params_io as pio
    from .core import landmarks as lmio
    from .core.fitting import setup as setup_mod
    from .core.fitting import outputs
    from .core import metrics
    images = _bpy_module("images", "fit")
    model = io.read_model(args.model)
    target = images.read_image(args.image)
    landmarks = lmio.read_tlms(args.landmarks, 2)
    truth = pio.read_rps(args.ground_truth) if args.ground_truth else None
    tm = None
    if args.transfer_model:
        from .core import transfer_model as tmod
        tm = tmod.read_transfer_model(args.transfer_model)
    options = fit_options.from_arguments(args)
    init = pio.read_rps(args.init) if args.init else None
    setup = setup_mod.FitSetup(model, target, landmarks, options, tm, init)
    truth_fit = setup.to_fitting_image(truth) if truth is not None else None
    if args.chains < 1:
        _fail(f"--chains must be at least 1, got {args.chains}")
    if args.chains > 1 and options.samples == 0:
        _fail("--chains needs --samples N (the chains' posterior samples are what is merged)")
    from .core.fitting import chains as chain_mod
    seeds = chain_mod.chain_seeds(options.seed, args.chains)
    import dataclasses
    others = chain_mod.ChainPool(
        lambda seed: setup_mod.FitSetup(model, target, landmarks, dataclasses.replace(options, seed=seed), tm, init),
        seeds[1:], args.chains - 1)
    os.makedirs(args.out, exist_ok=True)
    rows, last = [], None
    interrupted = False

    def on_sigint(signum, frame):
        nonlocal interrupted
        interrupted = True
    old = signal.signal(signal.SIGINT, on_sigint)
    t0 = t_image = time.perf_counter()
    gen = setup.steps()
    report = progress_printer("fit")
    result = None
    try:
        while True:
            if interrupted:
                gen.close()
                break
            try:
                step = next(gen)
            except StopIteration as stop:
                result = stop.value
                break
            last = step
            if step.phase == "init":
                t_image = time.perf_counter()
            if step.phase == "pose":            # not an MH step: no trace row
                continue
            row = outputs.trace_row(step)
            if truth is not None and step.phase == "image" and (step.iteration % 100 == 0
                                                                  or step.iteration == step.total):
                row.update(metrics.ground_truth_errors(setup.view_renderer, step.current, truth_fit, setup.target))
            rows.append(row)
            if step.phase in ("image", "sample"):
                report(step.iteration + (options.iterations if step.phase == "sample" else 0),
                       options.iterations + (step.total if step.phase == "sample" else 0))
    finally:
        # Inside `blender -b` the old handler is Blender's C handler, which Python sees as None
        # and cannot put back: hand Ctrl-C to Python's default then.
        signal.signal(signal.SIGINT, old if old is not None else signal.default_int_handler)
    if last is None:
        others.cancel()
        _fail("the fit produced no state")
    best = result.best if result is not None else last.best
    uncertainty = None
    if options.samples and result is not None and not interrupted:
        chains = [result.samples] + others.results()
        uncertainty = outputs.write_uncertainty_outputs(args.out, setup, best, chains, images.write_png, seeds,
                                                        truth)
        if uncertainty["rhat_warning"]:
            print(f"note: the chains have not mixed (split-R̂ > 1.1 for {', '.join(uncertainty['rhat_warning'])}): "
                  "run longer (--samples, --sample-every) or more chains", file=sys.stderr)
    else:
        others.cancel()
    summary = outputs.write_fit_outputs(
        args.out, setup, best, images.write_png, model_uri=os.path.abspath(args.model), trace=rows, truth=truth,
        extra={"image": os.path.abspath(args.image),
               "iterations_done": (last.iteration if last.phase == "image" else
                                   options.iterations if last.phase == "sample" else 0), "interrupted": interrupted,
               "samples": uncertainty["samples"] if uncertainty else 0,
               "seconds": round(time.perf_counter() - t0, 2),
               "image_chain_seconds": round(time.perf_counter() - t_image, 3), "best_log_image": last.best_log_image,
               "acceptance": {k: {"accepted": a, "proposed": n} for k, (a, n) in sorted(last.acceptance.items())}})
    print(json.dumps({"out": os.path.abspath(args.out), "seconds": summary["seconds"],
                      "landmark_error_px": summary["landmark_error_px"], "avgImageError": summary["avgImageError"],
                      "interrupted": interrupted,
                      **({"uncertainty": {k: uncertainty[k] for k in ("samples", "position_std", "rhat_warning")}}
                         if uncertainty else {}),
                      **({"crop": summary["crop"], "landmark_error_photo_px": summary["landmark_error_photo_px"]}
                         if "crop" in summary else {})}))
    return 130 if interrupted else 0


def cmd_experiment(args):
    from .core import model_io as io
    from .core import transfer_model as tmod
    model = io.read_model(args.model)
    delum = io.read_model(args.deluminated)
    tm = tmod.read_transfer_model(args.transfer_model)
    tm.check_model(delum)
    t0 = time.perf_counter()
    if args.kind == "quantitative":
        from .core.experiments import quantitative as q
        from .core.experiments import report as rep
        from dataclasses import asdict
        settings = q.QuantitativeSettings(targets=args.targets, candidates=args.candidates,
                                          iterations=args.iterations, seed=args.seed,
                                          n_expression=args.expression_components, samples=args.samples)
        extra = {}
        if args.scheduler or args.cluster:
            client = _cluster_client(args)
            try:
                results, sent = q.run_on_cluster(client, {"model": args.model, "deluminated": args.deluminated,
                                                          "transfer_model": args.transfer_model}, settings, args.out,
                                                 progress=_cluster_progress("targets"))
            finally:
                _close_client(client)
            extra = {"tasks_sent": sent}
        else:
            results = q.run(model, delum, tm, settings, args.out, jobs=args.jobs, progress=progress_printer("targets"))
        summary = q.summarize(results)
        setup = q.Setup(model, delum, tm, settings)
        path = rep.write_report(setup, results, summary, asdict(settings), time.perf_counter() - t0, args.out)
        print(q.tutorial_printout(summary), file=sys.stderr)
        print(json.dumps({"report": os.path.abspath(path), "seconds": round(time.perf_counter() - t0, 1), **extra}))
        return 0
    if not args.image:
        _fail("experiment qualitative needs --image (and --landmarks, or they are detected)")
    from .core.experiments import qualitative as qual
    from .core import landmarks as lmio
    images = _bpy_module("images", "experiment qualitative")
    target = images.read_image(args.image)
    lms = lmio.read_tlms(args.landmarks, 2) if args.landmarks else qual.detected_landmarks(target, delum, args.image)
    report = progress_printer("fit")
    qual.run(model, delum, tm, target, lms, args.out, args.iterations, args.seed, args.robust_light,
             progress=lambda name, s: report(s.iteration, s.total) if s.phase == "image" else None,
             samples=args.samples)
    print(json.dumps({"report": os.path.abspath(os.path.join(args.out, "report.md")),
                      "seconds": round(time.perf_counter() - t0, 1)}))
    return 0


def cmd_params(args):
    from .core import params_io as pio
    sys.stdout.write(pio.dumps(pio.read_rps(args.show), pretty=True))
    return 0


class CliError(Exception):
    """An error reported as one line, exit status 1."""


def _fail(message):
    raise CliError(message)


def _bake_arguments(s, jobs_help):
    """The ray-casting flags that bake and transfer-model share."""
    s.add_argument("--samples", type=int, default=900, help="ray directions per vertex (default 900)")
    s.add_argument("--bands", type=int, default=3, help="SH bands 1–5 (default 3 = 9 coefficients)")
    s.add_argument("--backend", choices=("bvh", "cycles"), default="bvh", help="ray caster (default bvh)")
    s.add_argument("--jobs", type=int, default=1, help=jobs_help)
    s.add_argument("--ray-method", choices=("auto", "embree", "batch", "loop"), default="auto",
                   help="bvh backend kernel: embree (embreex wheel), batch (Blender's BVH via Geometry Nodes), "
                        "loop (BVHTree.ray_cast per ray); auto = embree if installed, else batch")


def cmd_landmarks(args):
    """landmarks detect IMG --out L.tlms: the photo's landmarks, named as the model names them."""
    from .core import landmarks as lmio
    from .core.detection import detector
    images = _bpy_module("images", "landmarks detect")
    names = None
    if args.model:
        from .core import model_io as io
        names = set(io.read_model(args.model).landmarks)
    t0 = time.perf_counter()
    image = images.read_image(args.image)
    faces = detector.detect_all(image, names, source=args.image)
    if not faces:
        _fail(f"{args.image}: no face found")
    if args.face >= len(faces):
        _fail(f"{args.image}: --face {args.face} asked for, but {len(faces)} found (0 = the largest)")
    face = faces[args.face]
    if not face.landmarks:
        _fail(f"{args.image}: the face was found, but {args.model} has none of the detectable landmark names")
    lmio.write_tlms(args.out, face.tlms())
    out = {"out": os.path.abspath(args.out), "faces": len(faces), "face": args.face,
           "box": [round(float(v), 2) for v in face.box], "score": round(face.score, 4),
           "presence": round(face.presence, 4), "landmarks": len(face.landmarks),
           "not_visible": [l.name for l in face.landmarks if not l.visible],
           "confidence": {l.name: round(l.confidence, 3) for l in face.landmarks},
           "seconds": round(time.perf_counter() - t0, 3)}
    if names is not None:
        out["model_names_not_detectable"] = sorted(names - {l.name for l in face.landmarks})
    print(json.dumps(out))
    return 0


def cmd_texture(args):
    """texture MODEL --fit fit.rps --image PHOTO --out DIR: the photo and de-lit albedo textures
    in the model's UV layout, and the textured face as OBJ + MTL and glTF."""
    from .core import asset_export as ax
    from .core import model_io as io
    from .core import params_io as pio
    from .core import texture as tx
    from .core import uv as uvm
    images = _bpy_module("images", "texture")
    if args.size <= 0:
        _fail(f"--size must be a positive number of texels, got {args.size}")
    t0 = time.perf_counter()
    options = tx.TextureOptions(size=args.size)
    model = io.read_model(args.model)
    params = pio.read_rps(args.fit)
    tx.check_fit_for_model(model, params, f"{args.fit}")
    photo = images.read_image(args.image)
    tm = None
    if args.transfer_model:
        from .core import transfer_model as tmod
        tm = tmod.read_transfer_model(args.transfer_model)
    uv = uvm.layout_for(model, args.model)
    result = tx.bake(model, params, photo, uv, tm, options)
    out = os.path.abspath(args.out)
    paths = ax.write_textured_face(out, model, params, uv, result)
    print(json.dumps({"out": out, "files": paths, "delighting": "prt" if tm is not None else "local",
                      **result.stats, "seconds": round(time.perf_counter() - t0, 3)}))
    return 0


def build_parser():
    p = argparse.ArgumentParser(prog="cli.py", description="momo_prt: Morphable Models with self-shadowing")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    s = sub.add_parser("info", help="summary of a Morphable Model file as JSON")
    s.add_argument("model", help="model HDF5 file (file.h5 or file.h5#/root)")
    s.set_defaults(func=cmd_info)

    s = sub.add_parser("synth", help="write the built-in synthetic face (face.h5, face_deluminated.h5)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--level", choices=("low", "medium", "high"), default="medium",
                   help="mesh resolution: ~1.5k, ~6k or ~24k vertices (default medium)")
    s.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    s.set_defaults(func=cmd_synth)

    s = sub.add_parser("instance", help="write a model instance as a PLY mesh with vertex colours")
    s.add_argument("model")
    s.add_argument("--shape", type=_floats, default=[], help="shape coefficients a,b,... (std devs)")
    s.add_argument("--color", type=_floats, default=[], help="colour coefficients a,b,...")
    s.add_argument("--expression", type=_floats, default=[], help="expression coefficients a,b,...")
    s.add_argument("--out", required=True, help="output .ply")
    s.set_defaults(func=cmd_instance)

    s = sub.add_parser("render", help="render a model with render parameters (.rps) to a PNG")
    s.add_argument("model")
    s.add_argument("--params", required=True, help="render parameters, .rps JSON V1–V4")
    s.add_argument("--out", required=True, help="output PNG (RGBA; alpha = face mask)")
    s.add_argument("--landmarks-out", help="write the model landmarks as TLMS 2D (window pixels)")
    s.add_argument("--landmark-visibility", action="store_true",
                   help="mark landmarks hidden by the face as invisible (the reference marks all visible)")
    s.add_argument("--size", type=_size, help="image size WxH (fits the .rps view into it, keeping the aspect)")
    s.add_argument("--shape", type=_floats, default=None, help="shape coefficients (default: the .rps ones)")
    s.add_argument("--color", type=_floats, default=None, help="colour coefficients (default: the .rps ones)")
    s.add_argument("--expression", type=_floats, default=None, help="expression coefficients")
    s.add_argument("--transfer-model", help="render with self-shadowing (PRT) using this transfer model")
    s.set_defaults(func=cmd_render)

    s = sub.add_parser("bake", help="bake the SH occlusion transfer of one shape (PRT)")
    s.add_argument("model")
    s.add_argument("--out", required=True, help="output transfer HDF5 (a transfer model with K = 0)")
    s.add_argument("--shape", type=_floats, default=[], help="shape coefficients of the baked instance")
    _bake_arguments(s, "processes for --ray-method loop (default 1)")
    s.add_argument("--bounces", type=int, default=0, help="light bounces (0 = occlusion only)")
    s.set_defaults(func=cmd_bake)

    s = sub.add_parser("transfer-model", help="learn the linear transfer model (shape coefficients → transfer)")
    s.add_argument("model")
    s.add_argument("--out", required=True, help="output transfer model HDF5")
    s.add_argument("--components", type=int, default=50, help="shape components K (default 50)")
    s.add_argument("--expression-components", type=int, default=None,
                   help="expression components J the transfer depends on (default 5, at most the model's; "
                        "0 without an expression model)")
    s.add_argument("--shapes", type=int, default=None, help="sampled faces M (default 2(K+J))")
    _bake_arguments(s, "parallel bake processes for --ray-method loop (default 1)")
    s.add_argument("--seed", type=int, default=0, help="seed of the sampled shapes")
    s.add_argument("--ridge", type=float, default=0.0, help="ridge penalty on the slopes")
    s.add_argument("--cache", help="per-shape bake cache folder (default: .transfer-cache next to --out)")
    _cluster_arguments(s, "the bakes (one Embree bake per task)")
    s.set_defaults(func=cmd_transfer_model)

    s = sub.add_parser("deluminate", help="build the shadow-free colour model from a model and its transfer model")
    s.add_argument("model", help="standard model (colours with baked-in ambient occlusion)")
    s.add_argument("--transfer-model", required=True, help="transfer model of this model's shape")
    s.add_argument("--out", required=True, help="output model HDF5 (shape and landmarks kept)")
    s.add_argument("--method", choices=("expected", "sampled"), default="expected",
                   help="divide by the expected shape's occlusion (exact, default) or by sampled shapes' occlusion")
    s.add_argument("--samples", type=int, default=None, help="colour samples of --method sampled (default max(10·K, 200))")
    s.add_argument("--floor", type=float, default=0.05, help="lowest ambient occlusion divided by (default 0.05)")
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(func=cmd_deluminate)

    s = sub.add_parser("fit", help="fit the model to a photo and its landmarks (Metropolis-Hastings)")
    s.add_argument("model")
    s.add_argument("--image", required=True, help="target photo (PNG/JPEG)")
    s.add_argument("--landmarks", required=True, help="target landmarks, TLMS 2D (pixels)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--transfer-model", help="fit with self-shadowing (PRT); use the deluminated model")
    fit_options.add_arguments(s)
    s.add_argument("--init", help="initial render parameters (.rps; default: the default square, fitted to the image)")
    s.add_argument("--ground-truth", help="true render parameters (.rps): errors in trace.csv and summary.json")
    s.add_argument("--chains", type=int, default=1,
                   help="with --samples: independent chains (the whole fit with seeds S, S+1, …) in parallel "
                        "processes, their samples merged (default 1)")
    s.set_defaults(func=cmd_fit)

    s = sub.add_parser("experiment", help="the tutorial's experiments: quantitative or qualitative")
    s.add_argument("kind", choices=("quantitative", "qualitative"))
    s.add_argument("--model", required=True, help="standard model (colours with baked-in occlusion)")
    s.add_argument("--deluminated", required=True, help="deluminated model (true albedo)")
    s.add_argument("--transfer-model", required=True, help="transfer model of the deluminated model")
    s.add_argument("--out", required=True, help="output folder (report.md, report.html, metrics.csv, summary.json)")
    s.add_argument("--targets", type=int, default=4, help="quantitative: targets (tutorial 4; ≥ 8 recommended)")
    s.add_argument("--candidates", type=int, default=200, help="quantitative: candidate faces and lights (200)")
    s.add_argument("--iterations", type=int, default=100, help="fit iterations (tutorial 100; 10000 for results)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--jobs", type=int, default=1, help="quantitative: targets fitted in parallel processes")
    s.add_argument("--expression-components", type=int, default=0,
                   help="quantitative: targets with expressions of this many components, fitted with them; the "
                        "report adds the expression error (mean vertex distance of the expression part, mm)")
    _cluster_arguments(s, "the quantitative experiment's targets (one target per task)")
    s.add_argument("--samples", type=int, default=0,
                   help="posterior samples per fit; quantitative: every 10th after 500 burn-in iterations, the "
                        "report adds their calibration per target and method, raw and tempered (calibration.csv); "
                        "both: samples.h5, uncertainty.png and uncertainty.json beside each fit's files")
    s.add_argument("--image", help="qualitative: the photo")
    s.add_argument("--landmarks", help="qualitative: its TLMS 2D landmarks (default: detected in the photo)")
    s.add_argument("--robust-light", type=float, default=None, help="qualitative: trimmed light solver fraction")
    s.set_defaults(func=cmd_experiment)

    s = sub.add_parser("landmarks", help="landmarks of a photo: detect them (offline, MediaPipe's models)")
    lsub = s.add_subparsers(dest="landmarks_command", metavar="ACTION")
    lsub.required = True
    d = lsub.add_parser("detect", help="detect a face's landmarks and write them as TLMS 2D (pixels)")
    d.add_argument("image", help="the photo (PNG/JPEG; grey, RGB(A), 8/16-bit)")
    d.add_argument("--out", required=True, help="output TLMS 2D file")
    d.add_argument("--model", help="keep only the landmark names this model (HDF5) has")
    d.add_argument("--face", type=int, default=0, help="which face when there are several: 0 = the largest (default)")
    d.set_defaults(func=cmd_landmarks)

    s = sub.add_parser("texture", help="UV textures of a fit: the photo projected, and the albedo with the light "
                                       "(and self-shadowing) divided out; OBJ + MTL and glTF of the textured face")
    s.add_argument("model", help="the model that was fitted (with PRT: the deluminated model)")
    s.add_argument("--fit", required=True, help="the fit's render parameters of the whole photo (DIR/fit.rps)")
    s.add_argument("--image", required=True, help="the photo that was fitted (full resolution)")
    s.add_argument("--out", required=True, help="output folder (texture_photo.png, texture_albedo.png, face.obj, "
                                                "face.mtl, face.glb)")
    s.add_argument("--size", type=int, default=1024, help="texture size in texels per side (default 1024)")
    s.add_argument("--transfer-model", help="de-light with self-shadowing (PRT): also writes the local de-lit "
                                            "texture and their difference")
    s.set_defaults(func=cmd_texture)

    s = sub.add_parser("params", help="render parameter files")
    s.add_argument("--show", required=True, metavar="P.rps", help="print any version as pretty V4 JSON")
    s.set_defaults(func=cmd_params)
    return p


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:   # argparse: usage already printed
        return int(e.code or 0)
    known_errors = (CliError, MomoError)
    import warnings
    # the core's notes (e.g. landmarks the model does not know) as one line each
    warnings.showwarning = lambda message, *a, **k: print(f"note: {message}", file=sys.stderr)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001  (one line for users, traceback with --debug)
        if args.debug:
            raise
        if isinstance(e, known_errors):
            msg = str(e)
        elif isinstance(e, OSError) and e.filename:    # e.g. "/proc/nope: No such file or directory"
            msg = f"{e.filename}: {e.strerror or e}"
        else:
            msg = f"{type(e).__name__}: {e}"
        print(f"error: {msg}", file=sys.stderr)
        return 1

