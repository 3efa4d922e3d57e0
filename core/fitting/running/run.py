"""Running a fit: the one loop over the fit engine (:func:`core.fitting.pipeline.fitter.fit_steps`),
for every way in and for one photo or several.

:class:`FitRun` steps the engine for a problem (:mod:`core.fitting.problem.photos`: a
:class:`~core.fitting.problem.setup.FitSetup`, or several of one person), keeps the last step,
the trace rows (``trace.csv``; with a ground truth, the tutorial's errors every 100 image
iterations), the wall times, and can be asked to stop — the best state so far is kept. The CLI
(Ctrl-C: :func:`stop_on_interrupt`), the Fit operator and the worker (through
:func:`.progress.fit_progress`, which steps :meth:`FitRun.steps`) and both experiments use it;
:meth:`FitRun.write` writes the fit's files (:mod:`.outputs`); :func:`run_fit` is the plain loop.
"""
from __future__ import annotations

import contextlib
import math
import signal
import time

from ...steps import drive, mapped, until_stopped
from ..pipeline.fitter import fit_steps
from ..problem.metrics import ground_truth_errors
from ..problem.photos import problem_of
from .outputs import trace_row, write_fit_outputs, write_photos_outputs, write_uncertainty_outputs

TRUTH_EVERY = 100         # image iterations between the ground-truth error rows of the trace


class FitRun:
    """One run of the fit of ``setup`` (a FitSetup, several of one person, or a problem).
    ``trace``: keep the trace rows; ``truth``: ground-truth render parameters (of the whole
    photo; one photo only) whose errors the trace records."""

    def __init__(self, setup, trace: bool = False, truth=None):
        self.problem = problem_of(setup)
        self.setup, self.trace = self.problem.setups[0], trace
        if truth is not None and len(self.problem) > 1:
            raise ValueError("a ground truth is for the fit of one photo")
        self.truth_photo = truth
        self.truth = self.setup.to_fitting_image(truth) if truth is not None else None
        self.rows, self.last, self.result = [], None, None
        self.stopped = False
        self._stop = False
        self.started = self.image_chain_started = None
        self.ended = None
        self.phase_seconds, self._stamp = {}, None

    def stop(self):
        """Ask the run to end before its next step (safe from a signal handler)."""
        self._stop = True

    def steps(self):
        """The engine's FitSteps, recorded; returns the FitResult, or None when stopped."""
        self.started = self.image_chain_started = self._stamp = time.perf_counter()
        try:
            self.stopped, self.result = yield from until_stopped(mapped(self._engine(), self._record),
                                                                 lambda: self._stop)
            return self.result
        finally:
            self.ended = time.perf_counter()

    def _engine(self):
        """The generator of steps this run drives (the fit engine)."""
        return fit_steps(self.problem)

    def run(self, on_step=None):
        """Run to the end, or until :meth:`stop` (``on_step(step)`` on every step); the
        FitResult, or None when stopped."""
        return drive(self.steps(), on_step)

    def _record(self, step):
        """Keep ``step`` (the last, the trace row); returns it."""
        self.last = step
        now = time.perf_counter()
        if self._stamp is not None:       # the wall time up to a step is its phase's
            self.phase_seconds[step.phase] = self.phase_seconds.get(step.phase, 0.0) + now - self._stamp
        self._stamp = now
        if step.phase == "init":
            self.image_chain_started = time.perf_counter()
        if self.trace and step.phase != "pose":           # a pose step is not an MH step: no trace row
            row = trace_row(step)
            if self.truth is not None and step.phase == "image" and (step.iteration % TRUTH_EVERY == 0
                                                                       or step.iteration == step.total):
                row.update(ground_truth_errors(self.setup.view_renderer, step.current, self.truth, self.setup.target))
            self.rows.append(row)
        return step

    @property
    def best(self):
        """The best parameters: the result's, or the last step's when stopped (None before any step)."""
        if self.result is not None:
            return self.result.best
        return self.last.best if self.last is not None else None

    @property
    def image_iterations_done(self) -> int:
        """Image-chain iterations done (over all photos)."""
        o, last = self.problem.options, self.last
        if last is None:
            return 0
        if last.phase == "image":
            return last.iteration
        return o.chain_iterations * len(self.problem) if last.phase in ("polish", "sample") else 0

    def write(self, out_dir, write_png, *, model_uri="", images=(), extra=None, other_chains=(), seeds=()):
        """The fit's files in ``out_dir`` (:mod:`.outputs`): with posterior samples (and the run not
        stopped) the uncertainty files of this chain and ``other_chains`` (lists of samples, seeds
        ``seeds``); then fit.rps, the images, the trace (if kept) and summary.json with what
        :meth:`summary` records — several photos: each photo's files in ``photo_NN/`` and the
        joint ones (:func:`.outputs.write_photos_outputs`; ``images``: the photos' paths).
        Returns (the summary, the uncertainty summary or None)."""
        if len(self.problem) > 1:
            return write_photos_outputs(out_dir, self.problem, self.best, write_png, model_uri=model_uri,
                                        images=images, trace=self.rows if self.trace else None,
                                        samples=self.result.samples if self.result is not None else (),
                                        inconsistent=self.result.inconsistent if self.result is not None else None,
                                        extra={**self.summary(), **(extra or {})},
                                        segmentations=self.segmentations())
        uncertainty = None
        if self.setup.options.samples and self.result is not None:
            uncertainty = write_uncertainty_outputs(out_dir, self.setup, self.best,
                                                    [self.result.samples, *other_chains], write_png, seeds,
                                                    self.truth_photo)
        segmentation = (self.segmentations() or [None])[0]
        summary = write_fit_outputs(out_dir, self.setup, self.best, write_png, model_uri=model_uri,
                                    options=self.problem.options, segmentation=segmentation,
                                    trace=self.rows if self.trace else None, truth=self.truth_photo,
                                    extra={**self.summary(), "samples": uncertainty["samples"] if uncertainty else 0,
                                           **(extra or {})})
        return summary, uncertainty

    def segmentations(self) -> list:
        """Per photo, the segmentation at the best (with ``options.segmentation``; a stopped fit's
        made at its best now), else []."""
        if not self.problem.options.segmentation or self.best is None:
            return []
        if self.result is not None and self.result.segmentations:
            return self.result.segmentations
        return self.problem.segmented(self.best).segmentations

    def summary(self) -> dict:
        """What summary.json records of the run itself: iterations, stop, wall times (s), the best's
        image log-likelihood, the image term's temperature for the geometry and the acceptance counts;
        ``phase_seconds``: the wall time of each stage (pose, landmarks, mode, sharpen, image,
        polish, sample: the time up to each of its steps, so the first stage's includes what the
        engine does before its first step)."""
        end = self.ended if self.ended is not None else time.perf_counter()
        last = self.last
        return {"iterations_done": self.image_iterations_done, "interrupted": self.stopped,
                "seconds": round(end - self.started, 2),
                "image_chain_seconds": round(end - self.image_chain_started, 3),
                "phase_seconds": {k: round(v, 2) for k, v in self.phase_seconds.items()},
                # none before the image chain (the landmark stage's best has no image likelihood)
                "best_log_image": last.best_log_image if math.isfinite(last.best_log_image) else None,
                # the image term's temperature for the geometry at the chain's end (options.image_evidence)
                "image_temperature": round(self.result.image_temperature, 1) if self.result is not None else None,
                "acceptance": {k: {"accepted": a, "proposed": n} for k, (a, n) in sorted(last.acceptance.items())}}


@contextlib.contextmanager
def stop_on_interrupt(run: FitRun):
    """While inside, Ctrl-C (SIGINT) asks ``run`` to stop — it ends after the current step and
    keeps its best — instead of raising KeyboardInterrupt. Main thread only. An ignored SIGINT (a
    job a shell started in the background) stays ignored, as in every command."""
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        yield run
        return
    old = signal.signal(signal.SIGINT, lambda signum, frame: run.stop())
    try:
        yield run
    finally:
        # Inside `blender -b` the old handler is Blender's C handler, which Python sees as None
        # and cannot put back: hand Ctrl-C to Python's default then.
        signal.signal(signal.SIGINT, old if old is not None else signal.default_int_handler)


def run_fit(setup, on_step=None):
    """The fit of ``setup`` (one or several) run to the end (``on_step(step)`` on every step);
    the FitResult."""
    return FitRun(setup).run(on_step)
