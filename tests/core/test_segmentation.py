"""What no model explains: the face / non-face segmentation (loopy BP against brute force, an
occluder found, the weighted image term, light and mode finder), and a fit with it — the occluder
left out, the segmentation written with the fit."""
from __future__ import annotations

import itertools
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from momo_prt.core.experiments.occluders import OCCLUDERS
from momo_prt.core.fitting.mode.photo_system import PhotoSystem
from momo_prt.core.fitting.problem import segmentation as S
from momo_prt.core.fitting.problem.evaluators import ImageEvaluator
from momo_prt.core.fitting.problem.light_solver import solve_light
from momo_prt.core.fitting.problem.metrics import ground_truth_errors
from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.fitting.problem.terms import PhotoTerms
from momo_prt.core.fitting.running.run import FitRun
from momo_prt.core.render.renderer import MoMoRenderer
from momo_prt.core.synthetic import synthesize
from momo_prt.core.uncertainty.posterior import calibration_targets


@pytest.fixture(scope="module")
def face(fake_ao):
    return synthesize("low", 0, fake_ao).face.truncate(10, 10, 0).neutral()


@pytest.fixture(scope="module")
def target(face):
    """A face (128², yaw within ±0.6) over a textured background, its exact landmarks and truth."""
    img, lms, truth = calibration_targets(face, 1, 3)[0]
    rng = np.random.default_rng(0)
    mask = img[..., 3] > 0
    r = MoMoRenderer(face).render(truth)
    img = img.copy()
    bg = 0.25 + 0.5 * rng.random((16, 16, 3)).repeat(8, 0).repeat(8, 1)
    img[..., :3] = np.where((r[..., 3] > 0)[..., None], r[..., :3], bg)
    img[..., 3] = 1.0
    del mask
    return img, lms, truth


def brute_force_marginals(h, s):
    """P(face) of each node of a small binary Potts field (local log-odds ``h`` (H, W), agreement
    probability ``s``) by summing over every labelling."""
    H, W = h.shape
    n = H * W
    p = np.zeros(n)
    total = 0.0
    for z in itertools.product((0, 1), repeat=n):
        z = np.array(z).reshape(H, W)
        log = (h * z).sum()
        agree = (z[:, 1:] == z[:, :-1]).sum() + (z[1:] == z[:-1]).sum()
        pairs = z[:, 1:].size + z[1:].size
        log += agree * math.log(s) + (pairs - agree) * math.log(1 - s)
        w = math.exp(log)
        total += w
        p += w * z.ravel()
    return (p / total).reshape(H, W)


@pytest.mark.parametrize("shape", [(1, 7), (7, 1)])
def test_belief_propagation_is_exact_on_a_chain(shape, monkeypatch):
    """On a tree (one row, one column) sum-product BP gives the exact marginals: checked against
    the sum over all 2⁷ labellings, in both directions of the grid."""
    monkeypatch.setattr(S, "SWEEPS", 60)
    h = np.random.default_rng(1).normal(0, 2, shape)
    np.testing.assert_allclose(S._loopy_bp(h), brute_force_marginals(h, S.SMOOTHNESS), atol=1e-6)


def test_belief_propagation_on_a_loopy_grid_is_near_the_marginals():
    """On a 3×3 grid (loops) the beliefs are an approximation: within 0.1 of the exact marginals,
    and each label agrees where the exact one is clear (|p − ½| > 0.2)."""
    h = np.random.default_rng(2).normal(0, 1.5, (3, 3))
    exact = brute_force_marginals(h, S.SMOOTHNESS)
    bp = S._loopy_bp(h)
    assert np.abs(bp - exact).max() < 0.1
    clear = np.abs(exact - 0.5) > 0.2
    assert ((bp > 0.5) == (exact > 0.5))[clear].all()


def occluded(target, name):
    img, lms, truth = target
    return OCCLUDERS[name](img, {lm.name: lm.point[:2] for lm in lms})


@pytest.mark.parametrize("name", ["glasses", "hair"])
def test_an_occluder_is_labelled_non_face_and_the_face_face(face, target, name):
    """At the true state, the painted occluder's pixels inside the face are labelled non-face (most
    of them), the rest of the face is face; the image term's weights are P(face) inside the
    rendered face and 1 outside it."""
    img, lms, truth = target
    painted = occluded(target, name)
    covered = (np.abs(painted - img)[..., :3].sum(2) > 0.3)
    r = MoMoRenderer(face)
    pixels, rgb = r.face_pixels(truth)
    xy = np.array([lm.point[:2] for lm in lms])
    seg = S.segment(painted, pixels, rgb, 0.043, xy, landmark_names=[lm.name for lm in lms])
    inside = seg.region & covered
    assert inside.sum() > 20
    assert (seg.face_probability[inside] < 0.5).mean() > 0.7
    clean_face = seg.region & ~covered
    assert (seg.face_probability[clean_face] > 0.5).mean() > 0.95
    w = seg.weights.reshape(seg.shape)
    np.testing.assert_array_equal(w[~seg.region], 1.0)
    np.testing.assert_array_equal(w[seg.region], seg.face_probability[seg.region])
    assert 0.0 < seg.occluded_fraction < 0.5


def test_the_mouth_is_face_whatever_its_colour(face, target):
    """Teeth and lips are no skin: the mouth's landmark hull stays face even painted white."""
    img, lms, truth = target
    at = {lm.name: np.array(lm.point[:2]) for lm in lms}
    H, W = img.shape[:2]
    mouth = S.feature_regions(list(at), np.array(list(at.values())), W, H).reshape(H, W)
    assert mouth.sum() > 5
    painted = img.copy()
    painted[mouth, :3] = 0.97
    r = MoMoRenderer(face)
    pixels, rgb = r.face_pixels(truth)
    seg = S.segment(painted, pixels, rgb, 0.043, np.array(list(at.values())), landmark_names=list(at))
    assert (seg.face_probability[mouth] == 1.0).all()
    assert S.feature_regions([], None, W, H).sum() == 0


def test_the_weighted_image_term_is_the_weighted_sum_by_brute_force(face, target):
    """Σ w·(fg − bg) over the rendered pixels, summed here pixel by pixel; all weights 1 is the
    unweighted term exactly."""
    img, lms, truth = target
    r = MoMoRenderer(face)
    pixels, rgb = r.face_pixels(truth)
    plain = ImageEvaluator(img)
    H, W = img.shape[:2]
    w = np.random.default_rng(4).random(H * W)
    weighted = ImageEvaluator(img, weights=w)
    assert ImageEvaluator(img, weights=np.ones(H * W)).log_value_fragments(pixels, rgb) == pytest.approx(
        plain.log_value_fragments(pixels, rgb), rel=1e-12)
    d = rgb - plain.target[pixels].T
    fg = plain.norm - 0.5 * (d * d).sum(0) / plain.sigma ** 2
    expected = sum(w[i] * (fg[k] - plain.background[i]) for k, i in enumerate(pixels))
    assert weighted.log_value_fragments(pixels, rgb) == pytest.approx(expected, rel=1e-10)
    assert weighted.log_value(r.render(truth)) == pytest.approx(expected, rel=1e-9)
    with pytest.raises(ValueError, match="weights"):
        ImageEvaluator(img, weights=np.ones(7))


def test_the_light_solver_leaves_out_what_the_segmentation_calls_non_face(face, target):
    """The true light from a target with dark glasses painted on: with the weights of a
    segmentation that marks them (0 there) the solver finds the clean target's light; without,
    it is pulled darker."""
    img, lms, truth = target
    painted = occluded(target, "glasses")
    r = MoMoRenderer(face)
    H, W = img.shape[:2]
    covered = (np.abs(painted - img)[..., :3].sum(2) > 1e-6).reshape(-1)
    true = solve_light(r, truth, img).array
    free = solve_light(r, truth, painted).array
    weighted = solve_light(r, truth, painted, weights=np.where(covered, 0.0, 1.0)).array
    np.testing.assert_allclose(weighted, true, atol=1e-6)        # the same pixels as clean, minus the glasses
    assert np.abs(free - true).max() > 10 * np.abs(weighted - true).max()


def test_the_mode_finder_sees_only_the_weighted_pixels(face, target):
    """The mode finder's pixel residuals are √w times the plain ones: zero where w = 0."""
    img, lms, truth = target
    setup = FitSetup(face, img, lms, FitOptions(n_shape=10, n_color=10, n_expression=0))
    plain = PhotoTerms(setup)
    H, W = img.shape[:2]
    w = np.random.default_rng(5).random(H * W)
    w[: H * W // 2] = 0.0
    seg = S.Segmentation(w.reshape(H, W), np.ones((H, W), bool))
    weighted = plain.with_segmentation(seg)
    q = setup.initial_parameters
    blocks = PhotoSystem(plain).blocks(q)
    lin, parts = PhotoSystem(plain).parts(q, blocks)
    _, parts_w = PhotoSystem(weighted).parts(q, blocks)
    r0, r1 = parts[0][0].reshape(3, -1), parts_w[0][0].reshape(3, -1)
    np.testing.assert_allclose(r1, r0 * np.sqrt(w[lin.pixels]), rtol=1e-9, atol=1e-12)
    assert weighted.sharpened(0.01).segmentation is seg           # sharpening keeps it


def fit(face, img, lms, segmentation, iterations=1500, **kw):
    o = FitOptions(iterations=iterations, landmark_iterations=300, n_shape=10, n_color=10, n_expression=0,
                   mode_finder=False, segmentation=segmentation, **kw)
    setup = FitSetup(face, img, lms, o)
    run = FitRun(setup)
    run.run()
    return setup, run


@pytest.mark.slow
def test_a_fit_with_the_segmentation_is_not_pulled_by_dark_glasses(face, target):
    """Dark glasses on the target: the fit with the segmentation ends nearer the true shape than
    the fit without (same seed), labels most of the glasses' pixels non-face, and its result
    carries the segmentation; without the option there is none."""
    img, lms, truth = target
    painted = occluded(target, "glasses")
    errors = {}
    for seg in (False, True):
        setup, run = fit(face, painted, lms, seg)
        errors[seg] = ground_truth_errors(setup.renderer, run.best, truth, painted)["avgShapeError"]
        if seg:
            assert len(run.result.segmentations) == 1
            s = run.result.segmentations[0]
            covered = (np.abs(painted - img)[..., :3].sum(2) > 0.3) & s.region
            assert (s.face_probability[covered] < 0.5).mean() > 0.6
        else:
            assert run.result.segmentations == []
    assert errors[True] < errors[False], errors


@pytest.mark.slow
def test_the_segmentation_is_written_with_the_fit(face, target, tmp_path):
    """``segmentation.png`` (P(face) as grey) beside the fit's files and its occluded share in
    summary.json; several photos: one per photo folder."""
    from PIL import Image
    img, lms, truth = target
    painted = occluded(target, "hand")
    setup, run = fit(face, painted, lms, True, iterations=200)

    def write_png(path, rgba):
        Image.fromarray((np.clip(rgba, 0, 1) * 255).round().astype(np.uint8)).save(path)
    run.write(str(tmp_path / "one"), write_png)
    seg = np.asarray(Image.open(tmp_path / "one" / "segmentation.png"), np.float64) / 255
    assert seg.shape[:2] == painted.shape[:2]
    np.testing.assert_allclose(seg[..., 0], run.result.segmentations[0].face_probability, atol=0.5 / 255 + 1e-9)
    summary = json.loads((tmp_path / "one" / "summary.json").read_text())
    assert summary["occluded_fraction"] == pytest.approx(run.result.segmentations[0].occluded_fraction)
    assert 0.0 < summary["occluded_fraction"] < 0.5
    o = replace(setup.options, iterations=100, landmark_iterations=50)
    two = [FitSetup(face, painted, lms, o), FitSetup(face, img, lms, o)]
    run2 = FitRun(two)
    run2.run()
    assert len(run2.result.segmentations) == 2
    run2.write(str(tmp_path / "two"), write_png)
    for k in (1, 2):
        assert (tmp_path / "two" / f"photo_0{k}" / "segmentation.png").exists()
