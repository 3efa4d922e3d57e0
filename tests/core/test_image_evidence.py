"""The image term's temperature for the geometry (core/fitting/problem/image_evidence.py): the
residual's correlation area against analytic cases, the temperature's two factors and its floor,
the chain's per-move temperature, and a fit that uses it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from momo_prt.core.fitting.mcmc.chain import mh_chain
from momo_prt.core.fitting.mcmc.proposals import APPEARANCE_MOVES, SHSolver, leaves, moves_geometry, standard_proposal
from momo_prt.core.fitting.problem.image_evidence import (correlation_area, evidence_temperature,
                                                          pooled_temperature)


def _blurred_noise(rng, size, s):
    """White noise (3, size, size) blurred by a Gaussian of std ``s`` px (periodic, by FFT), scaled
    to unit variance: its autocorrelation is exp(−τ²/4s²), whose integral over the plane is 4πs²."""
    noise = rng.standard_normal((3, size, size))
    if s == 0:
        return noise
    f = np.fft.fftfreq(size)
    kernel = np.exp(-2 * math.pi ** 2 * s ** 2 * (f[:, None] ** 2 + f[None, :] ** 2))
    out = np.real(np.fft.ifft2(np.fft.fft2(noise) * kernel))
    return out / out.std()


def test_the_correlation_area_of_white_and_of_blurred_noise():
    rng = np.random.default_rng(0)
    mask = np.zeros((160, 160))
    mask[20:140, 30:130] = 1.0
    assert correlation_area(_blurred_noise(rng, 160, 0), mask) == pytest.approx(1.0, abs=0.6)
    for s in (1.5, 3.0):
        # 4πs² (28 and 113 px²): the lags summed reach 0.25 × the face's radius (15.5 px) ≥ 5 s
        area = np.mean([correlation_area(_blurred_noise(rng, 160, s), mask) for _ in range(4)])
        assert area == pytest.approx(4 * math.pi * s * s, rel=0.2), (s, area)
    assert correlation_area(np.zeros((3, 8, 8)), np.ones((8, 8))) == 1.0       # no residual: nothing correlated


def _temperature(residual, sigma, mask):
    h, w = mask.shape
    pixels = np.flatnonzero(mask.ravel())
    return evidence_temperature(residual.reshape(3, -1)[:, pixels], pixels, h, w, sigma)


def test_the_temperature_counts_the_residual_beyond_sigma_once_per_correlation_area_and_is_one_within_sigma():
    rng = np.random.default_rng(1)
    mask = np.zeros((160, 160), bool)
    mask[20:140, 30:130] = True
    sigma = 0.043
    white = _blurred_noise(rng, 160, 0)
    assert _temperature(0.5 * sigma * white, sigma, mask) == 1.0           # within σ: the fit as it was
    assert _temperature(3 * sigma * white, sigma, mask) == pytest.approx(9.0, rel=0.5)        # 1 + 8 · 1
    blurred = _blurred_noise(rng, 160, 3.0)
    T = _temperature(3 * sigma * blurred, sigma, mask)
    assert T == pytest.approx(1 + 8.0 * 4 * math.pi * 9.0, rel=0.3), T      # 1 + (r²/σ² − 1) · 4πs²
    assert evidence_temperature(np.zeros((3, 0)), np.zeros(0, int), 4, 4, sigma) == 1.0
    assert pooled_temperature([(100.0, 1.0), (10000.0, 1.0)]) == pytest.approx(1000.0)
    assert pooled_temperature([]) == 1.0


def test_every_move_of_the_standard_proposal_is_geometry_or_appearance():
    class Ridge:
        exact = True
    solver = SHSolver(lambda q, n, rng: None)
    names = {leaf.name for leaf in leaves(standard_proposal(lambda name: (lambda q: (0.0, 0.0)), solver, True, True,
                                                            "blendshapes", False, Ridge()))}
    assert APPEARANCE_MOVES <= names
    geometry = {n for n in names if moves_geometry(n)}
    assert geometry == {"shape", "expression", "distance", "focal-length", "rotation-yaw", "rotation-pitch",
                        "rotation-roll", "translation"}, geometry
    assert moves_geometry("identity:shape") and not moves_geometry("identity:color")


def test_the_chain_divides_a_term_by_the_temperature_its_move_is_given():
    """Two moves from 0 to 1 with a term of −10 there: at temperature 1 never accepted (e⁻¹⁰), at
    1e6 almost always — each move by its own temperature."""
    class Move:
        def __init__(self, name):
            self.name = name

        def propose(self, state, rng):
            return 1.0, 0.0, self.name

    term = (lambda x: -10.0 * x, lambda name: 1e6 if name == "shape" else 1.0)
    rng = np.random.default_rng(0)
    accepted = {"shape": 0, "light": 0}
    for _ in range(200):
        for name in ("shape", "light"):
            step = next(mh_chain(0.0, (0.0,), [term], Move(name), 1, 0, rng))
            accepted[name] += step[2]
    assert accepted["shape"] > 190 and accepted["light"] == 0, accepted


@pytest.fixture(scope="module")
def face(fake_ao):
    from momo_prt.core.synthetic import synthesize
    return synthesize("low", 0, fake_ao).face.truncate(10, 10, 0).neutral()


def _target(face, seed, occluded=False):
    """A target the model renders (noise σ 0.01, 8 bits), or the same with a dark band painted
    over the eyes and a bright streak down the cheek — what no colour model explains."""
    from momo_prt.core.uncertainty.posterior import calibration_targets
    img, lms, truth = calibration_targets(face, 1, seed)[0]
    rng = np.random.default_rng(seed)
    img = img.copy()
    img[..., :3] = np.clip(img[..., :3] + rng.normal(0, 0.01, img[..., :3].shape), 0, 1)
    if occluded:
        ys = {l.name: l.point[1] for l in lms}
        xs = {l.name: l.point[0] for l in lms}
        eye_y = int(round(np.mean([ys[n] for n in ys if "eye" in n])))
        img[eye_y - 6:eye_y + 6, 20:108, :3] = 0.05                              # dark glasses
        cx = int(round(np.mean(list(xs.values()))))
        img[eye_y + 10:eye_y + 40, cx + 12:cx + 18, :3] = 0.95                   # a highlight
    return np.round(img * 255) / 255, lms, truth


def _fit(face, target, **options):
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.fitting.running.run import FitRun
    img, lms, _ = target
    o = FitOptions(**{"iterations": 400, "landmark_iterations": 100, "n_shape": 10, "n_color": 10,
                      "n_expression": 0, "seed": 3, "mode_finder": False, **options})
    run = FitRun(FitSetup(face, img, lms, o), trace=True)
    run.run()
    return run


def test_on_a_face_the_model_explains_the_fit_is_the_references_draw_for_draw(face):
    target = _target(face, 21)
    on, off = _fit(face, target), _fit(face, target, image_evidence=False)
    assert on.result.image_temperature == 1.0
    assert on.rows == off.rows and on.best == off.best


def test_what_the_model_cannot_render_tempers_the_geometrys_moves_alone(face):
    """Glasses and a highlight painted on the target: the residual is beyond σ over much of the
    face (the fit bends around them), so T > 1; the geometry's moves, judged by the tempered image
    term, are accepted more often than with every pixel independent. Measured on targets 21–25:
    T 432, 315, 526, 94, 46; the geometry's acceptance 0.45 / 0.24, 0.50 / 0.32, 0.41 / 0.34,
    0.46 / 0.31, 0.29 / 0.30 (on / off: it rises with T). On faces like these neither way is
    nearer the truth's shape (median 2.9 against 2.4 mm over the five: the painting pulls less,
    the image's true evidence too) — on real photos it is (docs/results.md)."""
    target = _target(face, 21, occluded=True)
    on, off = _fit(face, target), _fit(face, target, image_evidence=False)
    assert on.result.image_temperature > 10.0 and off.result.image_temperature == 1.0
    rate = lambda run, names: (sum(run.result.acceptance[n][0] for n in names)                   # noqa: E731
                               / sum(run.result.acceptance[n][1] for n in names))
    geometry = ["shape", "rotation-yaw", "rotation-pitch", "distance"]
    assert rate(on, geometry) > 1.4 * rate(off, geometry), (rate(on, geometry), rate(off, geometry))
    assert on.summary()["image_temperature"] == round(on.result.image_temperature, 1)
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.fitting.running.progress import fit_progress
    steps = fit_progress(FitSetup(face, target[0], target[1], FitOptions(
        iterations=400, landmark_iterations=100, n_shape=10, n_color=10, n_expression=0, seed=3, mode_finder=False)))
    try:
        while True:
            next(steps)
    except StopIteration as end:          # what the operator and the worker show (the Fit panel's "Last fit")
        assert end.value["image_temperature"] == on.result.image_temperature


def test_the_mode_finders_system_at_a_temperature_is_the_chains_objective(face):
    """At T the least squares are J's: the pixels' rows and the colour's prior rows scaled by 1/√T,
    the landmarks' and the shape's prior rows as they are, and the objective the steps must raise
    J itself (:class:`core.fitting.pipeline.fitter.Objective`); at T = 1 the log posterior."""
    from momo_prt.core.fitting.mode.jacobian import blocks_for
    from momo_prt.core.fitting.pipeline.fitter import Objective
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.photos import problem_of
    from momo_prt.core.fitting.problem.setup import FitSetup
    img, lms, truth = _target(face, 21, occluded=True)
    o = FitOptions(iterations=0, n_shape=10, n_color=10, n_expression=0, mode_finder=True)
    problem = problem_of(FitSetup(face, img, lms, o))
    q = truth.with_momo(truth.momo.copy_with(shape=tuple(0.5 * np.asarray(truth.momo.shape)),
                                             color=tuple(0.5 * np.asarray(truth.momo.color))))
    T = 37.0
    cold, hot = problem.least_squares(), problem.least_squares(T)
    blocks = blocks_for(cold.renderer, q, True, True)
    (_, parts1), (_, partsT) = cold.parts(q, blocks), hot.parts(q, blocks)
    assert len(parts1) == len(partsT)
    np.testing.assert_allclose(partsT[0][0], parts1[0][0] / math.sqrt(T), rtol=1e-12)       # the pixels
    np.testing.assert_allclose(partsT[0][1], parts1[0][1] / math.sqrt(T), rtol=1e-12)
    np.testing.assert_array_equal(partsT[1][0], parts1[1][0])                               # the landmarks
    prior1, priorT = parts1[-1][0], partsT[-1][0]
    n_shape = blocks.n_shape + blocks.n_expression
    np.testing.assert_array_equal(priorT[:n_shape], prior1[:n_shape])
    np.testing.assert_allclose(priorT[n_shape:], prior1[n_shape:] / math.sqrt(T), rtol=1e-12)
    vals = cold.values(q)
    assert cold.objective(q, vals) == sum(vals)
    assert hot.objective(q, vals) == pytest.approx(Objective(problem, T)(q, vals), rel=1e-12)
    assert hot.objective(q, vals) != pytest.approx(sum(vals), rel=1e-3)


def test_the_mode_finder_at_the_image_temperature_keeps_the_shape_the_landmarks_give(face):
    """Glasses and a highlight painted on: the mode finder on the log posterior bends the shape to
    explain them; on J (T estimated at its start: 430 on this target) the exact landmarks hold it.
    Measured (mean |coefficient − truth's| over the 10 shape coefficients, targets 21–25, mode finder
    and no chain): 2.15 / 1.14, 1.88 / 1.22, 1.94 / 1.05, 2.45 / 1.23, 2.22 / 2.02 (off / on). On a
    face the model explains T is 1: the mode finder's fit the same step for step."""
    truth = _target(face, 21, occluded=True)[2]
    err = lambda run: float(np.abs(np.subtract(run.result.best.momo.shape, truth.momo.shape)).mean())   # noqa: E731
    target = _target(face, 21, occluded=True)
    on = _fit(face, target, mode_finder=True, iterations=0, mode_finder_sharpen=False)
    off = _fit(face, target, mode_finder=True, iterations=0, mode_finder_sharpen=False, image_evidence=False)
    assert err(on) < 0.7 * err(off), (err(on), err(off))
    clean = _target(face, 22)
    on = _fit(face, clean, mode_finder=True, iterations=100)
    off = _fit(face, clean, mode_finder=True, iterations=100, image_evidence=False)
    assert on.result.image_temperature == 1.0
    assert on.rows == off.rows and on.best == off.best
