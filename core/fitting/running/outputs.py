"""The files a fit leaves behind, written by one function for the CLI, the experiments and the
"Export Fit Results" operator (several photos: :func:`write_photos_outputs`).

In ``out_dir``: ``fit.rps`` (the best parameters, scalismo-faces V4 JSON, ``modelURI`` = the
model file; for the whole photo, also when a large photo was fitted on a crop — then
``fit_crop.rps`` holds the fitting image's parameters and summary.json's ``crop`` the map),
``fit.png`` (the fit rendered, at the fitting image's size), ``albedo.png`` (the albedo view: ambient white
light, neutral colour transform, local renderer — no shading, no self-shadowing),
``compare.png`` (target | fit over a dimmed target | 4 × |fit − target|), with the occlusion
segmentation ``segmentation.png`` (P(face) as grey at the fitting image's size: white face, black
what no model explains), ``trace.csv`` (when
trace rows are given) and ``summary.json``. Every file is written atomically; images go
through the caller's PNG writer (Blender's image API, or Pillow in the experiments).
"""
from __future__ import annotations

import csv
import os

import numpy as np

from ...files import strict_json
from ...files.atomic import atomic_path
from ...files.params_io import write_rps
from ...uncertainty import posterior
from ..pipeline.results import Sample
from ..problem.metrics import avg_image_error, ground_truth_errors, landmark_error
from ..problem.options import as_dict
from ..problem.sampling import sample_temperature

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


def write_fit_outputs(out_dir, setup, best, write_png, *, model_uri="", trace=None, truth=None, extra=None,
                      options=None, segmentation=None) -> dict:
    """Write the fit's files (see the module docstring); returns the summary written. ``options``:
    the options the fit ran with (default the setup's, resolved for one photo); ``segmentation``
    (:class:`core.fitting.problem.segmentation.Segmentation`, or None): written as
    ``segmentation.png``, its occluded share in the summary."""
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
    if segmentation is not None:
        write_png(os.path.join(out_dir, "segmentation.png"), segmentation.image())
    if trace is not None:
        write_trace(os.path.join(out_dir, "trace.csv"), trace,
                    TRACE_COLUMNS + (TRUTH_COLUMNS if truth is not None else []))
    summary = {"model": model_uri or None, "prt": setup.uses_prt,
               "transfer_model": getattr(setup.transfer_model, "source", None) or None,
               "options": as_dict(options or setup.options.resolved(1)),
               "landmark_error_px": landmark_error(setup.renderer, best, setup.landmarks),
               "avgImageError": avg_image_error(fit_img, target)}
    if segmentation is not None:
        summary["occluded_fraction"] = segmentation.occluded_fraction
    if setup.crop is not None:
        summary["crop"] = setup.crop.as_dict()
        err = summary["landmark_error_px"]
        summary["landmark_error_photo_px"] = None if err is None else err / setup.crop.scale
    summary.update(extra or {})
    if truth is not None:
        summary["ground_truth_errors"] = ground_truth_errors(setup.renderer, best, setup.to_fitting_image(truth),
                                                             target)
    strict_json.write(os.path.join(out_dir, "summary.json"), summary, indent=2)
    return summary


def write_trace(path, rows, columns):
    """trace.csv: one row per step (:func:`trace_row`), the ``columns`` given."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)


def estimated_bytes(problem, chains: int = 1) -> int:
    """A generous bound on what the fit of ``problem`` (a setup, or a problem of several photos)
    writes (bytes): :func:`estimated_setup_bytes` per photo, and for several photos each photo's
    compare row again and the joint trace."""
    setups = problem.setups if hasattr(problem, "setups") else (problem,)
    if len(setups) == 1:
        return estimated_setup_bytes(setups[0], chains)
    return int(sum(estimated_setup_bytes(s) + 4 * 3 * s.size[0] * s.size[1] for s in setups)
               + 400 * setups[0].options.resolved(len(setups)).chain_iterations * len(setups))


def estimated_setup_bytes(setup, chains: int = 1) -> int:
    """A generous bound on what :func:`write_fit_outputs` and, with samples,
    :func:`write_uncertainty_outputs` write for ``setup`` (bytes): every image as uncompressed
    RGBA at the fitting size, 400 bytes of trace per iteration, 8 bytes per sampled value."""
    W, H = setup.size
    o = setup.options
    image = 4 * W * H
    total = image * (6 if o.segmentation else 5) + 400 * (o.chain_iterations + o.landmark_iterations + 1000) + (1 << 20)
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
    strict_json.write(os.path.join(out_dir, "uncertainty.json"), out, indent=2)
    return out


def write_photos_outputs(out_dir, problem, best, write_png, *, model_uri="", images=(), trace=None, samples=(),
                         inconsistent=None, extra=None, segmentations=()):
    """The folder of a fit of several photos (``best``: one state per photo): ``photo_01/ …
    photo_NN/`` — each photo's files as :func:`write_fit_outputs` writes them (``fit.rps`` for that
    photo, a valid scalismo-faces file for its image) — and ``identity.json`` (the shared shape and
    colour coefficients and the model), ``compare.png`` (one row per photo: target | fit | 4 ×
    difference), ``trace.csv`` (given ``trace``) and ``summary.json`` (per photo and in total:
    landmark and image errors; the photos whose landmarks the shared identity cannot explain;
    ``extra``: what the run records — iterations, times, acceptance); with ``samples`` of the joint
    posterior also the uncertainty files (:func:`write_uncertainty_outputs`) of the identity in
    photo 1's frame. Returns (the summary, the uncertainty summary or None)."""
    photos, rows = [], []
    for k, (setup, q) in enumerate(zip(problem.setups, best)):
        folder = f"photo_{k + 1:02d}"
        s = write_fit_outputs(os.path.join(out_dir, folder), setup, q, write_png, model_uri=model_uri,
                              extra={"image": images[k] if k < len(images) else None, "photo": k + 1, "joint": True},
                              options=problem.options,
                              segmentation=segmentations[k] if k < len(segmentations) else None)
        photos.append({"photo": k + 1, "folder": folder, "image": s.get("image"),
                       "landmark_error_px": s["landmark_error_px"], "avgImageError": s["avgImageError"],
                       **({"landmark_error_photo_px": s["landmark_error_photo_px"]}
                          if "landmark_error_photo_px" in s else {})})
        rows.append(compare_image(setup.target, setup.renderer.render(q)))
    width = max(r.shape[1] for r in rows)
    padded = [np.concatenate([r, np.zeros((r.shape[0], width - r.shape[1], 4))], axis=1) for r in rows]
    write_png(os.path.join(out_dir, "compare.png"), np.concatenate(padded, axis=0))
    identity = {"modelURI": model_uri, "shape": list(best[0].momo.shape), "color": list(best[0].momo.color),
                "photos": len(best)}
    strict_json.write(os.path.join(out_dir, "identity.json"), identity, indent=1)
    if trace is not None:
        write_trace(os.path.join(out_dir, "trace.csv"), trace, TRACE_COLUMNS)
    uncertainty = None
    if problem.options.samples and samples:
        first = [Sample(s.params[0], s.log_image, s.log_landmarks, s.log_prior, s.iteration) for s in samples]
        uncertainty = write_uncertainty_outputs(out_dir, problem.setups[0], best[0], [first], write_png,
                                                (problem.options.seed,))
    inconsistent = problem.inconsistent(best) if inconsistent is None else inconsistent
    errors = [p["landmark_error_px"] for p in photos if p["landmark_error_px"] is not None]
    summary = {"model": model_uri or None, "photos": photos,
               "landmark_error_px": float(np.mean(errors)) if errors else None,
               "avgImageError": float(np.mean([p["avgImageError"] for p in photos])),
               "inconsistent_photos": [k + 1 for k in inconsistent],
               "samples": uncertainty["samples"] if uncertainty else 0, **(extra or {})}
    strict_json.write(os.path.join(out_dir, "summary.json"), summary, indent=2)
    return summary, uncertainty
