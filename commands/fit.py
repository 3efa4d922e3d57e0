"""`cli.py fit`: fit a model to a photo and its landmarks; the fit's files in a folder.

Ctrl-C stops the fit and writes the best state so far (exit status 130). The files are one set
(``core/files/output_set.py``): written beside ``--out`` and put in place whole; an interrupted
fit never replaces a complete earlier one (it goes to ``<out>.interrupted``).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys

from ..core.fitting.problem import options
from .common import blender_images, deferred_interrupt, fail, progress_printer
from ..core.files import strict_json


def add_parser(sub):
    s = sub.add_parser("fit", help="fit the model to a photo and its landmarks (Metropolis-Hastings)")
    s.add_argument("model")
    s.add_argument("--image", required=True, action=_Photo, dest="photos",
                   help="target photo (PNG/JPEG); several --image [--landmarks] pairs: photos of one person, "
                        "fitted jointly (one identity, each photo its own pose, camera, light and expression)")
    s.add_argument("--landmarks", action=_PhotoLandmarks, dest="photos",
                   help="the target landmarks of the --image before it, TLMS 2D (pixels)")
    s.add_argument("--detect-landmarks", action="store_true",
                   help="detect the landmarks of every photo given without --landmarks (offline detector)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--transfer-model", help="fit with self-shadowing (PRT); use the deluminated model")
    options.add_arguments(s)
    s.add_argument("--init", help="initial render parameters (.rps; default: the default square, fitted to the image)")
    s.add_argument("--ground-truth", help="true render parameters (.rps): errors in trace.csv and summary.json")
    s.add_argument("--chains", type=int, default=1,
                   help="with --samples: independent chains (the whole fit with seeds S, S+1, …) in parallel "
                        "processes, their samples merged (default 1)")
    s.set_defaults(func=run)


class _Photo(argparse.Action):
    """--image: a new photo, [image, landmarks or None]; landmarks given before it are its own."""

    def __call__(self, parser, namespace, value, option_string=None):
        photos = list(getattr(namespace, self.dest, None) or [])
        pending = getattr(namespace, "_pending_landmarks", None)
        photos.append([value, pending])
        namespace._pending_landmarks = None
        setattr(namespace, self.dest, photos)


class _PhotoLandmarks(argparse.Action):
    """--landmarks: the landmarks of the last --image (or of the next, when given first)."""

    def __call__(self, parser, namespace, value, option_string=None):
        photos = list(getattr(namespace, self.dest, None) or [])
        if photos and photos[-1][1] is None:
            photos[-1][1] = value
            setattr(namespace, self.dest, photos)
        elif getattr(namespace, "_pending_landmarks", None) is None:
            namespace._pending_landmarks = value
        else:
            parser.error("--landmarks given twice without an --image between them")


def _resolve_photos(args, images):
    """(images, landmarks) of the photos: each TLMS path, or with --detect-landmarks the
    detector's landmarks (names the model knows) for photos given without."""
    from ..core.files.model_io import read_model
    if getattr(args, "_pending_landmarks", None) is not None:
        fail(f"--landmarks {args._pending_landmarks}: no --image after it")
    paths, marks, names = [], [], None
    for k, (image, lms) in enumerate(args.photos, 1):
        if lms is None:
            if not args.detect_landmarks:
                fail(f"photo {k} ({image}): no --landmarks (give its TLMS file, or --detect-landmarks)")
            from ..core.detection import detector
            names = names if names is not None else set(read_model(args.model).landmarks)
            found = detector.detect(images.read_image(image), names=names, source=image).tlms()
            lms = [(lm.name, tuple(lm.point), lm.visible) for lm in found]
            print(f"note: photo {k} ({image}): {len(lms)} landmarks detected", file=sys.stderr)
        paths.append(image)
        marks.append(lms)
    return paths, marks


def run(args):
    """One photo or several of one person: the same fit (core/fitting/pipeline/fitter.py), its folder as one set."""
    from ..core.files import params_io
    from ..core.files.output_set import OutputSet
    from ..core.fitting.problem.photos import problem_of
    from ..core.fitting.problem.setup import FitSetup
    from ..core.fitting.running import outputs as fit_outputs, parallel_chains as chains, run as fit_run
    images = blender_images("fit")
    paths, inputs, targets, setups = _photos(args, images)
    several, opts = len(paths) > 1, inputs[0].options
    model, tm = setups[0].model, setups[0].transfer_model
    problem = problem_of(setups)
    truth = params_io.read_rps(args.ground_truth) if args.ground_truth else None
    fit = fit_run.FitRun(problem, trace=True, truth=truth)

    def chain_setup(seed):          # chains 1…C−1 (run beside this one): the same inputs, their own seeds
        return FitSetup.from_inputs(inputs[0].with_options(dataclasses.replace(opts, seed=seed)),
                                    target=targets[0], read_model=lambda path: model,
                                    read_transfer_model=lambda path: tm)
    seeds = chains.chain_seeds(opts.seed, args.chains)
    others = chains.ChainPool(chain_setup, seeds[1:], args.chains - 1)
    absolute = [os.path.abspath(i) for i in paths]
    with OutputSet(args.out, "fit", options.as_dict(problem.options), model=model,
                   inputs={"model": os.path.abspath(args.model), **({"images": absolute} if several
                                                                    else {"image": absolute[0]}),
                           **{k: os.path.abspath(v) for k, v in (("init", args.init),
                                                                 ("ground_truth", args.ground_truth)) if v}},
                   need_bytes=fit_outputs.estimated_bytes(problem, args.chains)) as outputs:
        with fit_run.stop_on_interrupt(fit):
            result = fit.run(_progress(problem.options.chain_iterations * len(problem)))
        if fit.last is None:
            others.cancel()
            fail("the fit produced no state")
        if opts.samples and result is not None:
            other_chains = others.results()
        else:
            other_chains = []
            others.cancel()
        with deferred_interrupt() as interrupted:       # the set is written whole or not at all
            summary, uncertainty = fit.write(outputs.folder, images.write_png, model_uri=os.path.abspath(args.model),
                                             images=absolute, extra=None if several else {"image": absolute[0]},
                                             other_chains=other_chains, seeds=seeds)
            where, note = outputs.commit(interrupted=fit.stopped or interrupted())
    if note:
        print(f"note: {note}", file=sys.stderr)
    if uncertainty and uncertainty["rhat_warning"]:
        print(f"note: the chains have not mixed (split-R̂ > 1.1 for {', '.join(uncertainty['rhat_warning'])}): "
              "run longer (--samples, --sample-every) or more chains", file=sys.stderr)
    for k in summary.get("inconsistent_photos", ()):
        print(f"note: photo {k} ({paths[k - 1]}): its landmarks are far from what the other photos' face "
              f"explains (landmark error {summary['photos'][k - 1]['landmark_error_px']:.1f} px) — another person, "
              "or wrong landmarks?", file=sys.stderr)
    print(strict_json.dumps(_printed(where, summary, fit.stopped, uncertainty), "the result"))
    return 130 if fit.stopped or interrupted() else 0


def _photos(args, images):
    """The photos' paths, FitInputs, target images and FitSetups (one model and transfer model,
    read once); the options checked against what several photos cannot do yet."""
    from ..core.fitting.problem.inputs import FitInputs
    from ..core.fitting.problem.setup import FitSetup
    paths, marks = _resolve_photos(args, images)
    for flag, given in (("--init", args.init), ("--ground-truth", args.ground_truth), ("--chains", args.chains > 1)):
        if len(paths) > 1 and given:
            fail(f"{flag} is not available for several photos yet (fit them one by one for it)")
    if args.chains < 1:
        fail(f"--chains must be at least 1, got {args.chains}")
    opts = options.from_arguments(args)
    if args.chains > 1 and opts.samples == 0:
        fail("--chains needs --samples N (the chains' posterior samples are what is merged)")
    inputs = [FitInputs(args.model, image, lms, opts, args.transfer_model, args.init)
              for image, lms in zip(paths, marks)]
    targets = [images.read_image(image) for image in paths]
    return paths, inputs, targets, FitSetup.of_photos(inputs, targets)


def _progress(iterations):
    """on_step: one percentage over the image chain and the sampling chain after it."""
    report = progress_printer("fit")

    def on_step(step):
        if step.phase in ("image", "sample"):
            sampling = step.phase == "sample"
            report(step.iteration + (iterations if sampling else 0), iterations + (step.total if sampling else 0))
    return on_step


def _printed(out, summary, interrupted, uncertainty) -> dict:
    """The JSON line on stdout: where the files are and the fit's main numbers (several photos:
    also their count and each photo's)."""
    printed = {"out": os.path.abspath(out), "seconds": summary["seconds"],
               "landmark_error_px": summary["landmark_error_px"], "avgImageError": summary["avgImageError"],
               "interrupted": interrupted}
    if "photos" in summary:
        printed.update(photos=len(summary["photos"]),
                       per_photo=[{k: p[k] for k in ("folder", "landmark_error_px", "avgImageError")}
                                  for p in summary["photos"]])
    if uncertainty:
        printed["uncertainty"] = {k: uncertainty[k] for k in ("samples", "position_std", "rhat_warning")}
    if "crop" in summary:
        printed.update(crop=summary["crop"], landmark_error_photo_px=summary["landmark_error_photo_px"])
    return printed
