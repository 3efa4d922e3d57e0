"""Running a joint fit (:mod:`.joint`) and writing its folder — :class:`.run.FitRun`'s part for
several photos.

The folder: ``photo_01/ … photo_NN/`` — each photo's files as a single fit writes them
(:func:`.outputs.write_fit_outputs`: ``fit.rps`` for that photo, a valid scalismo-faces file
for its image, ``fit.png``, ``albedo.png``, ``compare.png``, ``summary.json``) — and
``identity.json`` (the shared shape and colour coefficients and the model), ``compare.png``
(one row per photo: target | fit | 4 × difference), ``trace.csv`` (the joint chain's steps) and
``summary.json`` (per photo and in total: landmark and image errors; the photos whose
landmarks the shared identity cannot explain; iterations, times, acceptance); with samples of
the joint posterior also ``samples.h5``, ``uncertainty.png``, ``uncertainty.json``,
``posterior_mean.rps`` and ``posterior_mean.png`` of the identity in photo 1's frame.
"""
from __future__ import annotations

import csv
import json
import os
import time

import numpy as np

from ...files.atomic import atomic_path, atomic_write_text
from ..pipeline.joint import joint_fit_steps
from .outputs import TRACE_COLUMNS, compare_image, trace_row, write_fit_outputs
from .run import FitRun


class JointRun(FitRun):
    """One run of a joint fit: :class:`.run.FitRun`'s loop (steps, run, stop keeping the best) over
    :func:`.joint.joint_fit_steps`."""

    def __init__(self, joint, trace: bool = False):
        self.joint, self.trace = joint, trace
        self.rows, self.last, self.result = [], None, None
        self.stopped = self._stop = False
        self.started = self.image_chain_started = self.ended = None

    def _engine(self):
        return joint_fit_steps(self.joint)

    def _record(self, step):
        self.last = step
        if self.trace and step.phase != "pose":
            self.rows.append(trace_row(step))

    def write(self, out_dir, write_png, *, model_uri="", images=()) -> dict:
        """The joint fit's folder (module docstring); returns the summary written."""
        from ..pipeline.joint import inconsistent_photos
        best = self.best
        photos = []
        rows = []
        for k, (setup, q) in enumerate(zip(self.joint.setups, best)):
            folder = f"photo_{k + 1:02d}"
            s = write_fit_outputs(os.path.join(out_dir, folder), setup, q, write_png, model_uri=model_uri,
                                  extra={"image": images[k] if k < len(images) else None, "photo": k + 1,
                                         "joint": True})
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
        atomic_write_text(os.path.join(out_dir, "identity.json"), json.dumps(identity, indent=1) + "\n")
        if self.trace:
            with atomic_path(os.path.join(out_dir, "trace.csv")) as tmp:
                with open(tmp, "w", newline="") as f:
                    w = csv.DictWriter(f, fieldnames=TRACE_COLUMNS, extrasaction="ignore")
                    w.writeheader()
                    w.writerows(self.rows)
        uncertainty = None
        if self.joint.options.samples and self.result is not None and self.result.samples:
            from ..pipeline.fitter import Sample
            from .outputs import write_uncertainty_outputs
            first = [Sample(s.params[0], s.log_image, s.log_landmarks, s.log_prior, s.iteration)
                     for s in self.result.samples]          # the identity, in photo 1's frame
            uncertainty = write_uncertainty_outputs(out_dir, self.joint.setups[0], best[0], [first], write_png,
                                                    (self.joint.options.seed,))
        inconsistent = (self.result.inconsistent if self.result is not None
                        else inconsistent_photos(self.joint, best))
        errors = [p["landmark_error_px"] for p in photos if p["landmark_error_px"] is not None]
        last = self.last
        summary = {"model": model_uri or None, "photos": photos,
                   "landmark_error_px": float(np.mean(errors)) if errors else None,
                   "avgImageError": float(np.mean([p["avgImageError"] for p in photos])),
                   "inconsistent_photos": [k + 1 for k in inconsistent],
                   "samples": uncertainty["samples"] if uncertainty else 0,
                   "iterations_done": (last.iteration if last is not None and last.phase == "image" else
                                       self.joint.options.chain_iterations * len(self.joint)
                                       if last is not None and last.phase in ("sample", "polish") else 0),
                   "interrupted": self.stopped,
                   "seconds": round((self.ended or time.perf_counter()) - self.started, 2),
                   "best_log_image": last.best_log_image if last is not None else None,
                   "acceptance": {k: {"accepted": a, "proposed": n}
                                  for k, (a, n) in sorted((last.acceptance if last is not None else {}).items())}}
        atomic_write_text(os.path.join(out_dir, "summary.json"), json.dumps(summary, indent=2) + "\n")
        return summary


def run_joint_fit(joint, on_step=None):
    """The joint fit run to the end (``on_step(step)`` on every step); its JointResult."""
    return JointRun(joint).run(on_step)


def estimated_bytes(joint) -> int:
    """A generous bound on the folder's bytes: each photo's single-fit files, its compare row again
    and the joint trace."""
    from .outputs import estimated_bytes as single
    return int(sum(single(s) + 4 * 3 * s.size[0] * s.size[1] for s in joint.setups)
               + 400 * joint.options.chain_iterations * len(joint))


__all__ = ["JointRun", "estimated_bytes", "run_joint_fit"]
