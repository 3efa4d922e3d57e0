"""The fit as a long job: progress lines and small state snapshots, the same in Blender's
process and in a worker process (:mod:`core.worker`), for one photo or several.

:func:`fit_progress` turns the fit engine's :class:`~core.fitting.pipeline.results.FitStep`
stream into job steps ``(done, total, text, state)``: ``done``/``total`` count within the phase
(pose-initialisation starts, the landmark chain, the image chain) and ``state`` is a
zero-argument function that builds the plain-data snapshot of :func:`step_state` only when
someone looks. The worker task :func:`fit_task` runs it from plain arguments.
"""
from __future__ import annotations

import math
import time

from ...files.params_io import to_json
from ...steps import mapped, run_steps
from ..problem.inputs import FitInputs
from ..problem.metrics import avg_image_error
from ..problem.photos import problem_of
from ..problem.setup import FitSetup
from .run import FitRun

PHASE_LABELS = {"pose": "pose initialisation", "landmarks": "landmark chain", "mode": "mode finder",
                "sharpen": "mode finder (sharpened)", "polish": "mode finder (polish)", "init": "fitting", "image": "fitting",
                "sample": "sampling"}


def _acceptance_percent(acceptance, landmark_chain: bool):
    acc = tot = 0
    for name, (a, n) in acceptance.items():
        if name.startswith("lm:") == landmark_chain and not name.startswith("mode:"):
            acc, tot = acc + a, tot + n
    return 100.0 * acc / tot if tot else 0.0


def step_text(step, image_error=None) -> str:
    """The progress line of a FitStep (without the count)."""
    label = PHASE_LABELS.get(step.phase, step.phase)
    if step.phase == "pose":
        return f"{label} · start"
    if step.phase == "landmarks":
        return f"{label} · accepted {_acceptance_percent(step.acceptance, True):.0f} % ·"
    if step.phase in ("mode", "sharpen", "polish"):
        return (f"{label} · log posterior {step.log_image + step.log_landmarks + step.log_prior:.0f} · "
                f"log-likelihood {step.log_image:.0f} ·")
    return (f"{label} · accepted {_acceptance_percent(step.acceptance, False):.0f} % · log-likelihood "
            f"{step.log_image:.0f}" + (f" · image error {image_error:.3f}" if image_error is not None else "") + " ·")


def step_state(step, best, image_error=None) -> dict:
    """Plain data of a FitStep: phase, counts, log values (natural logs, NaN where not
    defined), acceptance (name → [accepted, proposed]), ``best``: the best state as a list of V4
    RPS documents, one per photo (of its fitting image; ``core.files.params_io.from_json`` reads
    each), and the best's image error (the photos' mean) if known."""
    return {"phase": step.phase, "iteration": step.iteration, "total": step.total,
            "log_image": float(step.log_image), "log_landmarks": float(step.log_landmarks),
            "log_prior": float(step.log_prior), "best_log_image": float(step.best_log_image),
            "acceptance": {k: [int(a), int(n)] for k, (a, n) in step.acceptance.items()},
            "best": [to_json(q) for q in best], "image_error": image_error}


class _ImageError:
    """The best's average image error, recomputed at most every ``seconds`` (a render with
    the setup's view renderer, never the fit's own: see ``FitSetup.view_renderer``)."""

    def __init__(self, setup, seconds):
        self.setup, self.seconds = setup, seconds
        self.best, self.value, self.at = None, None, -math.inf

    def __call__(self, best, force=False):
        now = time.monotonic()
        if best is not self.best and (force or now - self.at >= self.seconds):
            self.best, self.at = best, now
            self.value = float(avg_image_error(self.setup.view_renderer.render(best), self.setup.target))
        return self.value


def fit_progress(setup, error_seconds: float = 0.5):
    """The fit of ``setup`` (a FitSetup, several, or a problem) as job steps (see the module);
    returns the final state, whose ``best`` is the fit's result (best by image likelihood) with
    its image error and ``image_temperature`` (:mod:`core.fitting.problem.image_evidence`); with samples ``samples`` (per sample a list of V4 RPS documents, one per
    photo); for several photos ``inconsistent`` (photos, from 0, the identity cannot explain)."""
    problem = problem_of(setup)
    errors = [_ImageError(s, error_seconds) for s in problem.setups]
    several = f" {len(problem)} photos ·" if len(problem) > 1 else ""

    def state(step, best, force=False):
        photos = problem.photo_states(best)
        values = [e(q, force) for e, q in zip(errors, photos)]
        return step_state(step, photos, float(sum(values) / len(values)) if None not in values else None)
    last = []

    def job_step(step):
        last[:] = [step]
        return (step.iteration, max(step.total, 1), step_text(step, errors[0].value) + several,
                lambda: state(step, step.best))
    result = yield from mapped(FitRun(problem).steps(), job_step)
    final = state(last[0], result.best, force=True)
    final["image_temperature"] = float(result.image_temperature)
    if result.samples:       # posterior samples: small (coefficients, pose, light)
        final["samples"] = [[to_json(q) for q in problem.photo_states(s.params)] for s in result.samples]
    if len(problem) > 1:
        final["inconsistent"] = list(result.inconsistent)
    return final


def fit_task(args, report):
    """Worker task: ``args`` = {"photos": [{"inputs": :meth:`FitInputs.as_dict` (its landmarks in
    the target's pixels), "target": (H, W, 3|4) float array, the fitting image}, …]} — one photo,
    or several of one person (one model and transfer model, read once); returns the final state."""
    setups = FitSetup.of_photos([FitInputs.from_dict(p["inputs"]) for p in args["photos"]],
                                [p["target"] for p in args["photos"]])
    return run_steps(fit_progress(setups), report, urgent=lambda done, total: done <= 1 or done == total)
