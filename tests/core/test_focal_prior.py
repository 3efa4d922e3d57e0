"""The mode finder's prior on the focal length around the landmark stage's
(``mode_finder_focal_sdev``, core/fitting/mode/photo_system.py)."""
from __future__ import annotations

import math

import numpy as np

from cli import load_package

load_package()
from momo_prt.core.render.params import ImageSize, RenderParameter  # noqa: E402


def _problem(sdev):
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.photos import OnePhoto
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.render.renderer import MoMoRenderer
    from momo_prt.core.synthetic import synthesize
    face = synthesize("low", 0, lambda p, t, n: np.ones(len(p))).face
    truth = RenderParameter.default_square().with_image_size(ImageSize(64, 64))
    r = MoMoRenderer(face)
    setup = FitSetup(face, r.render(truth), r.render_landmarks(truth),
                     FitOptions(n_shape=3, n_color=3, n_expression=0, mode_finder_focal_sdev=sdev))
    return OnePhoto(setup), setup.initial_parameters


def test_the_focal_prior_is_a_log_normal_row_of_the_search_and_part_of_its_objective():
    """Where the model does not explain the photo (T > 1), with σ the system's objective is the
    prior-free one − ½ (ln(f / f_ref) / σ)², and its residual rows hold that as one row whose
    Jacobian is 1/σ in the log-focal column (the step's unit); at T = 1, without a reference or
    without σ nothing changes."""
    sdev = 0.1
    problem, p = _problem(sdev)
    reference = p.with_camera(p.camera.copy_with(focal_length=p.camera.focal_length * 1.3))
    T = 50.0
    plain, held = problem.least_squares(T), problem.least_squares(T, reference)
    vals = plain.values(p)
    expected = -0.5 * (math.log(1 / 1.3) / sdev) ** 2
    assert abs(held.objective(p, vals) - plain.objective(p, vals) - expected) < 1e-9
    assert abs(expected) > 1.0                      # a test that can fail: the prior is not nothing
    blocks = held.blocks(p)
    r, J = held.focal_rows(p, blocks)
    assert np.allclose(r, [math.log(1 / 1.3) / sdev])
    assert J[0, blocks.slices["focal"].start] == 1 / sdev and np.count_nonzero(J) == 1
    # the row's gradient is the prior's: d/d ln f of −½ r² by finite differences
    step = 1e-6
    moved = p.with_camera(p.camera.copy_with(focal_length=p.camera.focal_length * math.exp(step)))
    numeric = (held.log_focal_prior(moved) - held.log_focal_prior(p)) / step
    assert abs(numeric - (-r[0] * J[0, blocks.slices["focal"].start])) < 1e-3
    assert len(held.parts(p, blocks)[1]) == len(plain.parts(p, blocks)[1]) + 1
    assert plain.focal_rows(p, blocks) is None and plain.log_focal_prior(p) == 0.0
    unset, _ = _problem(None)
    assert unset.least_squares(T, reference).log_focal_prior(p) == 0.0
    assert problem.least_squares(1.0, reference).log_focal_prior(p) == 0.0     # the model explains it


def test_the_focal_prior_holds_the_search_near_the_reference():
    """At T = 2, from a start whose lens is 1.5× the truth's (the camera as much further: the face the same
    size), the search without a prior moves the focal length towards the truth's (along the ridge
    where a longer lens further away renders nearly the same face: slowly); a tight prior around
    the start moves it a tenth as far or less."""
    from momo_prt.core.fitting.mode.levenberg_marquardt import LevenbergMarquardt
    from momo_prt.core.steps import drive
    problem, p = _problem(0.01)
    t = p.pose.translation
    start = p.with_camera(p.camera.copy_with(focal_length=p.camera.focal_length * 1.5)).with_pose(
        p.pose.with_translation((t[0], t[1], t[2] * 1.5)))
    free = drive(LevenbergMarquardt(problem.least_squares(2.0), 15).steps(start))[0]
    held = drive(LevenbergMarquardt(problem.least_squares(2.0, start), 15).steps(start))[0]
    f0, f_true = start.camera.focal_length, p.camera.focal_length
    moved_free = math.log(f0 / free.camera.focal_length)
    moved_held = abs(math.log(f0 / held.camera.focal_length))
    assert 0.03 < moved_free < math.log(f0 / f_true) + 0.05, moved_free      # towards the truth
    assert moved_held < 0.1 * moved_free, (moved_held, moved_free)


def test_where_the_model_does_not_explain_the_photo_the_search_ends_on_gains_below_a_nat(monkeypatch):
    """At T > 1 the search's stall tolerance is ``TEMPERED_TOLERANCE`` (nats of J), at T = 1 the
    driver's own: a tolerance no step reaches ends the tempered search after the stall's three
    accepted steps and leaves the untempered one as it was."""
    from momo_prt.core.fitting.mode.levenberg_marquardt import STALL_ITERATIONS
    from momo_prt.core.fitting.pipeline import mode_search as ms
    from momo_prt.core.steps import drive
    problem, p = _problem(None)
    t = p.pose.translation
    start = p.with_pose(p.pose.with_translation((t[0] + 30.0, t[1] - 20.0, t[2]))).with_momo(
        p.momo.copy_with(shape=(0.8, -0.5, 0.3)))

    def steps(T):
        collected = []
        drive(ms.mode_search(problem, [start], {}, temperature=T, sharpening=False), collected.append)
        return len(collected)
    tempered, untempered = steps(50.0), steps(1.0)
    monkeypatch.setattr(ms, "TEMPERED_TOLERANCE", 1e9)
    assert steps(50.0) == STALL_ITERATIONS < tempered
    assert steps(1.0) == untempered
