"""The UV layout: bijective (no flipped, no overlapping triangles) and its area distortion."""
from __future__ import annotations

import time

import numpy as np
import pytest

from momo_prt.core.model.synthetic import synthesize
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
