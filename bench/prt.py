"""PRT benchmark: ray casters, Cycles bakes, the transfer model, PRT against local renders.

    ./run bench prt [--levels medium,high] [--samples 900] [--cycles-samples 128] [--repeat 5]
                    [--tm-components 50 --tm-shapes 100] [--jobs 2] [--skip-tm] [--skip-cycles]

Prints rays per second of the CPU ray caster's methods (Embree where the wheel is
installed; Blender's BVH batched through Geometry Nodes; the per-ray BVHTree loop in 1
and ``--jobs`` processes) and of Cycles (CPU) for the synthetic face, the wall time of a linear transfer model build, and PRT vs local render ms.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from _common import as_loaded, package  # noqa: E402

package()
import bpy  # noqa: E402,F401

from momo_prt.blender import cycles_bake, raycast  # noqa: E402
from momo_prt.core.prt import embree as embree_raycast
from momo_prt.core.prt import transfer as tr
from momo_prt.core.model.mesh import vertex_normals
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer, PRTRenderer
from momo_prt.core.synthetic import synthesize
from momo_prt.core.prt.transfer_model import build


def rays_cast(normals, samples):
    return int(((normals @ tr.sphere_directions(samples).T) > 0).sum())


def main():
    """The benchmark as one linear script: its options, then each measurement printed as it is made."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--levels", default="medium,high")
    ap.add_argument("--samples", type=int, default=900)
    ap.add_argument("--cycles-samples", type=int, default=128)
    ap.add_argument("--tm-components", type=int, default=50)
    ap.add_argument("--tm-shapes", type=int, default=100)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=5, help="bakes per ray-cast figure (median)")
    ap.add_argument("--skip-tm", action="store_true")
    ap.add_argument("--skip-cycles", action="store_true")
    args = ap.parse_args()
    ones = lambda p, t, n: np.ones(len(p))  # noqa: E731
    for level in args.levels.split(","):
        m = as_loaded(synthesize(level, 0, ones).deluminated)
        n = vertex_normals(m.points, m.triangles)
        rays = rays_cast(n, args.samples)
        runs = [("embree (all cores)", dict(method="embree"))] if embree_raycast.available() else []
        runs += [("batch (Geometry Nodes, all cores)", dict(method="batch")),
                ("loop (BVHTree.ray_cast), 1 process", dict(method="loop"))]
        if args.jobs > 1:
            runs.append((f"loop (BVHTree.ray_cast), {args.jobs} processes", dict(method="loop", jobs=args.jobs)))
        for label, kw in runs:
            times = []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                raycast.bake_transfer(m.points, m.triangles, n, args.samples, 3, **kw)
                times.append(time.perf_counter() - t0)
            dt = statistics.median(times)
            print(f"CPU    {level:6s} {m.n_vertices:6d} vertices, {args.samples} directions: {dt:6.2f} s, "
                  f"{rays / dt / 1e6:.2f} M rays/s ({rays / 1e6:.1f} M rays; median of {args.repeat}), {label}",
                  flush=True)
        if not args.skip_cycles:
            t0 = time.perf_counter()
            cycles_bake.bake_transfer(m.points, m.triangles, samples=args.cycles_samples, bands=3)
            dt = time.perf_counter() - t0
            # Cycles shades every face corner (~6 per vertex), one BSDF-sampled ray per sample, 3 bakes
            corners = 3 * len(m.triangles)
            print(f"Cycles {level:6s} {m.n_vertices:6d} vertices, {args.cycles_samples} spp × 3 bakes: {dt:6.1f} s, "
                  f"{corners * args.cycles_samples * 3 / dt / 1e6:.2f} M corner-samples/s, "
                  f"{m.n_vertices * args.cycles_samples * 3 / dt / 1e6:.2f} M vertex-samples/s", flush=True)
    m = as_loaded(synthesize("medium", 0, ones).deluminated)
    if not args.skip_tm:
        with tempfile.TemporaryDirectory() as cache:
            def bake(p, t, nn):
                return raycast.bake_transfer(p, t, nn, args.samples, 3)
            t0 = time.perf_counter()
            tm = build(m, args.tm_components, args.tm_shapes, bake, 3, args.samples, "bvh", cache_dir=cache)
            print(f"transfer model 6k, K={args.tm_components}, M={args.tm_shapes} (+{tm.held_out['samples']} held out),"
                  f" batched ray casts: {time.perf_counter() - t0:.0f} s; held-out rel. RMS transfer "
                  f"{tm.held_out['transferRelRMS']:.3f}, shading {tm.held_out['shadingRelRMS']:.3f}", flush=True)
    else:
        tm = build(m, 10, 12, lambda p, t, nn: tr.unoccluded_transfer(nn, 3), 3, 900, "analytic")
    rng = np.random.default_rng(0)
    seq = []
    for _ in range(63):
        L = np.zeros((9, 3))
        L[0] = 0.9
        L[1:] = 0.1 * rng.standard_normal((8, 3))
        seq.append(RenderParameter.default_square().with_image_size(ImageSize(128, 128)).with_pose(
            Pose(1.0, (0, 0, -1000), yaw=rng.normal(0, 0.3))).with_environment_map(SphericalHarmonicsLight(L))
            .with_momo(MoMoInstance(tuple(rng.normal(0, 0.5, 60)), tuple(rng.normal(0, 0.5, 40)))))
    for name, r in (("local", MoMoRenderer(m)), ("PRT", PRTRenderer(m, tm))):
        times = []
        for i, p in enumerate(seq):
            t0 = time.perf_counter()
            r.render(p)
            if i >= 3:
                times.append(time.perf_counter() - t0)
        r.render(seq[0])
        re = []
        for p in seq[3:]:
            q = seq[0].with_environment_map(p.environment_map)
            t0 = time.perf_counter()
            r.render(q)
            re.append(time.perf_counter() - t0)
        print(f"render 6k 128² {name:5s}: full {1000 * statistics.median(times):.2f} ms, "
              f"re-shade {1000 * statistics.median(re):.2f} ms (medians of 60)", flush=True)


if __name__ == "__main__":
    main()
