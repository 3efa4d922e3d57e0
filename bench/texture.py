"""De-lit textures of the built-in face: local vs PRT de-lighting, with the true parameters and
after real fits (PRT fit → PRT de-lighting; local fit of the standard model → local de-lighting),
per region; and the cost of the layout and the bake by mesh size.

    .venv/bin/python bench/texture.py [--level medium] [--iterations 2000] [--size 512]

Target: the built-in face (occlusion baked with Embree, 400 rays) rendered with PRT under a light
from above-left at 200². Errors: mean |de-lit − true albedo| over the texels the photo shows
(photo weight > 0.9), per region (eye sockets, nose sides, under the chin: 3D distance from the
landmarks) and over the self-shadowed texels (PRT shading < 0.85 × local shading).
Writes bench_texture.png (target | true albedo | local | PRT | difference) into .cache/bench.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time

from _common import cache_dir, package


def main():
    """The benchmark as one linear script: its options, then each measurement printed as it is made."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--level", default="medium", choices=("low", "medium", "high"))
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    package()
    import numpy as np
    from momo_prt.core.texture import photo_texture as tx
    from momo_prt.core.prt import transfer as tr
    from momo_prt.core.texture import uv as uvm
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.fitting.running.run import run_fit
    from momo_prt.core.render.params import SphericalHarmonicsLight
    from momo_prt.core.files.png import write_png
    from momo_prt.core.prt.rays import embree_transfer
    from momo_prt.core.render.renderer import MoMoRenderer, PRTRenderer
    from momo_prt.core.synthetic import photo_target, synthesize
    from momo_prt.core.prt.transfer_model import build
    from momo_prt.core.render import shading_modes as inspect

    def ao(p, t, n):
        return tr.ambient_occlusion(embree_transfer(p, t, n, 400, 3))
    pair = synthesize(a.level, 0, ao)
    K = 10
    delum, standard = pair.deluminated.truncate(K, K, 0).neutral(), pair.face.truncate(K, K, 0).neutral()
    t0 = time.perf_counter()
    tm = build(delum, 6, 14, lambda p, t, n: embree_transfer(p, t, n, 400, 3), backend="embree", seed=0)
    print(f"transfer model: {time.perf_counter() - t0:.1f} s")
    _, _, truth = photo_target(delum, 200, K)
    L = np.zeros((9, 3))
    L[0], L[1], L[2], L[3] = [1.0, 0.95, 0.9], [0.55, 0.5, 0.45], [0.25, 0.25, 0.25], [-0.35, -0.3, -0.3]
    truth = truth.with_environment_map(SphericalHarmonicsLight(L))
    target = PRTRenderer(delum, tm).render(truth)
    landmarks = MoMoRenderer(delum).render_landmarks(truth)
    target[target[..., 3] == 0, :3] = [0.35, 0.4, 0.45]
    target[..., 3] = 1.0

    uv = uvm.layout_for(delum)
    S = a.size
    gt = tx.vertex_texture(uv, delum.triangles, delum.colors(truth.momo.color), S)
    shadow = tx.vertex_texture(uv, delum.triangles, inspect.vertex_shading(delum, truth, "SHADOWING", tm).mean(1)[:, None],
                               S)[..., 0]
    P = delum.shape_points()
    lm = {n: P[delum.landmarks[n].vertex] for n in delum.landmarks}

    def near(names, radius):
        d = np.min([np.linalg.norm(P - lm[n], axis=1) for n in names], axis=0)
        return tx.vertex_texture(uv, delum.triangles, (d < radius)[:, None].astype(float), S)[..., 0] > 0.5
    chin = lm["center.chin.tip"]
    under = ((P[:, 1] < chin[1]) & (np.linalg.norm(P - chin, axis=1) < 30))[:, None].astype(float)
    regions = {"eye sockets": near(["left.eye.corner_inner", "right.eye.corner_inner", "left.eye.top",
                                    "right.eye.top"], 10.0),
               "nose sides": near(["left.nose.wing.outer", "right.nose.wing.outer"], 9.0),
               "under the chin": tx.vertex_texture(uv, delum.triangles, under, S)[..., 0] > 0.5,
               "self-shadowed": shadow < 0.85}

    def errors(albedo, weight):
        seen = weight > 0.9
        e = np.abs(albedo - gt).mean(2)
        out = {"all seen": float(e[seen].mean())}
        for name, m in regions.items():
            m = m & seen
            out[name] = float(e[m].mean()) if m.sum() >= 10 else None
        return out

    rows = {}
    ft = tx.bake(delum, truth, target, uv, tm, tx.TextureOptions(size=S))
    rows["true params, local de-lighting"] = errors(ft.albedo_local, ft.weight)
    rows["true params, PRT de-lighting"] = errors(ft.albedo_prt, ft.weight)
    images = [target[..., :3], gt, ft.albedo_local, ft.albedo_prt, ft.delighting_difference()]

    for label, model, transfer in (("local fit, local de-lighting", standard, None),
                                   ("PRT fit, PRT de-lighting", delum, tm)):
        setup = FitSetup(model, target, landmarks, FitOptions(iterations=a.iterations, landmark_iterations=500,
                                                               n_shape=K, n_color=K, n_expression=0, seed=1), transfer)
        t0 = time.perf_counter()
        result = run_fit(setup)
        fit = setup.to_photo(result.best)
        ftf = tx.bake(model, fit, target, uv, transfer, tx.TextureOptions(size=S))
        rows[label] = {**errors(ftf.albedo, ftf.weight), "fit seconds": round(time.perf_counter() - t0, 1)}

    names = ["all seen", *regions]
    print(f"\nmean |de-lit − true albedo| ({a.level} mesh, {delum.n_vertices} vertices, {S}² texels, "
          f"{a.iterations} fit iterations)")
    print(f"| {'':32} | " + " | ".join(f"{n:>14}" for n in names) + " |")
    print("|" + "-" * 34 + "|" + "|".join("-" * 16 for _ in names) + "|")
    for label, r in rows.items():
        print(f"| {label:32} | " + " | ".join(f"{r[n]:14.4f}" if r[n] is not None else f"{'–':>14}" for n in names)
              + " |")
    # cost
    print("\ncost (median of %d):" % a.repeat)
    for level in ("low", "medium", "high"):
        face = synthesize(level, 0, lambda p, t, n: 0.75 + 0.25 * np.tanh(n[:, 2])).deluminated.truncate(K, K, 0)
        face = face.neutral()
        ts = []
        for _ in range(a.repeat):
            t = time.perf_counter()
            lay = uvm.unwrap(face.shape_points(), face.triangles)
            ts.append(time.perf_counter() - t)
        img, _, p = photo_target(face, 512, K)
        tb = []
        for _ in range(a.repeat):
            t = time.perf_counter()
            tx.bake(face, p, img, lay, None, tx.TextureOptions(size=1024))
            tb.append(time.perf_counter() - t)
        st = uvm.layout_statistics(face.shape_points(), face.triangles, lay)
        print(f"  {level:6} {face.n_vertices:6d} vertices: layout {statistics.median(ts):.3f} s, bake 1024² "
              f"{statistics.median(tb):.3f} s; flipped {st['flipped']}, area ratio median "
              f"{st['area_ratio_median']:.2f} (p05 {st['area_ratio_p05']:.2f}, p95 {st['area_ratio_p95']:.2f})")
    strip = np.concatenate([np.asarray(im)[..., :3] if im.shape[0] == S else
                            np.asarray(im)[np.linspace(0, im.shape[0] - 1, S).astype(int)][:, np.linspace(
                                0, im.shape[1] - 1, S).astype(int)][..., :3] for im in images], axis=1)
    out = os.path.join(cache_dir(), "bench_texture.png")
    write_png(out, strip)
    print(f"\nwrote {out}")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
