"""The face's outline as sliding points (core/render/outline.py, core/fitting/problem/contour.py):
MediaPipe's lower face oval on the model's silhouette where the frontal outline has turned out of
sight, on its frontal vertices where it is seen.

Needs the detector's model files for the built-in face's correspondence (``./run test`` fetches
them; outside it the tests skip with that reason)."""
from __future__ import annotations

import numpy as np
import pytest

from momo_prt.core.detection import correspondence, detector, models
from momo_prt.core.model.mesh_names import CONTOUR, is_contour, mesh_name
from momo_prt.core.fitting.problem.contour import ContourTerm
from momo_prt.core.fitting.problem.metrics import landmark_error, outline_error
from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.render import projection
from momo_prt.core.render.outline import OutlineCandidates, outline_normals, silhouette_window
from momo_prt.core.render.renderer import MoMoRenderer
from momo_prt.core.synthetic import synthesize


def test_the_normals_of_an_arc_point_away_from_its_centre():
    """Points on a circular arc (a U, as the jaw's outline): each interior point's normal is its
    radius (the chord between its neighbours is perpendicular to it), the ends' within the half
    step; a reversed order gives the same normals (outward is decided by the centroid)."""
    t = np.linspace(0.2, np.pi - 0.2, 15)
    xy = np.stack([50 + 30 * np.cos(t), 40 + 30 * np.sin(t)], 1)
    n = outline_normals(xy)
    radial = (xy - (50, 40)) / 30
    np.testing.assert_allclose(n[1:-1], radial[1:-1], atol=1e-12)
    assert np.all((n * radial).sum(1) > np.cos(np.diff(t)[0]) - 1e-12)
    np.testing.assert_allclose(outline_normals(xy[::-1]), n[::-1], atol=1e-12)


@pytest.fixture(scope="module")
def outlined_face(require, fake_ao):
    require(models.unavailable_reason() is None, str(models.unavailable_reason()))
    face = synthesize("low", 0, fake_ao).deluminated
    return correspondence.with_dense_landmarks(face, correspondence.build(face, detector.mesh_and_facing))


def _outline(face):
    return [mesh_name(i) for i in CONTOUR if mesh_name(i) in face.landmarks]


def test_seen_from_the_front_the_outline_lies_on_its_frontal_vertices(outlined_face):
    """Every candidate lies, seen frontally, not outward of its point's frontal vertex: in the
    frontal view the silhouette the outline slides to is the frontal vertex itself."""
    face = outlined_face
    names = _outline(face)
    assert len(names) == len(CONTOUR)
    p = correspondence.view(face, 0.0)
    r = MoMoRenderer(face)
    frontal = projection.project(p, face.points[[face.landmarks[n].vertex for n in names]])
    on = silhouette_window(face, p, face.points, names)
    assert np.median(np.linalg.norm(on[:, :2] - frontal[:, :2], axis=1)) < 0.5
    assert dict(zip(*r.landmark_window(p, names)))[names[0]] == pytest.approx(on[0])


@pytest.mark.parametrize("yaw", [0.45, -0.45])
def test_turned_the_hidden_side_slides_to_the_rendered_silhouette_and_the_seen_side_stays(outlined_face, yaw):
    """The face turned: where the frontal vertex is hidden (the far cheek), the outline point lies
    on the rendering's silhouette — 1.5 px outward along the normal is background, 1.5 px inward
    is face; where it is seen (the near cheek, the chin) the point stays on the frontal vertex."""
    face = outlined_face
    names = _outline(face)
    r = MoMoRenderer(face)
    p = correspondence.view(face, yaw)
    alpha = r.render(p)[..., 3]
    frontal_v = np.array([face.landmarks[n].vertex for n in names])
    seen = r.vertex_visibility(p, frontal_v)
    assert 2 <= (~seen).sum() <= len(names) - 8
    on = silhouette_window(face, p, face.points, names)[:, :2]
    frontal = projection.project(p, face.points[frontal_v])[:, :2]
    order = np.argsort([CONTOUR.index(int(n.split(".")[1])) for n in names])
    normals = np.empty((len(names), 2))
    normals[order] = outline_normals(frontal[order])

    def alpha_at(xy):
        x, y = np.round(xy).astype(int)
        return alpha[y, x] if 0 <= x < alpha.shape[1] and 0 <= y < alpha.shape[0] else 0.0

    hidden = np.flatnonzero(~seen)
    outside = [alpha_at(on[i] + 1.5 * normals[i]) for i in hidden]
    inside = [alpha_at(on[i] - 1.5 * normals[i]) for i in hidden]
    assert np.mean(np.equal(outside, 0)) >= 0.8 and np.mean(np.equal(inside, 1)) >= 0.8, (outside, inside)
    moved = np.linalg.norm(on - frontal, axis=1)
    assert np.median(moved[hidden]) > 1.0                      # they did slide …
    assert np.mean(moved[seen] < 0.5) >= 0.8, moved[seen]     # … and the seen ones stayed


def test_the_term_is_zero_at_the_rendered_truth_and_counts_only_the_distance_across(outlined_face):
    """A target's outline rendered at the truth (``render_landmarks``: on the silhouette) has
    residuals within a pixel there; moving a target point along the outline changes nothing,
    across it by its distance."""
    face = outlined_face
    names = _outline(face)
    r = MoMoRenderer(face)
    p = correspondence.view(face, 0.35).with_image_size(p_size := correspondence.view(face, 0.0).image_size)
    assert p_size.width == 512
    target = {lm.name: lm.point for lm in r.render_landmarks(p, names)}
    xy = np.array([target[n] for n in names])
    term = ContourTerm(face, names, xy, 2.0)
    res = term.residuals(p)
    assert np.max(np.abs(res)) < 1.0, np.round(res, 2)
    t = np.stack([-term.normals[:, 1], term.normals[:, 0]], 1)
    k = len(names) // 2
    slid, across = xy.copy(), xy.copy()
    slid[k] += 1.0 * t[k]
    across[k] += 3.0 * term.normals[k]
    moved = ContourTerm(face, names, across, 2.0)
    np.testing.assert_allclose(moved.normals[k], term.normals[k], atol=1e-12)
    assert moved.residuals(p)[k] == pytest.approx(res[k] - 3.0, abs=1e-9)
    assert ContourTerm(face, names, slid, 2.0).residuals(p)[k] == pytest.approx(res[k], abs=0.2)
    assert term.log_value(p) == pytest.approx(
        sum(-0.5 * np.log(2 * np.pi) - np.log(2.0) - 0.5 * (e / 2.0) ** 2 for e in res), rel=1e-12)


def test_the_fit_takes_the_outline_apart_from_the_fixed_points(outlined_face):
    """A target with its outline: the fixed landmarks leave the outline out (and so does the
    landmark error), the contour term has it; ``contour=False`` leaves it out; an outline point
    far off does not make the other landmarks' outlier check drop anything."""
    face = outlined_face.truncate(5, 5, 0).neutral()
    r = MoMoRenderer(face)
    p = correspondence.view(face, 0.3)
    img = r.render(p)
    lms = r.render_landmarks(p)
    setup = FitSetup(face, img, lms, FitOptions(n_shape=5, n_color=5, n_expression=0, fit_size=None))
    assert not any(is_contour(n) for n in setup.landmark_data[0])
    assert len(setup.contour) == len(CONTOUR)
    assert landmark_error(r, p, lms) < 1e-6                      # the fixed ones, at the truth
    assert outline_error(face, p, lms) < 1.0
    off = [lm if lm.name != mesh_name(152) else type(lm)(lm.name, (lm.point[0], lm.point[1] + 200.0), True)
           for lm in lms]
    shifted = FitSetup(face, img, off, FitOptions(n_shape=5, n_color=5, n_expression=0, fit_size=None))
    assert not shifted._landmark_notes
    assert len(FitSetup(face, img, lms, FitOptions(n_shape=5, n_color=5, n_expression=0, fit_size=None,
                                                   contour=False)).contour) == 0


def test_candidates_are_flat_runs_one_per_point_frontal_first(outlined_face):
    face = outlined_face
    names = _outline(face)
    c = OutlineCandidates(face, names)
    assert len(c.starts) == len(names) and c.starts[0] == 0
    assert list(c.flat[c.starts]) == [face.landmarks[n].vertex for n in names]
    assert np.all(np.diff(c.owner) >= 0) and c.owner[-1] == len(names) - 1
    empty = OutlineCandidates(face, [])
    assert empty.flat.size == 0
