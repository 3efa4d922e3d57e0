"""Large photos are fitted on a crop around the face; results map back to the whole photo."""
from __future__ import annotations

import numpy as np
import pytest

from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.fitting.running.run import run_fit
from momo_prt.core.files.landmarks import TLMSLandmark
from momo_prt.core.render.params import Pose, RenderParameter
from momo_prt.core.fitting.problem.photo_crop import PhotoCrop
from momo_prt.core.render.renderer import MoMoRenderer
from momo_prt.core.synthetic import synthesize


@pytest.fixture(scope="module")
def model(fake_ao):
    return synthesize("low", 0, fake_ao).face


def _photo_params(W=1200, H=900, distance=2500):
    """A face about a third of the photo's height, off centre, principal point off centre."""
    p = RenderParameter.default_square().fit_to_image_size(W, H).with_pose(
        Pose(1.0, (160, -80, -distance), yaw=0.3))
    return p.with_camera(p.camera.copy_with(principal_point=(0.05, -0.02)))


def test_parameters_round_trip_and_project_consistently(model):
    photo = _photo_params()
    crop = PhotoCrop(410.0, 170.0, 0.4, 200, 200, 1200, 900)
    there = crop.params_to_crop(photo)
    assert (there.image_size.width, there.image_size.height) == (200, 200)
    back = crop.params_to_photo(there)
    np.testing.assert_allclose(back.camera.sensor_size, photo.camera.sensor_size, rtol=1e-12)
    np.testing.assert_allclose(back.camera.principal_point, photo.camera.principal_point, atol=1e-12)
    assert back.pose == photo.pose and back.camera.focal_length == photo.camera.focal_length
    r = MoMoRenderer(model)
    in_photo = {l.name: np.array(l.point) for l in r.render_landmarks(photo)}
    in_crop = {l.name: np.array(l.point) for l in r.render_landmarks(there)}
    for name, p in in_crop.items():      # the crop's pixel (j, i) shows photo point (x0 + j/s, y0 + i/s)
        np.testing.assert_allclose(crop.to_photo(p), in_photo[name], atol=1e-6)


def test_the_crop_image_is_the_photo_resampled(model):
    photo = _photo_params(800, 600)
    r = MoMoRenderer(model)
    big = r.render(photo)
    lms = r.render_landmarks(photo)
    crop = PhotoCrop.around_landmarks([l.point for l in lms], 800, 600, 128)
    assert crop.width == crop.height == 128 and crop.scale < 1
    small = r.render(crop.params_to_crop(photo))
    resampled = crop.image(big)
    a, b = small[..., 3] > 0.5, resampled[..., 3] > 0.5
    assert (a & b).sum() / (a | b).sum() > 0.95          # the same face outline
    inner = a & b
    inner[1:-1, 1:-1] &= a[:-2, 1:-1] & a[2:, 1:-1] & a[1:-1, :-2] & a[1:-1, 2:]
    assert np.median(np.abs(small[inner, :3] - resampled[inner, :3])) < 0.02


def test_crop_stays_inside_the_photo_and_covers_the_landmarks():
    pts = np.array([[20.0, 30.0], [60.0, 35.0], [40.0, 90.0]])      # a face near the top-left corner
    crop = PhotoCrop.around_landmarks(pts, 1000, 800, 256)
    assert crop.x0 == 0.0 and crop.y0 == 0.0
    inside = crop.to_crop(pts)
    assert (inside >= 0).all() and (inside <= crop.width - 1).all()
    whole = PhotoCrop.whole(1000, 500, 200)
    assert (whole.width, whole.height) == (200, 100)


def test_fit_setup_crops_large_photos_only(model):
    r = MoMoRenderer(model)
    photo = _photo_params(1200, 900)
    img = r.render(photo)
    lms = r.render_landmarks(photo)
    opts = FitOptions(iterations=0, landmark_iterations=0)
    setup = FitSetup(model, img, lms, opts)
    assert setup.crop is not None and setup.size == (256, 256) and setup.photo_size == (1200, 900)
    back = setup.crop.landmarks_to_photo(setup.landmarks)
    np.testing.assert_allclose([l.point for l in back], [l.point for l in lms], atol=1e-9)
    assert setup.to_photo(setup.to_fitting_image(photo)).camera.sensor_size == pytest.approx(photo.camera.sensor_size)
    small = FitSetup(model, img[:200, :200], [TLMSLandmark("a", (3.0, 4.0))], opts)
    assert small.crop is None and small.to_photo(photo) is photo
    off = FitSetup(model, img, lms, FitOptions(iterations=0, fit_size=None))
    assert off.crop is None and off.size == (1200, 900)


def test_a_fit_of_a_large_photo_gives_parameters_for_the_whole_photo(model):
    """Truth rendered at 1600×1200: the fit runs on the 256² crop and its result, mapped back,
    puts the landmarks where the photo has them (error in photo px = crop error / scale)."""
    r = MoMoRenderer(model)
    truth = _photo_params(1600, 1200)
    img = r.render(truth)
    img[img[..., 3] == 0, :3] = 0.4
    img[..., 3] = 1
    lms = r.render_landmarks(truth)
    setup = FitSetup(model, img, lms, FitOptions(iterations=200, landmark_iterations=300, seed=1, mode_finder_iterations=5))
    best = run_fit(setup).best
    photo_best = setup.to_photo(best)
    assert (photo_best.image_size.width, photo_best.image_size.height) == (1600, 1200)
    want = {l.name: np.array(l.point) for l in lms}
    crop_err = np.mean([np.linalg.norm(np.array(l.point) - setup.crop.to_crop(want[l.name]))
                        for l in r.render_landmarks(best)])
    photo_err = np.mean([np.linalg.norm(np.array(l.point) - want[l.name]) for l in r.render_landmarks(photo_best)])
    assert photo_err == pytest.approx(crop_err / setup.crop.scale, rel=1e-6)
    assert crop_err < 3.0
