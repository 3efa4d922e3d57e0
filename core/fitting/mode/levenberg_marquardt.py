"""The mode finder's one Levenberg–Marquardt driver, over a least-squares system of one photo
(:class:`.photo_system.PhotoSystem`) or of several (:class:`.photos_system.PhotosSystem`).

Objective: the fit's natural-log posterior, log image + log landmarks + log prior. For a fixed
visibility (the face pixels and their triangles) the image term is −½ Σ |c − t|²/σ² + constants,
so with the landmarks (residuals /σ_lm) and the prior (the coefficients) it is a least-squares
problem; the system linearises it. The search:

0. the state's appearance first solved in closed form (the SH light, and where a photo owns it
   the colour), kept if the posterior rises;
1. each iteration re-rasterises at the current state (silhouettes and occlusions move),
   linearises (the system's Jacobians, the silhouette's wells, coefficients held at the box);
2. solves the damped normal equations (JᵀJ + λ·diag(JᵀJ)) δ = −Jᵀr (Marquardt scaling);
3. lets the system move the state by δ (appearance re-solved in closed form, coefficients in
   the box) and accepts it only if the *true* log posterior (re-rendered) is higher. Otherwise:
   if the step flipped outline pixels for the worse, the system pins them (a stiff well) and
   the step is solved again; else λ grows and it is tried again — so every accepted step raises
   the posterior;
   Where every damped try of an iteration fails and the system names parameters to hold
   (``fallback_holds(lin)``: the expression's, whose blinks and lips change what covers what —
   beyond a fixed visibility's linearisation), the iteration's tries are made again with those
   held. With ``expression_first`` = n (the search from the landmark stage's state) the first n
   iterations are tried with them held from the start — until a held step gains less than the
   tolerance or none is found (then tried free): from the landmark stage's state, where the
   albedo and the light are still the colour model's mean and its light's solve, a full-weight
   image's first steps otherwise spend the expression on what the appearance will explain (on
   the likeness set's renders a dark skin's eyes closed in the first step — eyeBlink 0.7–1.0,
   browDown 1.0 — against an open-eyed truth, and stayed closed);
4. where the system has one, an accepted state is then ``settled``: moved along a direction the
   image cannot see to where the priors are highest (the exact albedo–light ridge: the light and
   colour solved in turn leave the state anywhere along it, and a search that wanders along a
   direction only the weak priors hold stops short on the others — on twelve in-model targets of
   the skin-tone built-in face the median shape error 0.094 → 0.072 mm, the worst 6.0 → 1.4 mm),
   kept if the posterior rises.

Where the system has an ``objective(state, vals)`` (J at an image temperature T > 1:
:mod:`.photo_system`) that is what every step must raise instead of the log posterior.

It stops after ``max_iterations``, when no try of an iteration raises the posterior, or after
``STALL_ITERATIONS`` accepted steps in a row that each gain less than ``tolerance`` nats or needed
a damping of ``STALL_DAMPING`` or more. Why the damping: where the photo is not the model's (a
real photo) the silhouette's wells promise gains the outline's pixel staircase does not give, the
tries fail, λ climbs to 10²–10⁸ and the accepted "steps" move the geometry by 10⁻³–10⁻⁹ σ while the
closed-form appearance re-solve inside ``moved`` gains a fraction of a nat each time — measured
on ICT-FaceKit fits of the astronaut: 14 of a start's 40 iterations and 36 of the polish's 40
(≈ 1 s each) gaining 0.25–1 nat apiece. The chain after the search, and the light–albedo ridge
move at the end, collect what the appearance has left.
Deterministic: the same inputs give the same steps (sums in one fixed order —
:mod:`.products` — and a plain-numpy Cholesky, whatever the BLAS thread count). It draws no
random numbers.

A system has: ``values(state)`` → (log landmarks, log prior, log image); ``with_appearance(state)``
→ the state with its appearance solved, or None; ``visible(state)``; ``linearise(state)`` → a
linearisation; ``barriers()`` → an empty set of pinned outline pixels; ``equations(lin, barriers)``
→ (H, g); ``moved(lin, delta)`` → the moved state, or None where it is not valid;
``outline(state)`` → its per-pixel image terms; ``pin_flips(before, state, barriers)`` → whether
the step to ``state`` flipped pixels for the worse that were not pinned yet (and pins them);
optionally ``settled(state)`` → the state moved along what the image cannot see, or None, and
``fallback_holds(lin)`` → index arrays of parameters to hold where every step of an iteration failed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TOLERANCE = 0.05           # nats: an accepted step gaining less ends the search
MAX_TRIES = 12             # damped steps tried per iteration before giving up
INITIAL_DAMPING = 1e-3
STALL_ITERATIONS = 3       # iterations in a row gaining less than the tolerance end the search
STALL_DAMPING = 100.0      # an accepted step this damped moves nothing that matters (counts as stalled)


@dataclass(frozen=True)
class ModeStep:
    """One iteration of the mode finder: ``iteration`` (from 1) of at most ``total``; the state
    after it (a render parameter, or one per photo) and its log values (natural logs); whether its
    step was accepted; the damping λ."""
    iteration: int
    total: int
    accepted: bool
    params: object
    log_image: float
    log_landmarks: float
    log_prior: float
    damping: float

    @property
    def log_posterior(self) -> float:
        return self.log_image + self.log_landmarks + self.log_prior


class LevenbergMarquardt:
    """The search (module docstring) over ``system``."""

    def __init__(self, system, max_iterations: int, tolerance: float = TOLERANCE, expression_first: int = 0):
        self.system, self.max_iterations, self.tolerance = system, int(max_iterations), float(tolerance)
        self.expression_first = int(expression_first)

    def steps(self, state):
        """Generator of :class:`ModeStep` from ``state``; returns (the mode, its log values)."""
        system = self.system
        objective = objective_of(system)
        vals = system.values(state)
        value = objective(state, vals)
        q = system.with_appearance(state)
        if q is not None:
            qv = system.values(q)
            if objective(q, qv) > value:
                state, vals, value = q, qv, objective(q, qv)
        damping, small, held_until = INITIAL_DAMPING, 0, self.expression_first
        for it in range(1, self.max_iterations + 1):
            if not system.visible(state):      # the face is not in the image
                break
            lin = system.linearise(state)
            before = system.outline(state)
            start = damping
            holds = getattr(system, "fallback_holds", None)
            first = holds(lin) if holds is not None and it <= held_until else []
            if first:                   # the expression held while the rest settles
                found, damping = self._tries(lin, before, value, damping, first[0])
                if found is None or found[2] - value < self.tolerance:
                    held_until = 0      # settled: the expression free from here on
                    if found is None:
                        found, damping = self._tries(lin, before, value, start, ())
            else:
                found, damping = self._tries(lin, before, value, damping, ())
                for held in (holds(lin) if holds is not None and found is None else ()):
                    found, _ = self._tries(lin, before, value, start, held)
                    if found is not None:
                        break
            accepted, gain, used = found is not None, 0.0, damping
            if accepted:
                q, qv, qj, used = found
                gain = qj - value
                state, vals, value = settled(system, q, qv, qj)
                damping = max(used / 3.0, 1e-9)
            yield ModeStep(it, self.max_iterations, accepted, state, vals[2], vals[0], vals[1], damping)
            small = small + 1 if gain < self.tolerance or used >= STALL_DAMPING else 0
            if not accepted or small == STALL_ITERATIONS:
                break
        return state, vals

    def _tries(self, lin, before, value, damping, held):
        """Up to ``MAX_TRIES`` damped steps from ``lin`` (the parameters ``held`` kept where they
        are): the first whose objective beats ``value`` as (state, values, objective, damping),
        or None; and the damping reached."""
        system = self.system
        objective = objective_of(system)
        barriers = system.barriers()
        for _ in range(MAX_TRIES):
            H, g = held_still(*system.equations(lin, barriers), held)
            scale = np.diag(H).copy()
            scale[scale <= 0] = 1.0
            delta = -solve_spd(H + damping * np.diag(scale), g)
            q = system.moved(lin, delta)
            qv = system.values(q) if q is not None else None
            qj = objective(q, qv) if qv is not None and math.isfinite(sum(qv)) else -math.inf
            if qj > value:
                return (q, qv, qj, damping), damping
            # a step that flipped outline pixels for the worse is tried again with those pinned;
            # otherwise with more damping
            if q is None or not system.pin_flips(before, q, barriers):
                damping *= 4.0
        return None, damping


def held_still(H, g, held):
    """The normal equations (H, g) with the parameters ``held`` (indices) kept where they are
    (their step 0): their rows and columns replaced by the identity's, their gradient by 0."""
    if not len(held):
        return H, g
    H, g = H.copy(), g.copy()
    H[held, :] = 0.0
    H[:, held] = 0.0
    H[held, held] = 1.0
    g[held] = 0.0
    return H, g


def tempered_objective(values, log_appearance_prior, T: float) -> float:
    """J of log values (landmarks, prior, image) at the image temperature ``T``: landmarks +
    geometry prior + (image + appearance prior) / T, the appearance prior from the callable
    ``log_appearance_prior`` (asked only where T ≠ 1); the log posterior, their sum, where T is 1.
    What the image chain's best by posterior and the mode finder's steps are judged by
    (:mod:`core.fitting.problem.image_evidence`)."""
    if T == 1.0:
        return sum(values)
    return values[0] + values[1] + values[2] / T + log_appearance_prior() * (1.0 / T - 1.0)


def objective_of(system):
    """What the search raises over ``system``: its ``objective(state, vals)`` where it has one
    (e.g. J at an image temperature), else the log posterior, the sum of the log values."""
    return getattr(system, "objective", None) or (lambda state, vals: sum(vals))


def settled(system, state, vals, value):
    """``state`` moved where ``system.settled`` puts it (a move the image cannot see, e.g. along
    the exact albedo–light ridge to where the priors are highest), kept if the objective (at
    ``value``) rises; returns (state, vals, value)."""
    move = getattr(system, "settled", None)
    q = move(state) if move is not None else None
    if q is None:
        return state, vals, value
    qv = system.values(q)
    if not math.isfinite(sum(qv)):
        return state, vals, value
    qj = objective_of(system)(q, qv)
    return (q, qv, qj) if qj > value else (state, vals, value)


def solve_spd(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with A x = b for a symmetric positive semi-definite A (normal equations), by Cholesky in
    plain numpy — LAPACK's blocked factorisations round differently with the BLAS thread count.
    A relative ridge of 1e-12 of the largest diagonal keeps a semi-definite A (a direction the
    data does not see, e.g. the depth under an orthographic camera) solvable: with b in the range
    of A (normal equations) x is 0 there."""
    A = np.array(A, np.float64)
    n = len(A)
    A[np.diag_indices(n)] += 1e-12 * max(float(np.abs(np.diag(A)).max(initial=0.0)), 1e-300)
    L = np.zeros_like(A)
    for j in range(n):
        d = A[j, j] - np.einsum("i,i->", L[j, :j], L[j, :j])
        L[j, j] = math.sqrt(d) if d > 0 else math.inf
        L[j + 1:, j] = (A[j + 1:, j] - np.einsum("ki,i->k", L[j + 1:, :j], L[j, :j])) / L[j, j]
    y = np.zeros(n)
    for j in range(n):
        y[j] = (b[j] - np.einsum("i,i->", L[j, :j], y[:j])) / L[j, j]
    x = np.zeros(n)
    for j in range(n - 1, -1, -1):
        x[j] = (y[j] - np.einsum("i,i->", L[j + 1:, j], x[j + 1:])) / L[j, j]
    return x


__all__ = ["INITIAL_DAMPING", "MAX_TRIES", "STALL_ITERATIONS", "TOLERANCE", "LevenbergMarquardt", "ModeStep", "held_still",
           "objective_of", "solve_spd", "tempered_objective"]
