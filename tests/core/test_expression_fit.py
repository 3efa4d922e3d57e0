"""Expressions in the fit: targets of the built-in face with a known expression (smile +2σ,
jaw drop +1.5σ, brow raise +1σ) fitted with 5 expression components and without."""
from __future__ import annotations

import numpy as np
import pytest

from momo_prt.core.fitting.running.run import run_fit
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer
from momo_prt.core.synthetic import EXPRESSION_NAMES, synthesize

N = 10
TRUE_EXPRESSION = (2.0, 0.0, 1.5, 0.0, 1.0)        # smile, lip corners down, jaw drop, pucker, brow raise
SEEDS = (1, 2, 3)


@pytest.fixture(scope="module")
def face(fake_ao):
    return synthesize("low", 0, fake_ao).face


def _target(face, seed):
    rng = np.random.default_rng(seed)
    L = np.zeros((9, 3))
    L[0], L[1], L[3] = [1.0, 0.9, 0.8], [0.3, 0.25, 0.2], [-0.3, -0.25, -0.2]
    truth = RenderParameter.default_square().with_image_size(ImageSize(128, 128)).with_pose(
        Pose(1.0, (20, -10, -1000), yaw=0.3, pitch=-0.05)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance(tuple(rng.normal(0, 1, N)), tuple(rng.normal(0, 1, N)), TRUE_EXPRESSION))
    r = MoMoRenderer(face.truncate(N, N, len(TRUE_EXPRESSION)))
    img = r.render(truth)
    img[img[..., 3] == 0, :3] = 0.4
    img[..., 3] = 1.0
    return truth, img, r.render_landmarks(truth)


@pytest.fixture(scope="module")
def fits(face, in_two_processes):
    model = face.truncate(N, N, 8)

    def fits_of(seed):
        truth, img, lms = _target(face, seed)
        row = {}
        for k in (5, 0):
            opts = FitOptions(iterations=4000, landmark_iterations=500, n_shape=N, n_color=N, n_expression=k,
                              seed=seed, adapt_distance=False, with_focal_length=False)
            best = run_fit(FitSetup(face, img, lms, opts, None, RenderParameter.default_square().with_image_size(ImageSize(128, 128)))).best
            ident = model.shape_points(best.momo.shape, np.zeros(8))
            whole = model.shape_points(best.momo.shape, best.momo.expression or None)
            row[k] = {"expression": np.array(best.momo.expression),
                      "identity_error": float(np.linalg.norm(ident - model.shape_points(truth.momo.shape, np.zeros(8)),
                                                             axis=1).mean()),
                      "geometry_error": float(np.linalg.norm(whole - model.shape_points(truth.momo.shape,
                                                                                          TRUE_EXPRESSION),
                                                             axis=1).mean())}
        return row
    return in_two_processes(fits_of, list(SEEDS))


@pytest.mark.slow
@pytest.mark.lane_b      # CI's lanes evened out (testing.md): its fits take ≈ 200 s beside the other lane
def test_fitted_expressions_follow_the_truth_and_the_shape_error_drops(fits):
    """Medians over three seeds (measured here: correlation 0.94–0.97; mean vertex error of the
    whole geometry 0.15–0.60× and of the identity alone 0.27–1.00× the fit without expressions)."""
    corr = [np.corrcoef(r[5]["expression"], TRUE_EXPRESSION)[0, 1] for r in fits]
    ident = [r[5]["identity_error"] / r[0]["identity_error"] for r in fits]
    geom = [r[5]["geometry_error"] / r[0]["geometry_error"] for r in fits]
    print(f"\ncorrelation {np.round(corr, 3)}, identity error ratio {np.round(ident, 3)}, "
          f"geometry error ratio {np.round(geom, 3)}, errors with/without "
          f"{[(round(r[5]['geometry_error'], 2), round(r[0]['geometry_error'], 2)) for r in fits]}")
    assert np.median(corr) > 0.8, corr
    assert np.median(geom) < 0.8, geom
    assert np.median(ident) < 1.0, ident


def test_the_built_in_face_has_named_orthonormal_expression_modes(face):
    e = face.expression
    assert e.rank == len(EXPRESSION_NAMES) == 8
    B = np.asarray(e.basis, np.float64)
    np.testing.assert_allclose(B.T @ B, np.eye(8), atol=1e-10)
    assert np.all(e.mean == 0)
    # ±3σ moves the mouth region at most a few cm and the rest of the head hardly at all
    for k in range(8):
        d = (B[:, k] * e.std[k] * 3).reshape(-1, 3)
        assert 3.0 < np.linalg.norm(d, axis=1).max() < 25.0, (EXPRESSION_NAMES[k], np.linalg.norm(d, axis=1).max())


def test_a_model_without_expressions_ignores_the_option_with_a_note(scalismo_data):
    from momo_prt.core.files.landmarks import TLMSLandmark
    from momo_prt.core.files.model_io import read_model
    model = read_model(scalismo_data / "random-l4.h5")
    setup = FitSetup(model, np.zeros((32, 32, 4)), [TLMSLandmark("a", (1.0, 2.0))], FitOptions(n_expression=5))
    assert setup.n_expression == 0 and setup.work.expression is None
    assert setup.notes == ["the model has no expression model: 5 expression components asked for, none fitted"]
    assert setup.initial_parameters.momo.expression == ()
    assert FitSetup(model, np.zeros((32, 32, 4)), [], FitOptions(n_expression=0)).notes == []
