"""Dense landmarks: the detector's face mesh on a model (core/detection/correspondence.py), its
points named in a photo's detection, stored in the model file, and fitted with their own σ.

Needs the detector's model files (``./run test`` fetches them; outside it the tests skip with
that reason)."""
from __future__ import annotations

import numpy as np
import pytest

from momo_prt.core.detection import correspondence, detector, models
from momo_prt.core.detection.bfm_names import MESH_TO_BFM, PUPIL
from momo_prt.core.model.mesh_names import CONTOUR, FACE_OVAL, is_contour, is_dense, mesh_index, mesh_name
from momo_prt.core.files.model_io import read_model, write_model
from momo_prt.core.fitting.mode.photo_system import PhotoSystem
from momo_prt.core.fitting.mode.jacobian import blocks_for
from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.fitting.problem.terms import PhotoTerms
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer
from momo_prt.core.synthetic import synthesize


@pytest.fixture(scope="module")
def dense_face(require, fake_ao):
    require(models.unavailable_reason() is None, str(models.unavailable_reason()))
    face = synthesize("low", 0, fake_ao).deluminated
    c = correspondence.build(face, detector.mesh_and_facing)
    return correspondence.with_dense_landmarks(face, c), c


def test_names_of_the_mesh_points():
    assert mesh_name(7) == "mediapipe.007" and mesh_index("mediapipe.007") == 7
    assert mesh_index("center.nose.tip") is None and not is_dense("mediapipe.x") and is_dense("mediapipe.467")
    assert len(set(FACE_OVAL)) == 36


def test_the_correspondence_covers_the_face_and_agrees_with_the_named_landmarks(dense_face):
    """Most interior mesh points land on the built-in face, none of the outline's; the mesh points
    that stand for named landmarks land near the face's own named landmarks (eyes, lips, nose: a
    few mm on the low mesh, whose edges are about 5 mm; the definitions differ a little)."""
    face, c = dense_face
    assert len(c.vertices) >= 400
    assert not set(c.vertices) & set(FACE_OVAL)
    assert max(c.spread.values()) < 0.02 * np.ptp(face.points[:, 1]) + 1e-9
    P = face.points
    near = []
    for name, index in MESH_TO_BFM.items():
        if index == PUPIL or index not in c.vertices or name not in face.landmarks or "eyebrow" in name:
            continue
        near.append(np.linalg.norm(P[c.vertices[index]] - P[face.landmarks[name].vertex]))
    assert len(near) >= 15
    assert np.median(near) < 6.0 and max(near) < 15.0, sorted(np.round(near, 1))     # the low mesh: ~5 mm edges


def test_a_rendering_is_detected_where_the_correspondence_puts_the_points(dense_face):
    """The model rendered turned (yaw 0.2, not a view the correspondence was made from): the
    detected dense points lie within a few pixels of the projected correspondences — the same
    points, found again."""
    face, _ = dense_face
    r = MoMoRenderer(face)
    p = correspondence.view(face, 0.2)
    img = r.render(p)
    rgb = np.where(img[..., 3:] > 0, img[..., :3], 0.5)
    found = detector.detect(rgb, names=set(face.landmarks))
    dense = [l for l in found.landmarks if is_dense(l.name) and l.visible]
    assert len(dense) >= 350
    oval = [mesh_index(l.name) for l in found.landmarks if is_dense(l.name) and mesh_index(l.name) in FACE_OVAL]
    assert sorted(oval) == sorted(CONTOUR)          # the outline's sliding part only, always visible
    assert all(l.visible for l in found.landmarks if is_contour(l.name))
    dense = [l for l in dense if not is_contour(l.name)]
    _, win = r.landmark_window(p, [l.name for l in dense])
    err = np.linalg.norm(win[:, :2] - np.array([[l.x, l.y] for l in dense]), axis=1)
    size = np.ptp(win[:, 1])
    assert np.median(err) < 0.025 * size, (np.median(err), size)      # a random vertex: ~25 %


def test_dense_landmarks_are_kept_by_the_model_file(dense_face, tmp_path):
    face, c = dense_face
    write_model(face, tmp_path / "m.h5")
    back = read_model(tmp_path / "m.h5")
    dense = {k: v.vertex for k, v in back.landmarks.items() if is_dense(k)}
    assert dense == {mesh_name(i): v for i, v in {**c.vertices, **c.contour}.items()}
    assert len(c.contour) == len(CONTOUR) and not set(c.contour) & set(c.vertices)


def test_the_fit_weighs_dense_points_with_their_own_sigma(dense_face):
    """Named landmarks at ``lm_sdev``, dense ones at ``dense_lm_sdev``: the landmark term is the sum
    of each point's 2D Gaussian at its σ (brute force), and the mode finder's landmark rows are
    the residuals over the same σ."""
    face, _ = dense_face
    model = face.truncate(5, 5, 0).neutral()
    truth = RenderParameter.default_square().with_image_size(ImageSize(128, 128)).with_pose(
        Pose(1.0, (0, 0, -1000), yaw=0.2)).with_environment_map(SphericalHarmonicsLight.frontal().with_number_of_bands(2))
    r = MoMoRenderer(model)
    img = r.render(truth)
    lms = r.render_landmarks(truth)
    o = FitOptions(n_shape=5, n_color=5, n_expression=0, lm_sdev=2.0, dense_lm_sdev=5.0)
    setup = FitSetup(model, img, lms, o)
    names = setup.landmark_data[0]
    sd = setup.landmark_sdevs
    assert sd.shape == (len(names),)
    assert set(sd[[is_dense(n) for n in names]]) == {5.0} and set(sd[[not is_dense(n) for n in names]]) == {2.0}
    terms = PhotoTerms(setup)
    q = truth.with_pose(Pose(1.0, (3, -2, -1000), yaw=0.25)).with_momo(MoMoInstance((0.0,) * 5, (0.0,) * 5))
    assert not any(is_contour(n) for n in names) and len(terms.contour) == len(CONTOUR)   # the outline slides
    d = terms.lm_model.window(q) - terms.target_xy
    brute = sum(-np.log(2 * np.pi) - 2 * np.log(s) - 0.5 * (e @ e) / s ** 2 for e, s in zip(d, sd))
    r = terms.contour.residuals(q)
    brute += sum(-0.5 * np.log(2 * np.pi) - np.log(5.0) - 0.5 * (e / 5.0) ** 2 for e in r)   # 1D, at the dense σ
    assert terms.log_lm(q) == pytest.approx(brute, rel=1e-12)
    system = PhotoSystem(terms)
    _, parts = system.parts(q, blocks_for(setup.renderer, q))
    np.testing.assert_allclose(parts[1][0], (d / sd[:, None]).ravel(), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(parts[2][0], r / 5.0, rtol=1e-9, atol=1e-9)


def test_without_dense_points_the_sigma_is_the_one_float(fake_ao):
    """A model without the correspondence keeps one σ (a float: the fit's arithmetic unchanged)."""
    face = synthesize("low", 0, fake_ao).deluminated.truncate(5, 5, 0).neutral()
    p = RenderParameter.default_square().with_image_size(ImageSize(64, 64)).with_pose(Pose(1.0, (0, 0, -1000)))
    r = MoMoRenderer(face)
    setup = FitSetup(face, r.render(p), r.render_landmarks(p), FitOptions(n_shape=5, n_color=5, n_expression=0))
    assert isinstance(setup.landmark_sdevs, float) and setup.landmark_sdevs == 2.0


THREADS = r"""
import hashlib, json, runpy, sys
runpy.run_path(sys.argv[1] + "/cli.py")["load_package"]()
from momo_prt.core.files.model_io import read_model
from momo_prt.core.files.params_io import to_json
from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.fitting.running.run import FitRun
from momo_prt.core.synthetic import photo_target
face = read_model(sys.argv[2])
img, lms, _ = photo_target(face, 160, 10)
run = FitRun(FitSetup(face, img, lms, FitOptions(iterations=60, landmark_iterations=60, n_shape=10, n_color=10,
                                                           mode_finder_iterations=6)))
run.run()
print(len(lms), hashlib.sha256(json.dumps(to_json(run.best), sort_keys=True).encode()).hexdigest())
"""


def test_a_fit_with_hundreds_of_landmarks_is_the_same_whatever_the_blas_threads(dense_face, repo, tmp_path):
    """The same fit with one BLAS thread and with two — as Blender's UI and its worker run it — bit
    for bit: the bounded landmark least squares take the named points (threaded LAPACK's rounding
    depends on the thread count once hundreds of points are in it; the dense ones join from the
    landmark chain on) and the sampler's landmark conditional sums by einsum."""
    import os
    import subprocess
    import sys
    face, _ = dense_face
    write_model(face, tmp_path / "dense.h5")
    script = tmp_path / "threads.py"
    script.write_text(THREADS)
    out = []
    for threads in ("1", "2"):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads}
        r = subprocess.run([sys.executable, str(script), str(repo), str(tmp_path / "dense.h5")], capture_output=True,
                           text=True, env=env, timeout=600)
        assert r.returncode == 0, r.stderr
        out.append(r.stdout.split())
    assert int(out[0][0]) > 400 and out[0] == out[1]
