"""The UV layout: bijective (no flipped, no overlapping triangles) and its area distortion."""
from __future__ import annotations

import time

import numpy as np
import pytest

from momo_prt.core.synthetic import synthesize
from momo_prt.core.texture.uv import UVLayoutError, boundary_loops, layout_statistics, unwrap


def _polygon_area(xy):
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


@pytest.mark.parametrize("level", ["low", "medium"])
def test_the_built_in_face_unwraps_without_flips_or_overlaps(fake_ao, level):
    m = synthesize(level, 0, fake_ao).face
    uv = unwrap(m.points, m.triangles)
    stats = layout_statistics(m.points, m.triangles, uv)
    print(f"\n{level}: {stats}")
    assert stats["flipped"] == 0
    assert uv.min() >= 0.0 and uv.max() <= 1.0
    # all triangles positive and their areas sum to the boundary polygon's: nothing overlaps
    a = uv[m.triangles]
    signed = 0.5 * ((a[:, 1, 0] - a[:, 0, 0]) * (a[:, 2, 1] - a[:, 0, 1]) - (a[:, 1, 1] - a[:, 0, 1]) * (a[:, 2, 0] - a[:, 0, 0]))
    outer = boundary_loops(m.triangles)[0]
    assert signed.sum() == pytest.approx(_polygon_area(uv[outer]), rel=1e-9)
    assert 0.3 < stats["area_ratio_median"] < 3.0 and stats["mean_abs_log_area_ratio"] < 1.5


def test_a_closed_mesh_is_refused():
    # a tetrahedron: no boundary
    tris = np.array([[0, 1, 2], [0, 3, 1], [1, 3, 2], [2, 3, 0]])
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    with pytest.raises(UVLayoutError, match="no boundary"):
        unwrap(pts, tris)


@pytest.mark.slow
def test_the_high_level_face_unwraps_in_seconds(fake_ao):
    """24k vertices (BFM 2017 has 53k; its mesh is not available here, and tools/fake_bfm.py's
    triangulation is random, not a face mask)."""
    m = synthesize("high", 0, fake_ao).face
    t = time.perf_counter()
    uv = unwrap(m.points, m.triangles)
    seconds = time.perf_counter() - t
    stats = layout_statistics(m.points, m.triangles, uv)
    print(f"\n24k vertices: {seconds:.2f} s, {stats}")
    assert stats["flipped"] == 0


def _seamed(fake_ao):
    """The low built-in face with its own layout cut along x = 0: the corners of triangles on the
    left get their own copies of the UVs (shifted by 0 — the same values, other indices), as a
    source layout with seams stores them."""
    from dataclasses import replace
    m = synthesize("low", 0, fake_ao).face.truncate(3, 3, 0).neutral()
    uv = unwrap(m.points, m.triangles)
    left = m.points[m.triangles].mean(1)[:, 0] < 0
    corners = m.triangles.copy()
    corners[left] += m.n_vertices                    # second copy of every UV for the left half
    uvs = np.concatenate([uv, uv])
    return replace(m, uv=(uvs, corners)), uv


def test_a_layout_with_seams_rasterises_like_the_same_layout_per_vertex(fake_ao):
    from momo_prt.core.texture.photo_texture import texel_surface
    from momo_prt.core.texture.uv import CornerUV, layout_for
    model, uv = _seamed(fake_ao)
    seamed = layout_for(model)
    assert isinstance(seamed, CornerUV)
    a, b = texel_surface(uv, model.triangles, 64), texel_surface(seamed, model.triangles, 64)
    assert np.array_equal(a.texels, b.texels) and np.array_equal(a.triangles, b.triangles)
    np.testing.assert_allclose(a.bcc_rows, b.bcc_rows, atol=1e-12)


def test_split_at_seams_gives_one_uv_per_exported_vertex(fake_ao):
    from momo_prt.core.texture.uv import layout_for, split_at_seams
    model, uv = _seamed(fake_ao)
    seamed = layout_for(model)
    P, T, UV = split_at_seams(model.points, model.triangles, seamed)
    seam = np.intersect1d(model.triangles[seamed.corners >= model.n_vertices], model.triangles[seamed.corners < model.n_vertices])
    assert len(P) == len(np.unique(model.triangles)) + len(seam) and seam.size > 0     # seam vertices doubled
    np.testing.assert_array_equal(P[T], model.points[model.triangles])                  # the same surface
    np.testing.assert_array_equal(UV[T], seamed.uvs[seamed.corners])                    # each corner's UV
    assert split_at_seams(model.points, model.triangles, uv)[2] is uv                    # per vertex: as it is
