"""Render benchmark: median ms per render of the synthetic face (docs/results.md, Rendering).

    ./run bench render [--renders 60] [--levels low,medium,high] [--sizes 128,512]

For each level × image size, on one core (OMP/BLAS threads = 1), the synthetic face as
loaded from its HDF5 file (float32 bases):
  full      — new shape, colour, pose and light every render (nothing cached)
  pose      — new pose and light, same shape/colour (instance cached; re-rasterised)
  reshade   — new light only, on the cached visibility buffer
  baseline  — a straightforward numpy renderer (Python loop over triangles, numpy per
              bounding box; same rules), median of a few renders, for the ratio.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from _common import as_loaded, cache_dir, package  # noqa: E402

package()
from momo_prt.core.render import projection as pj
from momo_prt.core.render import sh
from momo_prt.core.model.mesh import vertex_normals
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer
from momo_prt.core.synthetic import synthesize


def _ao_free(points, triangles, normals):
    return np.ones(len(points))     # occlusion does not matter for render timing


def params_sequence(n, size, rng, model):
    base = RenderParameter.default_square().with_image_size(ImageSize(size, size))
    out = []
    for _ in range(n):
        pose = Pose(1.0, (rng.normal(0, 10), rng.normal(0, 10), -1000 + rng.normal(0, 20)),
                    roll=rng.normal(0, 0.05), yaw=rng.normal(0, 0.3), pitch=rng.normal(0, 0.1))
        L = np.zeros((9, 3))
        L[0] = 0.8 + 0.1 * rng.standard_normal(3)
        L[1:] = 0.1 * rng.standard_normal((8, 3))
        momo = MoMoInstance(tuple(0.5 * rng.standard_normal(model.shape.rank)),
                            tuple(0.5 * rng.standard_normal(model.color.rank)))
        out.append(base.with_pose(pose).with_environment_map(SphericalHarmonicsLight(L)).with_momo(momo))
    return out


def baseline_render(model, p):
    """A straightforward implementation: per-triangle Python loop, numpy inside each box."""
    pts = model.shape_points(p.momo.shape)
    col = model.colors(p.momo.color)
    nrm = vertex_normals(pts, model.triangles) @ pj.pose_rotation(p.pose).T
    eye = pj.eye_points(p, pts)
    win = pj.project(p, pts)
    W, H = p.image_size.width, p.image_size.height
    zbuf = np.full((H, W), np.inf)
    img = np.zeros((H, W, 4))
    L = p.environment_map.array
    for tri in model.triangles:
        a, b, c = eye[tri]
        if np.dot(np.cross(b - a, c - a), a) > 0:
            continue
        A, B, C = win[tri]
        area = (B[0] - A[0]) * (C[1] - A[1]) - (B[1] - A[1]) * (C[0] - A[0])
        if area == 0:
            continue
        x0, x1 = max(math.floor(min(A[0], B[0], C[0])), 0), min(math.ceil(max(A[0], B[0], C[0])), W - 1)
        y0, y1 = max(math.floor(min(A[1], B[1], C[1])), 0), min(math.ceil(max(A[1], B[1], C[1])), H - 1)
        if x1 < x0 or y1 < y0:
            continue
        X, Y = np.meshgrid(np.arange(x0, x1 + 1, dtype=float), np.arange(y0, y1 + 1, dtype=float))
        e0 = (B[0] - A[0]) * (Y - A[1]) - (B[1] - A[1]) * (X - A[0])
        e1 = (C[0] - B[0]) * (Y - B[1]) - (C[1] - B[1]) * (X - B[0])
        e2 = (A[0] - C[0]) * (Y - C[1]) - (A[1] - C[1]) * (X - C[0])
        inside = ((e0 >= 0) & (e1 >= 0) & (e2 >= 0)) if area > 0 else ((e0 <= 0) & (e1 <= 0) & (e2 <= 0))
        if not inside.any():
            continue
        lb, lc = e2[inside] / area, e0[inside] / area
        la = 1 - lb - lc
        z = A[2] + (B[2] - A[2]) * lb + (C[2] - A[2]) * lc
        xs, ys = X[inside].astype(int), Y[inside].astype(int)
        nearer = z < zbuf[ys, xs]
        if not nearer.any():
            continue
        xs, ys, z = xs[nearer], ys[nearer], z[nearer]
        w = np.stack([la[nearer], lb[nearer], lc[nearer]], 1)
        n = w @ nrm[tri]
        albedo = w @ col[tri]
        zbuf[ys, xs] = z
        img[ys, xs, :3] = sh.lambert_shading(n, albedo, L)
        img[ys, xs, 3] = 1.0
    return img


def median_ms(fn, seq, warmup=3):
    for p in seq[:warmup]:
        fn(p)
    times = []
    for p in seq[warmup:]:
        t = time.perf_counter()
        fn(p)
        times.append(time.perf_counter() - t)
    return 1000 * statistics.median(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--renders", type=int, default=60)
    ap.add_argument("--levels", default="low,medium,high")
    ap.add_argument("--sizes", default="128,512")
    ap.add_argument("--baseline-renders", type=int, default=5)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    print(f"{'level':8s}{'verts':>7s}{'size':>6s}{'full':>9s}{'pose':>9s}{'reshade':>9s}{'baseline':>10s}{'ratio':>8s}"
          "   (ms, medians)")
    for level in args.levels.split(","):
        model = as_loaded(synthesize(level, 0, _ao_free).face)
        for size in map(int, args.sizes.split(",")):
            seq = params_sequence(args.renders + 3, size, rng, model)
            r = MoMoRenderer(model)
            full = median_ms(r.render, seq)      # every render misses every cache
            same = [p.with_momo(seq[0].momo) for p in seq]
            r.render(same[0])
            pose = median_ms(r.render, same)
            fixed = same[0]
            lights = [fixed.with_environment_map(p.environment_map) for p in seq]
            r.render(fixed)
            reshade = median_ms(r.render, lights)
            base = median_ms(lambda p: baseline_render(model, p), seq[:args.baseline_renders + 1], warmup=1)
            print(f"{level:8s}{model.n_vertices:7d}{size:6d}{full:9.2f}{pose:9.2f}{reshade:9.2f}{base:10.1f}"
                  f"{base / full:7.0f}x", flush=True)
    _ = cache_dir


if __name__ == "__main__":
    main()
