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

MAX_CANDIDATES = 1 << 22   # per chunk, bounds memory for huge triangles


@dataclass(frozen=True, eq=False)
class VisibilityBuffer:
    """Covered pixels of a rendering. ``pixels`` are flat indices y·W + x (row 0 = top)."""

    width: int
    height: int
    pixels: np.ndarray      # (K,) int64
    triangles: np.ndarray   # (K,) int64 triangle ids
    bcc: np.ndarray         # (K, 3) world (perspective-correct) barycentrics
    depth: np.ndarray       # (K,) window depth

    @property
    def count(self) -> int:
        return int(self.pixels.size)

    def mask(self) -> np.ndarray:
        m = np.zeros(self.width * self.height, bool)
        m[self.pixels] = True
        return m.reshape(self.height, self.width)

    def triangle_image(self) -> np.ndarray:
        t = np.full(self.width * self.height, -1, np.int64)
        t[self.pixels] = self.triangles
        return t.reshape(self.height, self.width)

    def interpolate(self, vertex_values: np.ndarray, triangles: np.ndarray) -> np.ndarray:
        """Per-pixel values (K, C) of per-vertex values (N, C) with the world barycentrics."""
        corners = triangles[self.triangles]                     # (K, 3)
        v = vertex_values
        return (v[corners[:, 0]] * self.bcc[:, 0:1] + v[corners[:, 1]] * self.bcc[:, 1:2]
                + v[corners[:, 2]] * self.bcc[:, 2:3])

    def compose(self, values: np.ndarray, clear) -> np.ndarray:
        """Image (H, W, C): ``values`` (K, C) on the covered pixels, ``clear`` elsewhere."""
        clear = np.asarray(clear, np.float64)
        img = np.empty((self.width * self.height, clear.size))
        img[:] = clear
        img[self.pixels] = values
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
    a = eye_points[triangles[:, 0]]
    n = np.cross(eye_points[triangles[:, 1]] - a, eye_points[triangles[:, 2]] - a)
    with np.errstate(invalid="ignore"):
        # normalisation does not change the sign; degenerate (zero) normals: NaN → culled
        length = np.linalg.norm(n, axis=1)
        return (np.einsum("ij,ij->i", n, a) / length) <= 0


def rasterize(window: np.ndarray, triangles: np.ndarray, width: int, height: int, keep=None,
              depth_for_correction=None) -> VisibilityBuffer:
    """Rasterize triangles (M, 3) of window points (N, 3) into a :class:`VisibilityBuffer`.

    ``keep``: optional (M,) bool mask (culling). ``depth_for_correction``: per-vertex
    depths for the perspective barycentric correction (see ``perspective_inv_depth``);
    None for orthographic projections (screen barycentrics are used as they are).
    """
    tri_ids = np.arange(len(triangles)) if keep is None else np.flatnonzero(keep)
    t = triangles[tri_ids]
    P = np.asarray(window, np.float64)
    ax, ay, az = P[t[:, 0], 0], P[t[:, 0], 1], P[t[:, 0], 2]
    bx, by, bz = P[t[:, 1], 0], P[t[:, 1], 1], P[t[:, 1], 2]
    cx, cy, cz = P[t[:, 2], 0], P[t[:, 2], 1], P[t[:, 2], 2]
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    with np.errstate(invalid="ignore"):
        lo_x, hi_x = np.minimum(np.minimum(ax, bx), cx), np.maximum(np.maximum(ax, bx), cx)
        lo_y, hi_y = np.minimum(np.minimum(ay, by), cy), np.maximum(np.maximum(ay, by), cy)
        ok = (np.isfinite(area) & (area != 0) & (hi_x >= 0) & (lo_x <= width - 1) & (hi_y >= 0)
              & (lo_y <= height - 1) & np.isfinite(az) & np.isfinite(bz) & np.isfinite(cz))
    sel = np.flatnonzero(ok)
    if sel.size == 0:
        return _empty(width, height)
    x0 = np.clip(np.floor(lo_x[sel]), 0, width - 1).astype(np.int64)
    x1 = np.clip(np.ceil(hi_x[sel]), 0, width - 1).astype(np.int64)
    y0 = np.clip(np.floor(lo_y[sel]), 0, height - 1).astype(np.int64)
    y1 = np.clip(np.ceil(hi_y[sel]), 0, height - 1).astype(np.int64)
    bw = x1 - x0 + 1
    counts = bw * (y1 - y0 + 1)
    corr = None
    if depth_for_correction is not None:
        q = np.asarray(depth_for_correction, np.float64)
        corr = (q[t[sel, 0]], q[t[sel, 1]], q[t[sel, 2]])
    cols = (ax[sel], ay[sel], az[sel], bx[sel], by[sel], bz[sel], cx[sel], cy[sel], cz[sel], area[sel])

    out_p, out_t, out_b, out_z = [], [], [], []
    ends = np.cumsum(counts)
    start = 0
    while start < sel.size:
        # a chunk of triangles with at most MAX_CANDIDATES candidate pixels (≥ 1 triangle)
        base = ends[start - 1] if start else 0
        stop = max(start + 1, int(np.searchsorted(ends, base + MAX_CANDIDATES, side="right")))
        r = slice(start, stop)
        frag = _fragments(cols, corr, x0[r], y0[r], bw[r], counts[r], r)
        if frag is not None:
            local, px, py, bcc, z = frag
            out_p.append(py * width + px)
            out_t.append(tri_ids[sel[r]][local])
            out_b.append(bcc)
            out_z.append(z)
        start = stop
    if not out_p:
        return _empty(width, height)
    return _resolve(width, height, np.concatenate(out_p), np.concatenate(out_t), np.concatenate(out_b),
                    np.concatenate(out_z))


def _empty(width, height):
    return VisibilityBuffer(width, height, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)),
                            np.zeros(0))


def _fragments(cols, corr, x0, y0, bw, counts, r):
    total = int(counts.sum())
    if total == 0:
        return None
    local = np.repeat(np.arange(counts.size), counts)
    first = np.cumsum(counts) - counts
    k = np.arange(total) - first[local]
    w = bw[local]
    py = y0[local] + k // w
    px = x0[local] + k % w
    ax, ay, az, bx, by, bz, cx, cy, cz, area = (c[r][local] for c in cols)
    xf, yf = px.astype(np.float64), py.astype(np.float64)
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
    if corr is not None:
        z1, z2, z3 = (c[local[idx]] for c in corr)
        d = z2 * z3 + z3 * sb * (z1 - z2) + z2 * sc * (z1 - z3)
        with np.errstate(divide="ignore", invalid="ignore"):
            wb = np.where(d != 0, z1 * z3 * sb / d, sb)
            wc = np.where(d != 0, z1 * z2 * sc / d, sc)
    else:
        wb, wc = sb, sc
    bcc = np.stack([1.0 - wb - wc, wb, wc], 1)
    z = az[idx] + (bz[idx] - az[idx]) * wb + (cz[idx] - az[idx]) * wc
    good = np.isfinite(z) & np.isfinite(wb) & np.isfinite(wc)
    if not good.all():
        idx, bcc, z = idx[good], bcc[good], z[good]
    return local[idx], px[idx], py[idx], bcc, z


def _resolve(width, height, pix, tri, bcc, z):
    """Per pixel the fragment of least depth; among equal depths the lowest triangle id."""
    zbuf = np.full(width * height, np.inf)
    np.minimum.at(zbuf, pix, z)
    win = np.flatnonzero((z == zbuf[pix]) & (z < np.inf))
    idbuf = np.full(width * height, np.iinfo(np.int64).max)
    np.minimum.at(idbuf, pix[win], tri[win])
    win = win[tri[win] == idbuf[pix[win]]]
    order = np.argsort(pix[win], kind="stable")
    win = win[order]
    return VisibilityBuffer(width, height, pix[win], tri[win], bcc[win], z[win])
