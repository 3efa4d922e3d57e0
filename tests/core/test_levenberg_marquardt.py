"""The Levenberg–Marquardt driver (core/fitting/mode/levenberg_marquardt.py) on a system small
enough to know its answer: where every damped step fails because one block's linearisation is
wrong (what a blink's occlusion does to the expression's), the iteration is tried again with the
system's fallback holds, and the search goes on to the optimum of the other coordinates."""
from __future__ import annotations

import numpy as np

from momo_prt.core.fitting.mode.levenberg_marquardt import LevenbergMarquardt

OPTIMUM = np.array([1.0, -2.0])


class Misled:
    """−½|x − x*|², linearised right in x₀ and wrong in x₁ (its gradient reversed and ten times
    too steep): every damped step moves x₁ away from x₁* by more than x₀ gains."""

    def values(self, x):
        return 0.0, 0.0, -0.5 * float(((x - OPTIMUM) ** 2).sum())

    def with_appearance(self, x):
        return None

    def visible(self, x):
        return True

    def linearise(self, x):
        return x

    def barriers(self):
        return {}

    def equations(self, lin, barriers):
        d = lin - OPTIMUM
        return np.eye(2), np.array([d[0], -10.0 * d[1]])

    def moved(self, lin, delta):
        return lin + delta

    def outline(self, x):
        return None

    def pin_flips(self, before, q, barriers):
        return False


class MisledWithFallback(Misled):
    def fallback_holds(self, lin):
        return [np.array([1])]


def _search(system, start):
    steps = LevenbergMarquardt(system, 20).steps(start)
    seen = []
    try:
        while True:
            seen.append(next(steps))
    except StopIteration as end:
        return seen, end.value[0]


def test_every_damped_step_failing_ends_the_search_without_a_fallback():
    start = np.array([1.5, 0.0])
    seen, end = _search(Misled(), start)
    assert len(seen) == 1 and not seen[0].accepted
    assert np.array_equal(end, start)


def test_the_iteration_is_tried_again_without_the_misleading_block():
    start = np.array([1.5, 0.0])
    seen, end = _search(MisledWithFallback(), start)
    assert seen[0].accepted
    assert abs(end[0] - OPTIMUM[0]) < 1e-3 and end[1] == start[1]      # x₀ found, x₁ held where it was
    assert all(b.log_posterior >= a.log_posterior for a, b in zip(seen, seen[1:]))


def test_a_photos_fallback_holds_its_expression_and_a_joint_fits_every_photos(fake_ao):
    from momo_prt.core.fitting.mode.photo_system import PhotoSystem
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.photos import SeveralPhotos
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.fitting.problem.terms import PhotoTerms
    from momo_prt.core.synthetic import synthesize
    from momo_prt.core.uncertainty.posterior import calibration_targets
    model = synthesize("low", 0, fake_ao).face.truncate(6, 6, 4)
    (img, lms, _), (img2, lms2, _) = calibration_targets(model, 2, 3)
    for n_expression, held in ((4, 4), (0, 0)):
        setup = FitSetup(model, img, lms, FitOptions(iterations=0, n_shape=6, n_color=6, n_expression=n_expression))
        system = PhotoSystem(PhotoTerms(setup))
        lin = system.linearise(setup.initial_parameters)
        holds = system.fallback_holds(lin)
        e = lin.blocks.slices["expression"]
        assert [list(h) for h in holds] == ([list(range(e.start, e.stop))] if held else [])
        assert PhotoSystem(PhotoTerms(setup), temperature=50.0).fallback_holds(lin) == []   # tempered: none
    o = FitOptions(iterations=0, n_shape=6, n_color=6, n_expression=4)
    problem = SeveralPhotos([FitSetup(model, img, lms, o), FitSetup(model, img2, lms2, o)])
    system = problem.least_squares()
    lin = system.linearise(problem.initial_state)
    (held,) = system.fallback_holds(lin)
    assert sorted(held) == sorted(int(k) for b, cols in zip(lin.blocks, lin.columns) for k in cols[b.slices["expression"]])
    assert held.size == 8 and len(set(held.tolist())) == 8          # each photo's own four
    assert problem.least_squares(50.0).fallback_holds(lin) == []


class Plain(MisledWithFallback):
    """The same quadratic, linearised right in both coordinates; x₁ is what its fallback holds."""

    def equations(self, lin, barriers):
        return np.eye(2), lin - OPTIMUM


def test_expression_first_holds_its_block_until_the_rest_has_settled():
    """``expression_first``: the first iterations hold what ``fallback_holds`` names (x₁, the
    expression) while x₀ gains; once a held step gains less than the tolerance the block is free,
    and the search ends at the optimum of both. Without it x₁ moves in the first step."""
    start = np.array([1.5, 0.0])
    steps = LevenbergMarquardt(Plain(), 20, expression_first=5).steps(start)
    seen = []
    try:
        while True:
            seen.append(next(steps))
    except StopIteration as end:
        final = end.value[0]
    moved = [k for k, s in enumerate(seen) if s.params[1] != start[1]]
    assert moved and moved[0] >= 1                     # held in the first step
    assert abs(seen[moved[0] - 1].params[0] - OPTIMUM[0]) < 1e-2    # x₀ settled before x₁ was freed
    np.testing.assert_allclose(final, OPTIMUM, atol=1e-3)
    free, _ = _search(Plain(), start)
    assert free[0].params[1] != start[1]
