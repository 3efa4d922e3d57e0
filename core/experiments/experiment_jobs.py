"""The experiments as long jobs: the same steps in Blender's process and in a worker process
(:mod:`core.worker`). Each returns the path of the report it wrote (``report.md``)."""
from __future__ import annotations

import os
import time
from dataclasses import asdict

from . import qualitative, quantitative
from ..files.landmarks import TLMSLandmark
from ..files.output_set import OutputSet
from ..files.model_io import read_model
from ..files.transfer_model_io import read_transfer_model
from ..steps import mapped, run_steps, with_text
from ..worker import cluster
from .report import write_report


def experiment_set(kind, out_dir, options: dict, model, paths: dict | None = None) -> OutputSet:
    """The experiment's output folder as one set (core/files/output_set.py); the quantitative
    experiment's is resumable: its finished targets survive a stop and are reused, and the room
    its files need is checked before it starts."""
    inputs = {k: os.path.abspath(v) for k, v in (paths or {}).items() if v}
    need = quantitative.estimated_bytes(quantitative.QuantitativeSettings(**options)) if kind == "quantitative" else 0
    return OutputSet(out_dir, f"experiment {kind}", options, model=model, inputs=inputs,
                     resumable=kind == "quantitative", need_bytes=need)


def quantitative_steps(model, deluminated, transfer_model, settings, out_dir, scheduler="", paths=None):
    """The quantitative experiment as job steps ``(done, total, text, None)``, one per target;
    returns the report's path. Written as one set into ``out_dir``; finished targets are kept
    (``.<out>.partial``) when it stops and reused by the next run. With ``scheduler`` (a Dask
    scheduler's address) the targets run on that cluster (``paths``: the model files)."""
    t0 = time.perf_counter()
    with experiment_set("quantitative", out_dir, asdict(settings), model, paths) as outputs:
        if scheduler:
            results = yield from _on_cluster(scheduler, paths, settings, outputs.folder)
        else:
            results = yield from with_text(quantitative.run_steps(model, deluminated, transfer_model, settings,
                                                                  outputs.folder), "experiment targets")
        summary = quantitative.summarize(results)
        write_report(quantitative.Setup(model, deluminated, transfer_model, settings), results, summary,
                     asdict(settings), time.perf_counter() - t0, outputs.folder)
        where, _ = outputs.commit()
    return os.path.join(where, "report.md")


def _on_cluster(scheduler, paths, settings, out_dir):
    client = cluster.connect(scheduler=scheduler)
    try:
        def job_step(step):
            done, total, per_worker = step
            workers = f" · per worker {cluster.per_worker_text(per_worker)}" if per_worker else ""
            return done, total, f"experiment targets on {scheduler}{workers} ·", None
        return (yield from mapped(quantitative.run_on_cluster_steps(client, paths, settings, out_dir), job_step))[0]
    finally:
        client.close()


def qualitative_steps(model, deluminated, transfer_model, target, landmarks, out_dir, iterations, seed,
                      report=None):
    """The qualitative experiment (PRT and local fits of one photo) as job steps; ``report``
    (optional) gets every fit step's progress as it happens. Returns the report's path."""
    yield 0, 2, "fitting the photo", None

    def progress(name, step):
        if report is not None:
            report(step.iteration, step.total, f"fitting the photo ({name} model, {step.phase}) ·")
    with experiment_set("qualitative", out_dir, {"iterations": iterations, "seed": seed}, model) as outputs:
        qualitative.run(model, deluminated, transfer_model, target, landmarks, outputs.folder, iterations, seed,
                        progress=progress)
        where, _ = outputs.commit()
    yield 2, 2, "fitting the photo", None
    return os.path.join(where, "report.md")


def _models(args):
    model, delum = read_model(args["model"]), read_model(args["deluminated"])
    tm = read_transfer_model(args["transfer_model"])
    tm.check_model(delum)
    return model, delum, tm


def quantitative_task(args, report):
    """Worker task: ``args`` = {"model", "deluminated", "transfer_model": paths, "settings":
    QuantitativeSettings values, "out": folder}."""
    model, delum, tm = _models(args)
    settings = quantitative.QuantitativeSettings(**args["settings"])
    paths = {k: args[k] for k in ("model", "deluminated", "transfer_model")}
    return run_steps(quantitative_steps(model, delum, tm, settings, args["out"], args.get("scheduler", ""), paths),
                     report)


def qualitative_task(args, report):
    """Worker task: ``args`` = {"model", "deluminated", "transfer_model": paths, "target": (H, W,
    3|4) array, "landmarks": [(name, (x, y), visible)], "out", "iterations", "seed"}."""
    model, delum, tm = _models(args)
    landmarks = [TLMSLandmark(n, tuple(p), bool(v)) for n, p, v in args["landmarks"]]
    return run_steps(qualitative_steps(model, delum, tm, args["target"], landmarks, args["out"], args["iterations"],
                                    args["seed"], report), report)
