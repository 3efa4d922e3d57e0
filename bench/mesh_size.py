"""The fit's cost against the mesh's size: the built-in face at 6k, 24k and 53k vertices (BFM 2017's
size: ``synthesize("bfm-sized")``) beside ICT-FaceKit's face (9,409 vertices; 21,152 with its eyes
and mouth), per chain iteration and per mode-finder iteration.

    .venv/bin/python bench/mesh_size.py [ICT.h5] [--iterations 1000] [--mode-finder-iterations 10]
                                        [--size 256] [--json out.json]

Per model a target rendered from it (a random identity, N(0, 1) in its fitted shape modes, a frontal
pose turned 0.3 rad, a grey SH light, at ``--size``² over a flat background) with the landmarks the
camera sees, fitted as ``cli.py fit`` does but for the counts: the mode finder from one start
(``--mode-finder-iterations``, unsharpened) then ``--iterations`` chain iterations, one process
(``MOMO_PRT_JOBS=1``), one BLAS thread. Reported: vertices, face pixels, parameters, the chain's
iterations per second and ms per iteration, the mode finder's seconds per iteration (a
linearisation and its tried steps), each against ICT's (the issue "fast on real models": a 53k mesh
at ≤ 2× ICT's time per iteration).
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ["MOMO_PRT_JOBS"] = "1"

from _common import as_loaded, ict_model, package  # noqa: E402


def target(model, size, seed=0):
    from momo_prt.core.render.params import MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
    from momo_prt.core.render.renderer import MoMoRenderer
    rng = np.random.default_rng(seed)
    n = min(20, model.shape.rank)
    r = MoMoRenderer(model)
    L = np.zeros((9, 3))
    L[0], L[1:4] = 1.0, rng.normal(0, 0.2, (3, 1))
    p = RenderParameter.default_square().fit_to_image_size(size, size).with_pose(
        Pose(1.0, (0, 0, -1000), yaw=0.3)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance(tuple(rng.normal(0, 1, n)), ()))
    img = r.render(p)
    img[img[..., 3] == 0, :3] = 0.4
    img[..., 3] = 1.0
    return img, [lm for lm in r.render_landmarks(p, occlusion=True) if lm.visible]


def measure(name, model, a):
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.fitting.running.run import FitRun
    img, lms = target(model, a.size)
    o = FitOptions(iterations=a.iterations, landmark_iterations=300, mode_finder=True, mode_finder_starts=1,
                   mode_finder_iterations=a.mode_finder_iterations, mode_finder_sharpen=False, fit_size=None)
    setup = FitSetup(model, img, lms, o)
    run = FitRun(setup)
    phases, counts, last = {}, {}, time.perf_counter()
    for step in run.steps():
        now = time.perf_counter()
        phases[step.phase] = phases.get(step.phase, 0.0) + now - last
        counts[step.phase] = counts.get(step.phase, 0) + 1
        last = time.perf_counter()
    best = run.best
    blocks_size = None
    try:
        from momo_prt.core.fitting.mode.photo_system import PhotoSystem
        system = PhotoSystem(run.problem.photos[0].terms)
        blocks_size = int(system.blocks(best).size)
    except Exception:       # noqa: BLE001 — a count for the table only
        pass
    chain_s = phases.get("image", 0.0)
    mode_s = phases.get("mode", 0.0) + phases.get("polish", 0.0)
    mode_n = counts.get("mode", 0) + counts.get("polish", 0)
    return {"model": name, "vertices": int(model.shape.mean.size // 3),
            "face_pixels": int(setup.renderer.visibility(best).count), "parameters": blocks_size,
            "chain_it_per_s": round(counts.get("image", 0) / chain_s, 1) if chain_s else None,
            "chain_ms_per_it": round(1000 * chain_s / max(counts.get("image", 1), 1), 2),
            "mode_s_per_it": round(mode_s / mode_n, 3) if mode_n else None, "mode_iterations": mode_n}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("model", nargs="?", help="ICT-FaceKit converted (default: its test subset, converted once)")
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--mode-finder-iterations", type=int, default=10)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--levels", default="medium,high,bfm-sized")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    package()
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.synthetic import synthesize
    rows = [measure("ICT-FaceKit", read_model(a.model or ict_model()), a)]
    print(json.dumps(rows[-1]), flush=True)
    for level in a.levels.split(","):
        face = as_loaded(synthesize(level, 0, lambda p, t, n: np.ones(len(p))).face)
        rows.append(measure(f"built-in {level}", face, a))
        print(json.dumps(rows[-1]), flush=True)
    base = rows[0]
    for r in rows[1:]:
        r["chain_vs_ict"] = round(r["chain_ms_per_it"] / base["chain_ms_per_it"], 2)
        if r["mode_s_per_it"] and base["mode_s_per_it"]:
            r["mode_vs_ict"] = round(r["mode_s_per_it"] / base["mode_s_per_it"], 2)
    print("| model | vertices | face pixels | parameters | chain it/s | chain ms/it (× ICT) | mode finder s/it (× ICT) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['model']} | {r['vertices']:,} | {r['face_pixels']:,} | {r['parameters']} | {r['chain_it_per_s']} | "
              f"{r['chain_ms_per_it']} ({r.get('chain_vs_ict', 1.0)}) | {r['mode_s_per_it']} ({r.get('mode_vs_ict', 1.0)}) |")
    if a.json:
        json.dump(rows, open(a.json, "w"), indent=1)
    return rows


if __name__ == "__main__":
    main()
