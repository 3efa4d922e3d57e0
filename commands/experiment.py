"""`cli.py experiment`: the tutorial's two experiments — quantitative (PRT vs local on synthetic
targets) and qualitative (one photo)."""
from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import asdict

from ..core.files import strict_json
from .common import (blender_images, close_client, cluster_arguments, cluster_client, cluster_progress,
                     deferred_interrupt, end_progress_line, fail, progress_printer)


def add_parser(sub):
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
    s.add_argument("--mode-finder", action=argparse.BooleanOptionalAction, default=False,
                   help="the fits' mode finder before the chain (default: off, the chain alone, as the tutorial)")
    s.add_argument("--jobs", type=int, default=1, help="quantitative: targets fitted in parallel processes")
    s.add_argument("--expression-components", type=int, default=0,
                   help="quantitative: targets with expressions of this many components, fitted with them; the "
                        "report adds the expression error (mean vertex distance of the expression part, mm)")
    cluster_arguments(s, "the quantitative experiment's targets (one target per task)")
    s.add_argument("--samples", type=int, default=0,
                   help="posterior samples per fit; quantitative: every 10th after 500 burn-in iterations, the "
                        "report adds their calibration per target and method, raw and tempered (calibration.csv); "
                        "both: samples.h5, uncertainty.png and uncertainty.json beside each fit's files")
    s.add_argument("--image", help="qualitative: the photo")
    s.add_argument("--landmarks", help="qualitative: its TLMS 2D landmarks (default: detected in the photo)")
    s.add_argument("--robust-light", type=float, default=None, help="qualitative: trimmed light solver fraction")
    s.add_argument("--compare-model", metavar="MODEL.h5", help="qualitative: a second face model fitted to the same "
                   "photo, side by side in the report (e.g. one from `convert`)")
    s.add_argument("--compare-deluminated", metavar="MODEL.h5", help="qualitative: its deluminated model (default: "
                   "--compare-model itself, right for a model without baked-in occlusion such as ICT-FaceKit)")
    s.add_argument("--compare-transfer-model", metavar="TM.h5", help="qualitative: the transfer model of the second "
                   "deluminated model (required with --compare-model)")
    s.add_argument("--compare-name", help="qualitative: the second model's name in the report (default: its file name)")
    s.set_defaults(func=run)


def run(args):
    from ..core.files import model_io
    from ..core.files import transfer_model_io
    model = model_io.read_model(args.model)
    delum = model_io.read_model(args.deluminated)
    tm = transfer_model_io.read_transfer_model(args.transfer_model)
    tm.check_model(delum)
    if args.kind == "quantitative":
        return _quantitative(args, model, delum, tm)
    return _qualitative(args, model, delum, tm)


def _quantitative(args, model, delum, tm):
    from ..core.experiments import quantitative, report
    from ..core.experiments.experiment_jobs import experiment_set
    t0 = time.perf_counter()
    settings = quantitative.QuantitativeSettings(targets=args.targets, candidates=args.candidates,
                                                 iterations=args.iterations, seed=args.seed,
                                                 n_expression=args.expression_components, samples=args.samples,
                                                 mode_finder=args.mode_finder)
    extra = {}
    files = {"model": args.model, "deluminated": args.deluminated, "transfer_model": args.transfer_model}
    client = cluster_client(args) if args.scheduler or args.cluster else None      # reachable before anything
    outputs = experiment_set("quantitative", args.out, asdict(settings), model, files)
    with outputs:
        if outputs.resumes:
            print(f"note: resuming from {outputs.folder}", file=sys.stderr)
        try:
            if client is not None:
                try:
                    results, sent = quantitative.run_on_cluster(client, files, settings, outputs.folder,
                                                                progress=cluster_progress("targets"))
                finally:
                    close_client(client)
                extra = {"tasks_sent": sent}
            else:
                results = quantitative.run(model, delum, tm, settings, outputs.folder, jobs=args.jobs,
                                           progress=progress_printer("targets"))
            summary = quantitative.summarize(results)
            setup = quantitative.Setup(model, delum, tm, settings)
            with deferred_interrupt() as interrupted:
                report.write_report(setup, results, summary, asdict(settings), time.perf_counter() - t0,
                                    outputs.folder)
                where, note = outputs.commit()
        except BaseException:
            if outputs.left_note():
                end_progress_line()
                print(f"note: {outputs.left_note()}", file=sys.stderr)
            raise
    if note:
        print(f"note: {note}", file=sys.stderr)
    print(quantitative.tutorial_printout(summary), file=sys.stderr)
    print(strict_json.dumps({"report": os.path.join(where, "report.md"), "seconds": round(time.perf_counter() - t0, 1),
                      **extra}, "the result"))
    return 130 if interrupted() else 0


def _compare_set(args):
    """The second model of the qualitative experiment (--compare-*), read and checked; or None."""
    if not args.compare_model:
        if args.compare_deluminated or args.compare_transfer_model:
            fail("--compare-deluminated and --compare-transfer-model need --compare-model")
        return None
    if not args.compare_transfer_model:
        fail("--compare-model needs --compare-transfer-model (the transfer model of its deluminated model)")
    from ..core.experiments.qualitative import ModelSet
    from ..core.files import model_io
    from ..core.files.transfer_model_io import read_transfer_model
    m = model_io.read_model(args.compare_model)
    d = model_io.read_model(args.compare_deluminated) if args.compare_deluminated else m
    tm = read_transfer_model(args.compare_transfer_model)
    tm.check_model(d)
    name = args.compare_name or os.path.splitext(os.path.basename(args.compare_model))[0]
    return ModelSet(name, m, d, tm)


def _qualitative(args, model, delum, tm):
    from ..core.experiments import qualitative
    from ..core.files import landmarks
    t0 = time.perf_counter()
    if not args.image:
        fail("experiment qualitative needs --image (and --landmarks, or they are detected)")
    images = blender_images("experiment qualitative")
    target = images.read_image(args.image)
    lms = (landmarks.read_tlms(args.landmarks, 2) if args.landmarks
           else qualitative.detected_landmarks(target, delum, args.image))
    compare = _compare_set(args)
    progress = progress_printer("fit")
    from ..core.experiments.experiment_jobs import experiment_set
    with experiment_set("qualitative", args.out, {"iterations": args.iterations, "seed": args.seed,
                                                  "samples": args.samples, "mode_finder": args.mode_finder,
                                                  "robust_light": args.robust_light,
                                                  "compare_model": args.compare_model}, model,
                        {"model": args.model, "deluminated": args.deluminated, "transfer_model": args.transfer_model,
                         "image": args.image, "landmarks": args.landmarks}) as outputs:
        qualitative.run(model, delum, tm, target, lms if args.landmarks or compare is None else None, outputs.folder,
                        args.iterations, args.seed, args.robust_light,
                        progress=lambda name, step: progress(step.iteration, step.total) if step.phase == "image"
                        else None, samples=args.samples, mode_finder=args.mode_finder, compare=compare)
        with deferred_interrupt() as interrupted:
            where, note = outputs.commit()
    if note:
        print(f"note: {note}", file=sys.stderr)
    print(strict_json.dumps({"report": os.path.join(where, "report.md"),
                      "seconds": round(time.perf_counter() - t0, 1)}, "the result"))
    return 130 if interrupted() else 0
