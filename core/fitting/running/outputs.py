"""The files a fit leaves behind, written by one function for the CLI, the experiments and the
"Export Fit Results" operator.

In ``out_dir``: ``fit.rps`` (the best parameters, scalismo-faces V4 JSON, ``modelURI`` = the
model file; for the whole photo, also when a large photo was fitted on a crop — then
``fit_crop.rps`` holds the fitting image's parameters and summary.json's ``crop`` the map),
``fit.png`` (the fit rendered, at the fitting image's size), ``albedo.png`` (the albedo view: ambient white
light, neutral colour transform, local renderer — no shading, no self-shadowing),
``compare.png`` (target | fit over a dimmed target | 4 × |fit − target|), ``trace.csv`` (when
trace rows are given) and ``summary.json``. Every file is written atomically; images go
through the caller's PNG writer (Blender's image API, or Pillow in the experiments).
"""
from __future__ import annotations

import csv
import json
import os

import numpy as np

from ..problem.metrics import avg_image_error, ground_truth_errors, landmark_error
from ...files.atomic import atomic_path, atomic_write_text
from ...files.params_io import write_rps
from ...uncertainty import posterior
from ..pipeline.fitter import sample_temperature
from ..problem.options import as_dict

TRACE_COLUMNS = ["phase", "iteration", "proposal", "accepted", "log_image", "log_landmarks", "log_prior",
                 "best_log_image"]
TRUTH_COLUMNS = ["avgImageError", "avgShapeError", "avgTextureError", "IlluminationError", "PositionError"]


def trace_row(step) -> dict:
    """One trace.csv row of a FitStep."""
    return {"phase": step.phase, "iteration": step.iteration, "proposal": step.proposal,
            "accepted": int(step.accepted), "log_image": step.log_image, "log_landmarks": step.log_landmarks,
            "log_prior": step.log_prior, "best_log_image": step.best_log_image}


def compare_image(target, fit_img):
    """target | fit over a dimmed target | 4 × |fit − target| on the face, side by side."""
    diff = np.zeros_like(target)
    m = fit_img[..., 3] == 1
    diff[m, :3] = np.abs(fit_img[m, :3] - target[m, :3]) * 4
    diff[..., 3] = 1
    return np.concatenate([target, np.where(m[..., None], fit_img, target * [0.3, 0.3, 0.3, 1]), diff], axis=1)


def write_fit_outputs(out_dir, setup, best, write_png, *, model_uri="", trace=None, truth=None, extra=None) -> dict:
    """Write the fit's files (see the module docstring); returns the summary written."""
    os.makedirs(out_dir, exist_ok=True)
    best = best.with_momo(best.momo.copy_with(model_uri=model_uri or best.momo.model_uri))
    target = setup.target
    write_rps(os.path.join(out_dir, "fit.rps"), setup.to_photo(best))
    if setup.crop is not None:
        write_rps(os.path.join(out_dir, "fit_crop.rps"), best)
    fit_img = setup.renderer.render(best)
    write_png(os.path.join(out_dir, "fit.png"), fit_img)
    write_png(os.path.join(out_dir, "albedo.png"), setup.local_renderer.render(best.albedo_view()))
    write_png(os.path.join(out_dir, "compare.png"), compare_image(target, fit_img))
    if trace is not None:
        with atomic_path(os.path.join(out_dir, "trace.csv")) as tmp:
            with open(tmp, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=TRACE_COLUMNS + (TRUTH_COLUMNS if truth is not None else []),
                                   extrasaction="ignore")
                w.writeheader()
                w.writerows(trace)
    summary = {"model": model_uri or None, "prt": setup.uses_prt,
               "transfer_model": getattr(setup.transfer_model, "source", None) or None,
               "options": as_dict(setup.options),
               "landmark_error_px": landmark_error(setup.renderer, best, setup.landmarks),
               "avgImageError": avg_image_error(fit_img, target)}
    if setup.crop is not None:
        summary["crop"] = setup.crop.as_dict()
        err = summary["landmark_error_px"]
        summary["landmark_error_photo_px"] = None if err is None else err / setup.crop.scale
    summary.update(extra or {})
    if truth is not None:
        summary["ground_truth_errors"] = ground_truth_errors(setup.renderer, best, setup.to_fitting_image(truth),
                                                             target)
    atomic_write_text(os.path.join(out_dir, "summary.json"), json.dumps(summary, indent=2) + "\n")
    return summary


def estimated_bytes(setup, chains: int = 1) -> int:
    """A generous bound on what :func:`write_fit_outputs` and, with samples,
    :func:`write_uncertainty_outputs` write for ``setup`` (bytes): every image as uncompressed
    RGBA at the fitting size, 400 bytes of trace per iteration, 8 bytes per sampled value."""
    W, H = setup.size
    o = setup.options
    image = 4 * W * H
    total = image * 5 + 400 * (o.chain_iterations + o.landmark_iterations + 1000) + (1 << 20)
    if o.samples:
        values = setup.work.shape.rank + setup.work.color.rank + setup.n_expression + 64
        total += image * 8 + chains * o.samples * values * 8
    return int(total)


def write_uncertainty_outputs(out_dir, setup, best, chains, write_png, seeds=(), truth=None) -> dict:
    """The posterior samples' files (``chains``: one list of fitter Samples per chain):
    ``samples.h5`` (schema: core/uncertainty/posterior.py, README), ``uncertainty.png`` (position std,
    depth std in model units — placed frame, core/uncertainty/posterior.py — and albedo std; a row at the
    fit's pose and one turned to the side it saw least, ``uncertainty.other_side``),
    ``posterior_mean.png`` (the posterior mean face rendered like ``fit.png``, to set beside it),
    ``posterior_mean.rps`` (the mean coefficients with the best's pose, camera and light, for the
    whole photo) and
    ``uncertainty.json``; returns the JSON's content."""
    o = setup.options
    T = sample_temperature(o, setup.target)
    summary = posterior.summarise(setup.model, best, chains)
    posterior.write_samples(os.path.join(out_dir, "samples.h5"), chains,
                            {"temperature": T, "effectivePixels": o.sample_effective_pixels or 0.0, "every": o.sample_every,
                             "burnIn": o.sample_burn_in, "seeds": np.asarray(list(seeds) or [o.seed], np.int64),
                             "chains": len(chains)}, to_photo=setup.to_photo)
    maps = [("mm", summary.position_std), ("mm", summary.depth_std), ("", summary.albedo_std)]
    rows = [posterior.heat_maps(setup.local_renderer, p, maps) for p in (best, posterior.other_side(best))]
    write_png(os.path.join(out_dir, "uncertainty.png"),
              np.concatenate([rows[0], np.ones((6,) + rows[0].shape[1:]), rows[1]], axis=0))
    write_rps(os.path.join(out_dir, "posterior_mean.rps"), setup.to_photo(summary.mean_params))
    write_png(os.path.join(out_dir, "posterior_mean.png"), setup.renderer.render(summary.mean_params))
    out = {"temperature": T, "effective_pixels": o.sample_effective_pixels, "every": o.sample_every,
           "burn_in": o.sample_burn_in, "chains": len(chains), "seeds": list(seeds) or [o.seed],
           "panels": ["position std (mm)", "depth std (mm)", "albedo std"],
           "rows": ["at the fitted pose", f"turned to yaw {posterior.other_side(best).pose.yaw:.2f} rad"],
           "frame": "placed",
           **summary.as_dict()}
    if truth is not None:
        out["calibration"] = posterior.calibration(setup.model, summary, setup.to_fitting_image(truth))
    atomic_write_text(os.path.join(out_dir, "uncertainty.json"), json.dumps(out, indent=2) + "\n")
    return out
