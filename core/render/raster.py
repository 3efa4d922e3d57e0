"""Vectorised triangle z-buffer rasterizer with scalismo-faces' rules.

Rules (TriangleRenderer.rasterTriangle): no clipping; the bounding box is floor/ceil
of the window coordinates clamped to the image; integer pixel positions (i, j) are
tested with inclusive edge functions (all ≥ 0 for a positive signed window area, all
≤ 0 otherwise, so both windings draw; no top-left rule); barycentrics are corrected
to perspective ("world") barycentrics from per-vertex depths; the fragment depth is
the window z interpolated with them; the depth test is strict (``z < stored``, cleared
to +∞), so among equal depths the first triangle in index order wins.

The result is a :class:`VisibilityBuffer` — per covered pixel the triangle id and its
world barycentrics — so that light or colour changes re-shade without re-rasterising.

Implementation: triangles are expanded into (triangle, pixel) candidates over their
clamped boxes in one vectorised pass (most face triangles cover a few pixels), edge-
tested, then resolved per pixel with two ``minimum.at`` scatters (depth, then triangle
id among equal depths).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.mesh import corner_components

MAX_CANDIDATES = 1 << 22   # per chunk, bounds memory for huge triangles


@dataclass(frozen=True, eq=False)
class VisibilityBuffer:
    """Covered pixels of a rendering (in no particular order).

    ``pixels`` are flat indices y·W + x (row 0 = top), each at most once.
    """

    width: int
    height: int
    pixels: np.ndarray      # (K,) int64
    triangles: np.ndarray   # (K,) int64 triangle ids
    bcc_rows: np.ndarray    # (3, K) world (perspective-correct) barycentrics, one row per corner
    depth: np.ndarray       # (K,) window depth

    @property
    def count(self) -> int:
        return int(self.pixels.size)

    @property
    def bcc(self) -> np.ndarray:
        """(K, 3) world barycentrics."""
        return self.bcc_rows.T

    def mask(self) -> np.ndarray:
        m = np.zeros(self.width * self.height, bool)
        m[self.pixels] = True
        return m.reshape(self.height, self.width)

    def triangle_image(self) -> np.ndarray:
        t = np.full(self.width * self.height, -1, np.int64)
        t[self.pixels] = self.triangles
        return t.reshape(self.height, self.width)

    def interpolate(self, vertex_values: np.ndarray, triangles: np.ndarray) -> np.ndarray:
        """Per-pixel values (K, C) of per-vertex values (N, C) with the world barycentrics.

        Stack several per-vertex arrays along C to interpolate them in one gather.
        """
        return self.interpolate_rows(np.ascontiguousarray(np.asarray(vertex_values).T), triangles).T

    def corners(self, triangles: np.ndarray) -> np.ndarray:
        """(3, K) the vertex ids of each pixel's triangle's corners (remembered for the last
        ``triangles`` array: a buffer is interpolated several times over one mesh)."""
        memo = self.__dict__.get("_corners")
        if memo is None or memo[0] is not triangles:
            memo = (triangles, np.take(triangles, self.triangles, axis=0).T)
            object.__setattr__(self, "_corners", memo)
        return memo[1]

    def interpolate_rows(self, vertex_rows: np.ndarray, triangles: np.ndarray) -> np.ndarray:
        """(C, K) from per-vertex rows (C, N): the fast layout (contiguous 1-D operations)."""
        c = self.corners(triangles)                            # (3, K) corner vertex ids
        b = self.bcc_rows
        return (np.take(vertex_rows, c[0], axis=1) * b[0] + np.take(vertex_rows, c[1], axis=1) * b[1]
                + np.take(vertex_rows, c[2], axis=1) * b[2])

    def compose(self, values: np.ndarray, clear) -> np.ndarray:
        """Image (H, W, C): ``values`` (K, C) on the covered pixels, ``clear`` elsewhere."""
        return self.compose_rows(np.asarray(values).T, clear)

    def compose_rows(self, rows: np.ndarray, clear) -> np.ndarray:
        """Image (H, W, C) from per-pixel rows (C, K) (a scalar row value broadcasts)."""
        clear = np.asarray(clear, np.float64).reshape(-1)
        img = np.empty((self.width * self.height, clear.size))
        img[:] = clear
        values = np.empty((self.pixels.size, clear.size))
        for ch in range(clear.size):
            values[:, ch] = rows[ch]
        img[self.pixels] = values          # one scatter of whole pixels
        return img.reshape(self.height, self.width, clear.size)


def perspective_inv_depth(window_z: np.ndarray, near: float, far: float) -> np.ndarray:
    """The reference's per-vertex depth for the barycentric correction (``invZ``).

    1/((z_w − (f+n)/(f−n))·(f−n)/(2fn)) fed with the *window* depth, as scalismo does;
    proportional to the eye depth up to O(|z_e|/far).
    """
    n, f = near, far
    with np.errstate(divide="ignore"):
        return 1.0 / ((window_z - (f + n) / (f - n)) * (f - n) / (2 * f * n))


def backface_keep(eye_points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Triangles kept by the reference's culling: normalize((b−a)×(c−a))·a ≤ 0 in eye space."""
    a, b, c = corner_components(eye_points, triangles)    # (3, M) rows each
    u, v = b - a, c - a
    nx = u[1] * v[2] - u[2] * v[1]
    ny = u[2] * v[0] - u[0] * v[2]
    nz = u[0] * v[1] - u[1] * v[0]
    # normalising does not change the sign; a degenerate (zero) normal gives NaN there → culled
    nonzero = (nx != 0) | (ny != 0) | (nz != 0)
    return nonzero & (nx * a[0] + ny * a[1] + nz * a[2] <= 0)


def backface_keep_affine(face_normal_rows: np.ndarray, normal_dot_a: np.ndarray, model_view: np.ndarray) -> np.ndarray:
    """:func:`backface_keep` for eye points = A·p + t, from model-frame triangle data.

    With u×v the model-frame normal n of a triangle and a its first corner,
    (Au)×(Av)·(Aa + t) = det(A)·(n·a + n·A⁻¹t): the eye-space test needs only n, the
    per-shape n·a, and the 3-vector A⁻¹t of the pose — no per-pose cross products.
    ``face_normal_rows`` (3, M) may be unit or not (zero for degenerate triangles, which
    are culled, as by the eye-space test). Signs agree with :func:`backface_keep` except
    for triangles seen exactly edge-on (within rounding), which cover no pixel.
    """
    A, t = model_view[:3, :3], model_view[:3, 3]
    w = np.linalg.solve(A, t)
    s = face_normal_rows[0] * w[0] + face_normal_rows[1] * w[1] + face_normal_rows[2] * w[2]
    s += normal_dot_a
    nonzero = (face_normal_rows[0] != 0) | (face_normal_rows[1] != 0) | (face_normal_rows[2] != 0)
    return nonzero & ((s <= 0) if np.linalg.det(A) > 0 else (s >= 0))


def rasterize(window: np.ndarray, triangles: np.ndarray, width: int, height: int, keep=None,
              depth_for_correction=None) -> VisibilityBuffer:
    """Rasterize triangles (M, 3) of window points (N, 3) into a :class:`VisibilityBuffer`.

    ``keep``: optional (M,) bool mask (culling). ``depth_for_correction``: per-vertex
    depths for the perspective barycentric correction (see ``perspective_inv_depth``);
    None for orthographic projections (screen barycentrics are used as they are).

    One function on purpose: it is the renderer's hot path, one vectorised pass whose large
    per-candidate arrays (bounding boxes, edge functions, depths) stay local and are freed as it goes.
    """
    tri_ids = np.arange(len(triangles)) if keep is None else np.flatnonzero(keep)
    t = np.take(triangles, tri_ids, axis=0)
    (ax, ay, az), (bx, by, bz), (cx, cy, cz) = corner_components(window, t)
    abx, aby = bx - ax, by - ay
    area = abx * (cy - ay) - aby * (cx - ax)
    with np.errstate(invalid="ignore"):
        lo_x, hi_x = np.minimum(np.minimum(ax, bx), cx), np.maximum(np.maximum(ax, bx), cx)
        lo_y, hi_y = np.minimum(np.minimum(ay, by), cy), np.maximum(np.maximum(ay, by), cy)
        ok = (np.isfinite(area) & (area != 0) & (hi_x >= 0) & (lo_x <= width - 1) & (hi_y >= 0)
              & (lo_y <= height - 1) & np.isfinite(az) & np.isfinite(bz) & np.isfinite(cz))
        # Integer pixels inside a triangle lie in [ceil(min), floor(max)]: the same pixels as the
        # reference's floor/ceil box, with far fewer candidates for the small triangles of a face.
        x0 = np.maximum(np.ceil(lo_x), 0.0)
        y0 = np.maximum(np.ceil(lo_y), 0.0)
        bw = np.where(ok, np.minimum(np.floor(hi_x), width - 1.0) - x0 + 1, 0.0)
        bh = np.where(ok, np.minimum(np.floor(hi_y), height - 1.0) - y0 + 1, 0.0)
    # only triangles whose box holds a pixel position go on (at fitting sizes most of a dense mesh's
    # hold none); in index order, so the candidates come in the same order as without
    some = np.flatnonzero((bw > 0) & (bh > 0))
    if some.size < bw.size:
        ax, ay, az, bx, by, bz, cx, cy, cz, abx, aby, area, x0, y0, bw, bh = (
            np.take(v, some) for v in (ax, ay, az, bx, by, bz, cx, cy, cz, abx, aby, area, x0, y0, bw, bh))
        t, tri_ids = np.take(t, some, axis=0), np.take(tri_ids, some)
    edges = _Edges(ax, ay, bx, by, cx, cy, abx, aby, area)
    parts = []
    # Boxes of at most 2×2 pixels (nearly every triangle of a face at fitting resolutions):
    # one pass per box offset over the whole triangle arrays, no per-candidate gathers.
    small = (bw <= 2) & (bh <= 2)
    with np.errstate(invalid="ignore"):
        for i, j in ((0, 0), (1, 0), (0, 1), (1, 1)):
            cand = small & (bw > i) & (bh > j)
            n = int(np.count_nonzero(cand))
            if 3 * n > cand.size:     # most triangles: whole arrays beat gathering a subset
                parts.append(edges.inside_all(x0 + i, y0 + j, cand))
            elif n:
                sel = np.flatnonzero(cand)
                parts.append(edges.inside(sel, np.take(x0, sel) + i, np.take(y0, sel) + j))
    # the rest: every candidate of the larger boxes, in chunks of bounded size
    big = np.flatnonzero(~small & (bw > 0) & (bh > 0))
    if big.size:
        counts = (bw[big] * bh[big]).astype(np.int64)
        ends = np.cumsum(counts)
        start = 0
        while start < big.size:
            base = ends[start - 1] if start else 0
            stop = max(start + 1, int(np.searchsorted(ends, base + MAX_CANDIDATES, side="right")))
            chunk, n = big[start:stop], counts[start:stop]
            local = np.repeat(chunk, n)
            k = np.arange(int(n.sum()), dtype=np.float64) - np.repeat((np.cumsum(n) - n).astype(np.float64), n)
            w = np.take(bw, local)
            dy = np.floor(k / w)                       # exact for these small integers
            parts.append(edges.inside(local, np.take(x0, local) + (k - dy * w), np.take(y0, local) + dy))
            start = stop
    parts = [p for p in parts if p[0].size]
    if not parts:
        return _empty(width, height)
    local, xf, yf, e_ab, e_ca = (np.concatenate(c) for c in zip(*parts)) if len(parts) > 1 else parts[0]
    a_ = np.take(area, local)
    sb, sc = e_ca / a_, e_ab / a_                      # screen barycentrics of b, c
    if depth_for_correction is not None:
        q = np.asarray(depth_for_correction, np.float64)
        corners = np.take(t, local, axis=0).T
        z1, z2, z3 = np.take(q, corners[0]), np.take(q, corners[1]), np.take(q, corners[2])
        d = z2 * z3 + z3 * sb * (z1 - z2) + z2 * sc * (z1 - z3)
        with np.errstate(divide="ignore", invalid="ignore"):
            wb = np.where(d != 0, z1 * z3 * sb / d, sb)
            wc = np.where(d != 0, z1 * z2 * sc / d, sc)
    else:
        wb, wc = sb, sc
    azi = np.take(az, local)
    z = azi + (np.take(bz, local) - azi) * wb + (np.take(cz, local) - azi) * wc
    bcc = np.stack([1.0 - wb - wc, wb, wc])              # (3, k) rows
    pix = (yf * width + xf).astype(np.int64)
    good = np.isfinite(z) & np.isfinite(wb) & np.isfinite(wc)
    if not good.all():
        local, pix, bcc, z = local[good], pix[good], bcc[:, good], z[good]
    return _resolve(width, height, pix, np.take(tri_ids, local), bcc, z)


class _Edges:
    """Per-triangle window corners and the inclusive edge test at integer pixel positions."""

    def __init__(self, ax, ay, bx, by, cx, cy, abx, aby, area):
        self.ax, self.ay, self.bx, self.by, self.cx, self.cy = ax, ay, bx, by, cx, cy
        self.abx, self.aby = abx, aby
        self.bcx, self.bcy, self.cax, self.cay = cx - bx, cy - by, ax - cx, ay - cy
        self.ccw = area > 0

    def inside_all(self, xf, yf, candidate):
        """As :meth:`inside` for one candidate (xf[t], yf[t]) of every triangle t where ``candidate``."""
        inside, e_ab, e_ca = _edge_test(xf, yf, self.ax, self.ay, self.bx, self.by, self.cx, self.cy,
                                        self.abx, self.aby, self.bcx, self.bcy, self.cax, self.cay, self.ccw)
        idx = np.flatnonzero(candidate & inside)
        return idx, xf[idx], yf[idx], e_ab[idx], e_ca[idx]

    def inside(self, tri, xf, yf):
        """(tri, x, y, e_ab, e_ca) of the candidates (tri[i], xf[i], yf[i]) inside their triangle."""
        rows = (self.ax, self.ay, self.bx, self.by, self.cx, self.cy, self.abx, self.aby, self.bcx, self.bcy,
                self.cax, self.cay, self.ccw)
        inside, e_ab, e_ca = _edge_test(xf, yf, *(np.take(r, tri) for r in rows))
        idx = np.flatnonzero(inside)
        return tri[idx], xf[idx], yf[idx], e_ab[idx], e_ca[idx]


def _edge_test(xf, yf, ax, ay, bx, by, cx, cy, abx, aby, bcx, bcy, cax, cay, ccw):
    """Inclusive edge functions at (xf, yf): (inside, e_ab ∝ λ_c, e_ca ∝ λ_b); all ≥ 0 for a
    counter-clockwise (positive-area) triangle, all ≤ 0 otherwise."""
    e_ab = abx * (yf - ay) - aby * (xf - ax)
    e_bc = bcx * (yf - by) - bcy * (xf - bx)
    e_ca = cax * (yf - cy) - cay * (xf - cx)
    inside = np.where(ccw, (e_ab >= 0) & (e_bc >= 0) & (e_ca >= 0), (e_ab <= 0) & (e_bc <= 0) & (e_ca <= 0))
    return inside, e_ab, e_ca


def _empty(width, height):
    return VisibilityBuffer(width, height, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((3, 0)),
                            np.zeros(0))


def _resolve(width, height, pix, tri, bcc, z):
    """Per pixel the fragment of least depth; among equal depths the lowest triangle id."""
    zbuf = np.full(width * height, np.inf)
    np.minimum.at(zbuf, pix, z)
    win = np.flatnonzero((z == zbuf[pix]) & (z < np.inf))
    idbuf = np.full(width * height, np.iinfo(np.int64).max)
    np.minimum.at(idbuf, pix[win], tri[win])
    win = win[tri[win] == idbuf[pix[win]]]
    return VisibilityBuffer(width, height, pix[win], tri[win], np.take(bcc, win, axis=1), z[win])
