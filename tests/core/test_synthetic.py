"""The built-in synthetic face: sizes, determinism, model statistics, anatomy, landmarks."""
import numpy as np
import pytest

from momo_prt.core import synthetic
from momo_prt.core.model.mesh import face_normals, vertex_normals
from momo_prt.core.files.model_io import read_model


@pytest.fixture(scope="module")
def medium(fake_ao):
    return synthetic.synthesize("medium", 0, fake_ao)


@pytest.mark.parametrize("level,lo,hi", [("low", 1300, 1700), ("medium", 5500, 6500), ("high", 22000, 26000),
                                        ("bfm-sized", 52000, 54000)])
def test_levels_have_the_stated_sizes(level, lo, hi):
    theta, phi, tris, (n_p, n_t) = synthetic.grid(level)
    assert lo <= len(theta) <= hi
    assert tris.shape == (2 * (n_p - 1) * (n_t - 1), 3)
    assert tris.min() == 0 and tris.max() == len(theta) - 1


def test_deterministic_for_a_seed_and_seed_matters(fake_ao):
    a = synthetic.synthesize("low", 3, fake_ao)
    b = synthetic.synthesize("low", 3, fake_ao)
    c = synthetic.synthesize("low", 4, fake_ao)
    np.testing.assert_array_equal(a.face.shape.basis, b.face.shape.basis)
    np.testing.assert_array_equal(a.face.color.mean, b.face.color.mean)
    assert not np.allclose(a.face.color.basis, c.face.color.basis)


def test_requires_a_ray_caster():
    with pytest.raises(Exception, match="ambient_occlusion"):
        synthetic.synthesize("low", 0, None)


def test_mesh_faces_plus_z_with_outward_ccw_triangles(medium):
    m = medium.deluminated
    fn = face_normals(m.points, m.triangles)
    centroids = m.points[m.triangles].mean(1)
    outward = centroids - np.array([0.0, 0.0, 0.0])
    assert np.mean(np.sum(fn * outward, 1) > 0) > 0.97       # closed-ish mask, outward normals
    tip = m.points[m.landmarks["center.nose.tip"].vertex]
    assert tip[2] == pytest.approx(m.points[:, 2].max(), abs=3.0)  # nose tip is the front-most point
    assert 100 < tip[2] < 135


def test_shape_model_statistics(medium):
    s = medium.face.shape
    assert s.rank >= 50
    U = np.asarray(s.basis)
    np.testing.assert_allclose(U.T @ U, np.eye(s.rank), atol=1e-9)
    assert np.all(np.diff(s.variance) <= 0) and s.variance[-1] > 0
    rms_first = np.sqrt(s.variance[0] / medium.face.n_vertices)   # per-vertex RMS of 1σ of mode 1
    assert 1.0 < rms_first < 8.0


def test_color_model_statistics_and_range(medium):
    c = medium.deluminated.color
    assert c.rank >= 30
    U = np.asarray(c.basis)
    np.testing.assert_allclose(U.T @ U, np.eye(c.rank), atol=1e-9)
    assert np.all(np.diff(c.variance) <= 0)
    for k in range(c.rank):
        for sign in (-3.0, 3.0):
            x = c.mean + sign * c.std[k] * U[:, k]
            assert 0.0 <= x.min() and x.max() <= 1.0, (k, sign)
    rng = np.random.default_rng(0)
    samples = [medium.deluminated.colors(np.clip(rng.standard_normal(c.rank), -3, 3)) for _ in range(20)]
    assert np.mean([(s >= 0).all() and (s <= 1).all() for s in samples]) >= 0.9


def test_shape_modes_are_smooth_and_face_like(medium):
    m = medium.deluminated
    n = vertex_normals(m.points, m.triangles)
    for k in range(5):
        d = (m.shape_points(np.eye(m.shape.rank)[k] * 2.0) - m.points)
        assert np.abs(d).max() < 40.0
        # neighbouring vertices move together: edge differences are small against the motion
        e = m.triangles[:, :2]
        assert np.linalg.norm(d[e[:, 0]] - d[e[:, 1]], axis=1).mean() < 0.3 * np.linalg.norm(d, axis=1).mean()
    assert np.isfinite(n).all()


def test_concavities_where_shadows_form(medium):
    m = medium.deluminated
    P, L = m.points, m.landmarks
    pupil, brow = P[L["left.eye.pupil.center"].vertex], P[L["left.eyebrow.bend.lower"].vertex]
    assert brow[2] - pupil[2] > 4.0                           # eye sits under a brow ridge
    tip, sub = P[L["center.nose.tip"].vertex], P[L["center.nose.attachement_to_philtrum"].vertex]
    assert tip[2] - sub[2] > 15.0                             # nose overhangs the philtrum
    n = vertex_normals(P, m.triangles)
    below_tip = (np.abs(P[:, 0]) < 4) & (P[:, 1] < tip[1]) & (P[:, 1] > sub[1])
    assert n[below_tip, 1].min() < -0.6                       # an underside facing down
    chin = P[L["center.chin.tip"].vertex]
    under_chin = (np.abs(P[:, 0]) < 10) & (P[:, 1] < chin[1] - 8)
    assert n[under_chin, 1].min() < -0.5                      # under the chin


def test_landmarks_bfm_names_subject_left_is_plus_x(medium):
    L = medium.face.landmarks
    assert len(L) >= 20
    for name in ("right.eye.corner_outer", "left.eye.corner_outer", "right.lips.corner", "left.lips.corner",
                 "center.nose.tip", "center.chin.tip", "left.nose.wing.tip", "center.lips.upper.outer"):
        assert name in L
    P = medium.face.points
    assert P[L["left.eye.corner_outer"].vertex][0] > 30 > -30 > P[L["right.eye.corner_outer"].vertex][0]
    assert len({lm.vertex for lm in L.values()}) == len(L)
    for lm in L.values():
        np.testing.assert_allclose(P[lm.vertex], lm.point, atol=1e-4)


def test_face_colours_carry_ambient_occlusion(medium):
    np.testing.assert_allclose(medium.face.color.mean,
                               medium.deluminated.color.mean * np.repeat(medium.ambient, 3), rtol=1e-12)
    # same span scaled by AO: projecting AO ⊙ (albedo modes) onto the new basis loses nothing
    a = np.repeat(medium.ambient, 3)[:, None]
    src = a * np.asarray(medium.deluminated.color.basis) * medium.deluminated.color.std
    U = np.asarray(medium.face.color.basis)
    np.testing.assert_allclose(U @ (U.T @ src), src, atol=1e-9)
    assert medium.face.shape is medium.deluminated.shape


def test_write_synthetic_round_trip(tmp_path, fake_ao):
    paths = synthetic.write_synthetic(tmp_path, "low", 1, fake_ao)
    face, delum = read_model(paths["face"]), read_model(paths["deluminated"])
    ref = synthetic.synthesize("low", 1, fake_ao)
    np.testing.assert_allclose(face.color.mean, ref.face.color.mean, atol=1e-6)
    np.testing.assert_allclose(delum.shape.basis, ref.deluminated.shape.basis, atol=1e-6)
    assert face.landmarks.keys() == ref.face.landmarks.keys()
    for lm in face.landmarks.values():
        assert lm.vertex == ref.face.landmarks[lm.name].vertex
