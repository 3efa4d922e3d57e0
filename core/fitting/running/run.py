"""Running a fit: the one loop over the fit engine (:func:`.fitter.fit_steps`), for every way in.

:class:`FitRun` steps the engine for a :class:`~.setup.FitSetup`, keeps the last step, the
trace rows (``trace.csv``; with a ground truth, the tutorial's errors every 100 image
iterations), the wall times, and can be asked to stop — the best state so far is kept. The CLI
(Ctrl-C: :func:`stop_on_interrupt`), the Fit operator and the worker (through
:func:`.progress.fit_progress`, which steps :meth:`FitRun.steps`) and both experiments use it;
:meth:`FitRun.write` writes the fit's files; :func:`run_fit` is the plain loop.
"""
from __future__ import annotations

import contextlib
import signal
import time

from ..problem.metrics import ground_truth_errors
from ..pipeline.fitter import fit_steps
from .outputs import trace_row, write_fit_outputs, write_uncertainty_outputs

TRUTH_EVERY = 100         # image iterations between the ground-truth error rows of the trace


class FitRun:
    """One run of the fit of ``setup``. ``trace``: keep the trace rows; ``truth``: ground-truth
    render parameters (of the whole photo) whose errors the trace records."""

    def __init__(self, setup, trace: bool = False, truth=None):
        self.setup, self.trace = setup, trace
        self.truth_photo = truth
        self.truth = setup.to_fitting_image(truth) if truth is not None else None
        self.rows, self.last, self.result = [], None, None
        self.stopped = False
        self._stop = False
        self.started = self.image_chain_started = None
        self.ended = None

    def stop(self):
        """Ask the run to end before its next step (safe from a signal handler)."""
        self._stop = True

    def steps(self):
        """The engine's FitSteps, recorded; returns the FitResult, or None when stopped."""
        self.started = self.image_chain_started = time.perf_counter()
        gen = self._engine()
        try:
            while True:
                if self._stop:
                    gen.close()
                    self.stopped = True
                    return None
                try:
                    step = next(gen)
                except StopIteration as stop:
                    self.result = stop.value
                    return self.result
                self._record(step)
                yield step
        finally:
            self.ended = time.perf_counter()

    def _engine(self):
        """The generator of steps this run drives (the fit engine)."""
        return fit_steps(self.setup)

    def run(self, on_step=None):
        """Run to the end, or until :meth:`stop` (``on_step(step)`` on every step); the
        FitResult, or None when stopped."""
        gen = self.steps()
        while True:
            try:
                step = next(gen)
            except StopIteration as stop:
                return stop.value
            if on_step is not None:
                on_step(step)

    def _record(self, step):
        self.last = step
        if step.phase == "init":
            self.image_chain_started = time.perf_counter()
        if not self.trace or step.phase == "pose":           # not an MH step: no trace row
            return
        row = trace_row(step)
        if self.truth is not None and step.phase == "image" and (step.iteration % TRUTH_EVERY == 0
                                                                   or step.iteration == step.total):
            row.update(ground_truth_errors(self.setup.view_renderer, step.current, self.truth, self.setup.target))
        self.rows.append(row)

    @property
    def best(self):
        """The best parameters: the result's, or the last step's when stopped (None before any step)."""
        if self.result is not None:
            return self.result.best
        return self.last.best if self.last is not None else None

    @property
    def image_iterations_done(self) -> int:
        o, last = self.setup.options, self.last
        if last is None:
            return 0
        if last.phase == "image":
            return last.iteration
        return o.chain_iterations if last.phase in ("polish", "sample") else 0

    def write(self, out_dir, write_png, *, model_uri="", extra=None, other_chains=(), seeds=()):
        """The fit's files in ``out_dir`` (:mod:`.outputs`): with posterior samples (and the run not
        stopped) the uncertainty files of this chain and ``other_chains`` (lists of samples, seeds
        ``seeds``); then fit.rps, the images, the trace (if kept) and summary.json with what
        :meth:`summary` records. Returns (the summary, the uncertainty summary or None)."""
        uncertainty = None
        if self.setup.options.samples and self.result is not None:
            uncertainty = write_uncertainty_outputs(out_dir, self.setup, self.best,
                                                    [self.result.samples, *other_chains], write_png, seeds,
                                                    self.truth_photo)
        summary = write_fit_outputs(out_dir, self.setup, self.best, write_png, model_uri=model_uri,
                                    trace=self.rows if self.trace else None, truth=self.truth_photo,
                                    extra={**self.summary(), "samples": uncertainty["samples"] if uncertainty else 0,
                                           **(extra or {})})
        return summary, uncertainty

    def summary(self) -> dict:
        """What summary.json records of the run itself: iterations, stop, wall times (s), the best's
        image log-likelihood and the acceptance counts."""
        end = self.ended if self.ended is not None else time.perf_counter()
        last = self.last
        return {"iterations_done": self.image_iterations_done, "interrupted": self.stopped,
                "seconds": round(end - self.started, 2),
                "image_chain_seconds": round(end - self.image_chain_started, 3),
                "best_log_image": last.best_log_image,
                "acceptance": {k: {"accepted": a, "proposed": n} for k, (a, n) in sorted(last.acceptance.items())}}


@contextlib.contextmanager
def stop_on_interrupt(run: FitRun):
    """While inside, Ctrl-C (SIGINT) asks ``run`` to stop — it ends after the current step and
    keeps its best — instead of raising KeyboardInterrupt. Main thread only."""
    old = signal.signal(signal.SIGINT, lambda signum, frame: run.stop())
    try:
        yield run
    finally:
        # Inside `blender -b` the old handler is Blender's C handler, which Python sees as None
        # and cannot put back: hand Ctrl-C to Python's default then.
        signal.signal(signal.SIGINT, old if old is not None else signal.default_int_handler)


def run_fit(setup, on_step=None):
    """The fit of ``setup`` run to the end (``on_step(step)`` on every step); the FitResult."""
    return FitRun(setup).run(on_step)
