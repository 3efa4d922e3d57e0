"""Fit benchmark: iterations per second and cost per proposal type.

    ./run bench fit [--iterations 10000] [--level medium] [--repeats 1] [--chain-only] [--arms local0,…]

Fits a synthetic 128×128 target of the medium (6k) face with the local renderer and with
the PRT renderer (a transfer model of K = 50 shape and J = 5 expression components with random
slopes — the cost does not depend on what the transfer encodes), on one core; each without
and with 5 expression components (the ratio is printed). Iterations per second are the image
chain's own (its steps' time); the other stages of the default fit (pose, landmark chain, mode
finder, its sharpening and polish) are printed beside it.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402

import numpy as np  # noqa: E402
from _common import as_loaded, package  # noqa: E402

package()
from momo_prt.core.prt import transfer as tr
from momo_prt.core.fitting.pipeline.fitter import fit_steps  # noqa: E402
from momo_prt.core.fitting.problem.options import FitOptions  # noqa: E402
from momo_prt.core.fitting.problem.setup import FitSetup  # noqa: E402
from momo_prt.core.model.mesh import vertex_normals
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer
from momo_prt.core.synthetic import synthesize
from momo_prt.core.model.transfer_model import LinearTransferModel, model_fingerprint


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=10000)
    ap.add_argument("--level", default="medium")
    ap.add_argument("--repeats", type=int, default=1, help="fits per arm, the arms alternated; medians reported")
    ap.add_argument("--chain-only", action="store_true", help="the image chain alone (no mode finder before it)")
    ap.add_argument("--arms", default="local0,local5,PRT0,PRT5", help="of local0, local5, PRT0, PRT5")
    args = ap.parse_args()
    face = as_loaded(synthesize(args.level, 0, lambda p, t, n: np.ones(len(p))).face)
    rng = np.random.default_rng(0)
    L = np.zeros((9, 3))
    L[0], L[1], L[3] = [1.0, 0.9, 0.8], [0.3, 0.25, 0.2], [-0.3, -0.25, -0.2]
    truth = RenderParameter.default_square().with_image_size(ImageSize(128, 128)).with_pose(
        Pose(1.0, (30, -20, -1000), yaw=0.4)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance(tuple(rng.normal(0, 1, 50)), tuple(rng.normal(0, 1, 30))))
    r = MoMoRenderer(face.truncate(50, 30))
    target = r.render(truth)
    target[..., 3] = 1.0
    lms = r.render_landmarks(truth)
    n = vertex_normals(face.points, face.triangles)
    T0 = tr.unoccluded_transfer(n, 3).astype(np.float32)
    T = rng.normal(0, 0.01, (50, face.n_vertices, 9)).astype(np.float32)
    tm = LinearTransferModel(T0, T, 3, model_fingerprint(face, 50))
    tm_e = LinearTransferModel(T0, T, 3, model_fingerprint(face, 50),
                               E=rng.normal(0, 0.01, (5, face.n_vertices, 9)).astype(np.float32))
    init = RenderParameter.default_square().with_image_size(ImageSize(128, 128))
    rates, cpu_rates = defaultdict(list), defaultdict(list)
    arms = {"local0": ("local", None, 0), "local5": ("local", None, 5), "PRT0": ("PRT", tm, 0), "PRT5": ("PRT", tm_e, 5)}
    for repeat in range(args.repeats):
        for arm in args.arms.split(","):
            name, transfer, n_expr = arms[arm]
            opts = FitOptions(iterations=args.iterations, seed=1, landmark_iterations=1000, n_expression=n_expr,
                              mode_finder=not args.chain_only)
            gen = fit_steps(FitSetup(face, target, lms, opts, transfer, init))
            per = defaultdict(list)
            phases = defaultdict(float)
            cpu = 0.0
            t_start = time.perf_counter()
            t_prev, c_prev = t_start, time.process_time()
            for step in gen:
                now, c_now = time.perf_counter(), time.process_time()
                phases[step.phase] += now - t_prev
                if step.phase == "image":
                    cpu += c_now - c_prev
                c_prev = c_now
                if step.phase == "image":
                    per[step.proposal].append(now - t_prev)
                t_prev = now
            total = phases["image"]
            rates[name, n_expr].append(args.iterations / total)
            cpu_rates[name, n_expr].append(args.iterations / cpu)
            others = ", ".join(f"{k} {v:.1f} s" for k, v in phases.items() if k != "image")
            print(f"{name:5s}, {n_expr} expression components: {args.iterations} image-chain iterations in {total:.1f} s = "
                  f"{args.iterations / total:.0f} it/s ({args.iterations / cpu:.0f} per CPU second; whole fit {time.perf_counter() - t_start:.1f} s: {others})")
            if repeat == args.repeats - 1:
                for k, v in sorted(per.items(), key=lambda kv: -sum(kv[1])):
                    print(f"        {k:16s} {len(v):6d} proposals, median {1000 * np.median(v):6.2f} ms, "
                          f"total {sum(v):6.1f} s")
    if args.repeats > 1:
        for key, v in rates.items():
            print(f"{key[0]:5s}, {key[1]} expression components: median {np.median(v):.0f} it/s over {len(v)} "
                  f"(range {min(v):.0f}–{max(v):.0f}); per CPU second {np.median(cpu_rates[key]):.0f}")
    rates = {k: float(np.median(v)) for k, v in rates.items()}

    for name in ("local", "PRT"):
        if (name, 5) not in rates or (name, 0) not in rates:
            continue
        print(f"{name}: with 5 expression components {rates[name, 5] / rates[name, 0]:.2f}× the iterations/s "
              "without")


if __name__ == "__main__":
    main()
