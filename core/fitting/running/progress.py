"""The fit as a long job: progress lines and small state snapshots, the same in Blender's
process and in a worker process (:mod:`core.worker`).

:func:`fit_progress` turns the fit engine's :class:`~.fitter.FitStep` stream into job steps
``(done, total, text, state)``: ``done``/``total`` count within the phase (pose-initialisation
starts, the landmark chain, the image chain) and ``state`` is a zero-argument function that
builds the plain-data snapshot of :func:`step_state` only when someone looks. The worker task
:func:`fit_task` runs it from plain arguments.
"""
from __future__ import annotations

import math
import time

from ..problem.metrics import avg_image_error
from ...files.params_io import to_json
from ...steps import run_steps
from ..problem.inputs import FitInputs
from .run import FitRun
from ..problem.setup import FitSetup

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


def step_state(step, best=None, image_error=None) -> dict:
    """Plain data of a FitStep: phase, counts, log values (natural logs, NaN where not
    defined), acceptance (name → [accepted, proposed]), the best parameters as a V4 RPS
    document (``core.files.params_io.from_json`` reads it), and the best's image error if known."""
    best = step.best if best is None else best
    return {"phase": step.phase, "iteration": step.iteration, "total": step.total,
            "log_image": float(step.log_image), "log_landmarks": float(step.log_landmarks),
            "log_prior": float(step.log_prior), "best_log_image": float(step.best_log_image),
            "acceptance": {k: [int(a), int(n)] for k, (a, n) in step.acceptance.items()},
            "best": to_json(best), "image_error": image_error}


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
    """The fit of ``setup`` as job steps (see the module); returns the final state, whose
    ``best`` is the fit's result (best by image likelihood) with its image error."""
    image_error = _ImageError(setup, error_seconds)
    gen = FitRun(setup).steps()
    step = None
    while True:
        try:
            step = next(gen)
        except StopIteration as stop:
            best = stop.value.best
            state = step_state(step, best, image_error(best, force=True))
            if stop.value.samples:       # posterior samples: small (coefficients, pose, light)
                state["samples"] = [to_json(s.params) for s in stop.value.samples]
            return state
        yield (step.iteration, max(step.total, 1), step_text(step, image_error.value),
               lambda step=step: step_state(step, None, image_error(step.best)))


def joint_fit_progress(joint, error_seconds: float = 0.5):
    """A joint fit (:mod:`.joint`) as job steps, as :func:`fit_progress`: the state's ``best`` is a
    list of V4 RPS documents, one per photo (of its fitting image), ``image_error`` the photos'
    mean; the final state adds ``inconsistent`` (photos, from 0, the identity cannot explain)."""
    from ..pipeline.joint import joint_fit_steps
    errors = [_ImageError(s, error_seconds) for s in joint.setups]

    def state(step, best, force=False):
        out = step_state(step, best[0])
        out["best"] = [to_json(q) for q in best]
        values = [e(q, force) for e, q in zip(errors, best)]
        out["image_error"] = float(sum(values) / len(values)) if None not in values else None
        return out
    gen = joint_fit_steps(joint)
    step = None
    while True:
        try:
            step = next(gen)
        except StopIteration as stop:
            final = state(step, stop.value.best, force=True)
            final["inconsistent"] = list(stop.value.inconsistent)
            if stop.value.samples:       # per sample, every photo's parameters
                final["samples"] = [[to_json(q) for q in s.params] for s in stop.value.samples]
            return final
        shown = errors[0].value
        yield (step.iteration, max(step.total, 1), step_text(step, shown) + f" {len(joint)} photos ·",
               lambda step=step: state(step, step.best))


def joint_fit_task(args, report):
    """Worker task: ``args`` = {"photos": [{"inputs": FitInputs.as_dict(), "target": array}, …]}
    (each photo's fitting image and landmarks); returns the final state."""
    from ...files.model_io import read_model
    from ...prt.transfer_model import read_transfer_model
    from ..pipeline.joint import JointSetup
    first = FitInputs.from_dict(args["photos"][0]["inputs"])
    model = read_model(first.model)
    tm = read_transfer_model(first.transfer_model) if first.transfer_model else None
    setups = [FitSetup.from_inputs(FitInputs.from_dict(p["inputs"]), target=p["target"],
                                   read_model=lambda path: model, read_transfer_model=lambda path: tm)
              for p in args["photos"]]
    return run_steps(joint_fit_progress(JointSetup(setups)), report,
                     urgent=lambda done, total: done <= 1 or done == total)


def fit_task(args, report):
    """Worker task: ``args`` = {"inputs": :meth:`FitInputs.as_dict` (its landmarks in the
    target's pixels), "target": (H, W, 3|4) float array, the fitting image}; returns the final state."""
    setup = FitSetup.from_inputs(FitInputs.from_dict(args["inputs"]), target=args["target"])
    return run_steps(fit_progress(setup), report, urgent=lambda done, total: done <= 1 or done == total)
