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

from .mesh import _corner_components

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

    def interpolate_rows(self, vertex_rows: np.ndarray, triangles: np.ndarray) -> np.ndarray:
        """(C, K) from per-vertex rows (C, N): the fast layout (contiguous 1-D operations)."""
        c = np.take(triangles, self.triangles, axis=0).T      # (3, K) corner vertex ids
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
        for ch in range(clear.size):
            img[self.pixels, ch] = rows[ch]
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
    a, b, c = _corner_components(eye_points, triangles)    # (3, M) rows each
    u, v = b - a, c - a
    nx = u[1] * v[2] - u[2] * v[1]
    ny = u[2] * v[0] - u[0] * v[2]
    nz = u[0] * v[1] - u[1] * v[0]
    # normalising does not change the sign; a degenerate (zero) normal gives NaN there → culled
    nonzero = (nx != 0) | (ny != 0) | (nz != 0)
    return nonzero & (nx * a[0] + ny * a[1] + nz * a[2] <= 0)


def rasterize(window: np.ndarray, triangles: np.ndarray, width: int, height: int, keep=None,
              depth_for_correction=None) -> VisibilityBuffer:
    """Rasterize triangles (M, 3) of window points (N, 3) into a :class:`VisibilityBuffer`.

    ``keep``: optional (M,) bool mask (culling). ``depth_for_correction``: per-vertex
    depths for the perspective barycentric correction (see ``perspective_inv_depth``);
    None for orthographic projections (screen barycentrics are used as they are).
    """
    tri_ids = np.arange(len(triangles)) if keep is None else np.flatnonzero(keep)
    t = np.take(triangles, tri_ids, axis=0)
    (ax, ay, az), (bx, by, bz), (cx, cy, cz) = _corner_components(window, t)
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    with np.errstate(invalid="ignore"):
        lo_x, hi_x = np.minimum(np.minimum(ax, bx), cx), np.maximum(np.maximum(ax, bx), cx)
        lo_y, hi_y = np.minimum(np.minimum(ay, by), cy), np.maximum(np.maximum(ay, by), cy)
        ok = (np.isfinite(area) & (area != 0) & (hi_x >= 0) & (lo_x <= width - 1) & (hi_y >= 0)
              & (lo_y <= height - 1) & np.isfinite(az) & np.isfinite(bz) & np.isfinite(cz))
    sel = np.flatnonzero(ok)
    if sel.size == 0:
        return _empty(width, height)
    # Integer pixels inside a triangle lie in [ceil(min), floor(max)]: the same pixels as the
    # reference's floor/ceil box, with far fewer candidates for the small triangles of a face.
    x0 = np.maximum(np.ceil(lo_x[sel]), 0.0)
    x1 = np.minimum(np.floor(hi_x[sel]), width - 1.0)
    y0 = np.maximum(np.ceil(lo_y[sel]), 0.0)
    y1 = np.minimum(np.floor(hi_y[sel]), height - 1.0)
    bw = np.maximum(x1 - x0 + 1, 0.0)
    counts = (bw * np.maximum(y1 - y0 + 1, 0.0)).astype(np.int64)
    nz = np.flatnonzero(counts)
    if nz.size == 0:
        return _empty(width, height)
    sel, counts = sel[nz], counts[nz]
    # per-triangle attribute rows, gathered for all candidates with one ``take``
    rows = [x0[nz], y0[nz], bw[nz], ax[sel], ay[sel], az[sel], bx[sel], by[sel], bz[sel], cx[sel], cy[sel],
            cz[sel], area[sel]]
    if depth_for_correction is not None:
        q = np.asarray(depth_for_correction, np.float64)
        ts = np.take(t, sel, axis=0).T
        rows += [np.take(q, ts[0]), np.take(q, ts[1]), np.take(q, ts[2])]
    table = np.stack(rows)
    ids = np.take(tri_ids, sel)

    out = []
    ends = np.cumsum(counts)
    start = 0
    while start < sel.size:
        # a chunk of triangles with at most MAX_CANDIDATES candidate pixels (≥ 1 triangle)
        base = ends[start - 1] if start else 0
        stop = max(start + 1, int(np.searchsorted(ends, base + MAX_CANDIDATES, side="right")))
        frag = _fragments(table[:, start:stop], counts[start:stop], width, depth_for_correction is not None)
        if frag is not None:
            local, pix, bcc, z = frag
            out.append((pix, ids[start:stop][local], bcc, z))
        start = stop
    if not out:
        return _empty(width, height)
    if len(out) == 1:
        return _resolve(width, height, *out[0])
    pix, tri, bcc, z = zip(*out)
    return _resolve(width, height, np.concatenate(pix), np.concatenate(tri), np.concatenate(bcc, axis=1),
                    np.concatenate(z))


def _empty(width, height):
    return VisibilityBuffer(width, height, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((3, 0)),
                            np.zeros(0))


def _fragments(table, counts, width, corrected):
    """Edge-test every candidate pixel of the triangles in ``table`` (attribute rows)."""
    total = int(counts.sum())
    if total == 0:
        return None
    local = np.repeat(np.arange(counts.size), counts)
    g = np.take(table, local, axis=1)          # attribute rows per candidate
    x0, y0, bw = g[0], g[1], g[2]
    k = np.arange(total, dtype=np.float64) - np.repeat((np.cumsum(counts) - counts).astype(np.float64), counts)
    dy = np.floor(k / bw)                      # exact for these small integers
    xf = x0 + (k - dy * bw)
    yf = y0 + dy
    ax, ay, az, bx, by, bz, cx, cy, cz, area = g[3:13]
    e_ab = (bx - ax) * (yf - ay) - (by - ay) * (xf - ax)     # ∝ λ_c
    e_bc = (cx - bx) * (yf - by) - (cy - by) * (xf - bx)     # ∝ λ_a
    e_ca = (ax - cx) * (yf - cy) - (ay - cy) * (xf - cx)     # ∝ λ_b
    ccw = area > 0
    inside = np.where(ccw, (e_ab >= 0) & (e_bc >= 0) & (e_ca >= 0), (e_ab <= 0) & (e_bc <= 0) & (e_ca <= 0))
    idx = np.flatnonzero(inside)
    if idx.size == 0:
        return None
    a_ = area[idx]
    sb, sc = e_ca[idx] / a_, e_ab[idx] / a_                   # screen barycentrics of b, c
    if corrected:
        z1, z2, z3 = g[13, idx], g[14, idx], g[15, idx]
        d = z2 * z3 + z3 * sb * (z1 - z2) + z2 * sc * (z1 - z3)
        with np.errstate(divide="ignore", invalid="ignore"):
            wb = np.where(d != 0, z1 * z3 * sb / d, sb)
            wc = np.where(d != 0, z1 * z2 * sc / d, sc)
    else:
        wb, wc = sb, sc
    azi = az[idx]
    z = azi + (bz[idx] - azi) * wb + (cz[idx] - azi) * wc
    bcc = np.stack([1.0 - wb - wc, wb, wc])              # (3, k) rows
    pix = (yf[idx] * width + xf[idx]).astype(np.int64)
    good = np.isfinite(z) & np.isfinite(wb) & np.isfinite(wc)
    if not good.all():
        idx, pix, bcc, z = idx[good], pix[good], bcc[:, good], z[good]
    return local[idx], pix, bcc, z


def _resolve(width, height, pix, tri, bcc, z):
    """Per pixel the fragment of least depth; among equal depths the lowest triangle id."""
    zbuf = np.full(width * height, np.inf)
    np.minimum.at(zbuf, pix, z)
    win = np.flatnonzero((z == zbuf[pix]) & (z < np.inf))
    idbuf = np.full(width * height, np.iinfo(np.int64).max)
    np.minimum.at(idbuf, pix[win], tri[win])
    win = win[tri[win] == idbuf[pix[win]]]
    return VisibilityBuffer(width, height, pix[win], tri[win], np.take(bcc, win, axis=1), z[win])
