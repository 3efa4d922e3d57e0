"""The mode-finder stages: Levenberg–Marquardt (:mod:`core.fitting.mode.levenberg_marquardt`)
on the problem's least-squares system from its starts, then sharpened.

Sharpening (``options.mode_finder_sharpen``): the search again from the mode with the image
likelihood's σ set to the mode's own residual σ̂ (:meth:`core.fitting.problem.terms.PhotoTerms.sharpened_at`,
per photo), repeated while σ̂ is below ``SHARPEN_RATIO`` × the σ searched with (at most
``SHARPEN_STAGES`` times). Why: at the fit's σ (0.043 by default) a pixel's face-against-background
term is worth about a nat, so where the photo is explained to a few hundredths the posterior is
nearly flat along shape, distance and focal length together, and its staircase of outline
pixels stops the search millimetres from the shape that explains the photo best
(bench/mode_finder.py). A σ that matches how well the photo is explained makes those
differences count. Where it is not explained that well (a real photo: σ̂ of 0.05–0.2) nothing
changes. The chain and the samples keep the fit's σ; the fit's result is then the state the
sharpened likelihood prefers (:mod:`.fitter`). The steps' log values are the fit's own (at its σ).
"""
from __future__ import annotations

import math
from dataclasses import replace

from ..mode.levenberg_marquardt import TOLERANCE, LevenbergMarquardt
from ...forked import Ahead, jobs
from ...steps import collected, mapped
from .results import FitStep, count_acceptance

SHARPEN_STAGES = 4       # at most this many sharpened searches
# Where the model does not explain the photo (T > 1) a search ends after steps gaining less than
# this (nats of J, three in a row) instead of TOLERANCE: there J counts the image at what it holds,
# and a step that gains less than a nat moves the state within the posterior's spread, which the
# chain after the search samples anyway (the search's last iterations on real photos each gain
# 0.2–1 nat: the polish of the astronaut with ICT-FaceKit 21 iterations, 8 s). Measured on the
# astronaut and Grace Hopper: 16.0 → 12.0 s and 26.7 → 17.5 s, held-out landmarks 1.64 → 1.52 px
# and 2.13 px both, image error +0.001 and +0.005 (docs/results.md).
TEMPERED_TOLERANCE = 1.0
# The search from the starts (phase "mode") holds the expression for its first iterations where
# the model explains the photo (T = 1: ``fallback_holds``; :mod:`core.fitting.mode.levenberg_marquardt`)
# — its pose, shape and appearance settle first. On the likeness set's fifteen renders (13 at
# T = 1) the fitted landmarks' error 2.33 → 2.08 px and the shape error 4.01 → 3.15 mm (medians;
# 10 of 15 closer each), two albedo errors of 0.54 and 0.62 → 0.12 and 0.21; on synthetic ICT
# targets 0.52 → 0.04 mm (held 3 or 12 iterations: 0.79 / 0.50; docs/results.md, docs/models.md).
EXPRESSION_FIRST = 6


def coarse_to_fine(problem, starts, stats, reference=None):
    """:func:`mode_search` from ``starts``, first on the problem at half size where
    ``options.mode_finder_coarse`` asks for it and the fitting image allows it
    (:mod:`core.fitting.problem.coarse`): the starts searched there, unsharpened; the full-size
    search (sharpened as the options say) from the best coarse mode. Its steps are phase "mode"
    counted over both stages, their states the fitting image's. ``reference``: the state whose
    focal length the search's focal prior is centred on (``options.mode_finder_focal_sdev``)."""
    stage = problem.coarse() if problem.options.mode_finder_coarse else None
    if stage is None:
        return (yield from mode_search(problem, starts, stats, reference=reference))
    n = problem.options.mode_finder_iterations
    total = (len(starts) + 1) * n

    def shown(step):
        return replace(step, total=total, current=stage.up(step.current),
                       best=None if step.best is None else stage.up(step.best))
    down = None if reference is None else stage.down(reference)
    mode, _ = yield from mapped(mode_search(stage.problem, [stage.down(s) for s in starts], stats, sharpening=False,
                                            reference=down), shown)
    if mode is None:
        return (yield from mode_search(problem, starts, stats, reference=reference))

    def counted(step):
        return replace(step, iteration=len(starts) * n + step.iteration, total=total) if step.phase == "mode" else step
    return (yield from mapped(mode_search(problem, [stage.up(mode)], stats, reference=reference), counted))


def mode_search(problem, starts, stats, phase="mode", image_best=None, sharpening=None, temperature=None,
                reference=None):
    """The mode finder from each start; returns (the mode of the highest objective, the problem
    it was last searched with: ``problem``, or its sharpened form). The objective: the log
    posterior, or with ``options.image_evidence`` the image chain's J at the image temperature
    ``temperature`` (:class:`core.fitting.pipeline.fitter.Objective`; by default the problem's
    estimate at the first start, :mod:`core.fitting.problem.image_evidence`) — where it is 1, as
    on a face the model explains, the two are one. Its steps are FitSteps of phase ``phase``
    ("mode" before the image chain, "polish" from the chain's best after it), counted over all
    starts (those after the first searched at the same time in forked processes where the machine
    has the cores, :func:`core.forked.jobs`: the same steps, replayed in order). Their ``best``:
    the best mode so far by the objective — or, given ``image_best`` (state, log image), the better
    of the two by image likelihood (the fit's best as the chain counts it). ``reference``: the state
    the focal prior is centred on (:func:`coarse_to_fine`)."""
    o = problem.options
    n = o.mode_finder_iterations
    if temperature is None:
        temperature = problem.evidence_temperature(starts[0]) if o.image_evidence and starts else 1.0
    system = problem.least_squares(temperature, reference)
    finder = LevenbergMarquardt(system, n, TOLERANCE if temperature == 1.0 else TEMPERED_TOLERANCE,
                                EXPRESSION_FIRST if phase == "mode" else 0)
    best, best_val, best_image = None, -math.inf, -math.inf
    key = f"mode:{phase}"

    def fit_step(step, first):
        count_acceptance(stats, key, step.accepted)
        value = system.objective(step.params, (step.log_landmarks, step.log_prior, step.log_image))
        shown = (step.params, step.log_image) if value > best_val else (best, best_image)
        if image_best is not None and image_best[1] >= shown[1]:
            shown = image_best
        return FitStep(phase, first + step.iteration, len(starts) * n, key, step.accepted, step.log_image,
                       step.log_landmarks, step.log_prior, step.params, shown[0], shown[1], stats)
    # the starts after the first searched beside it on the machine's other cores (the same steps
    # as one after the other: forked copies, :mod:`core.forked`), replayed in order
    ahead = Ahead([lambda start=start: collected(finder.steps(start)) for start in starts], min(jobs(), len(starts)))
    try:
        for k, start in enumerate(starts):
            ahead.fill(k)
            if ahead.running(k):
                steps, (mode, vals) = ahead.take(k)
                for step in steps:
                    yield fit_step(step, k * n)
            else:
                mode, vals = yield from mapped(finder.steps(start), lambda step, first=k * n: fit_step(step, first))
            value = system.objective(mode, vals)
            if value > best_val:
                best, best_val, best_image = mode, value, vals[2]
    finally:
        ahead.close()
    if (o.mode_finder_sharpen if sharpening is None else sharpening) and best is not None:
        return (yield from sharpen(problem, best, stats, key, phase, reference))
    return best, problem


def sharpen(problem, p, stats, key, phase, reference=None):
    """The sharpened searches from the mode ``p`` (module docstring); returns the last mode and
    the problem it was searched with (``problem`` when none was sharper). Its steps: phase
    "sharpen" after the search before the chain, "polish" after the polish's, counted over the
    stages."""
    n = problem.options.mode_finder_iterations
    phase = "sharpen" if phase == "mode" else phase      # the polish's sharpening stays "polish"
    searched = problem

    def fit_step(step, first):
        count_acceptance(stats, key, step.accepted)
        li = problem.log_image(step.params)
        return FitStep(phase, first + step.iteration, SHARPEN_STAGES * n, key, step.accepted, li,
                       step.log_landmarks, step.log_prior, step.params, step.params, li, stats)
    for stage in range(SHARPEN_STAGES):
        sharper = searched.sharpened(p)
        if sharper is None:
            break
        searched = sharper
        finder = LevenbergMarquardt(searched.least_squares(reference=reference), n)
        p = (yield from mapped(finder.steps(p), lambda step, first=stage * n: fit_step(step, first)))[0]
    return p, searched


__all__ = ["SHARPEN_STAGES", "TEMPERED_TOLERANCE", "coarse_to_fine", "mode_search", "sharpen"]
