"""Fits of faces with things no model explains painted over them: dark glasses, strands of hair
over the forehead, a hand on the cheek — with and without the occlusion segmentation.

    .venv/bin/python bench/occlusions.py [--targets 6] [--seed 7] [--iterations 3000] [--jobs 2]
                                         [--no-image-evidence] [--figure docs/images/occlusions.png]
                                         [--json out.json]

Targets out of model, as ``bench/mode_finder.py --variant out-of-model`` makes them: the built-in
face (low mesh) rendered with 20 shape and 20 colour components (10 of each fitted), yaw ±0.6,
over the astronaut photo's top right corner, sensor noise σ 0.01, 8 bits, 128²; the landmarks
exact (all 40). Each target is fitted clean and with each occluder of
:mod:`core.experiments.occluders` painted on it, by the chain alone (``--iterations``; with
``--mode-finder`` the mode finder and its 2,000 chain iterations), with
``--no-segmentation`` and ``--segmentation``. Reported: the shape error (mean vertex distance to
the truth, mm) per target and the medians, the ratio occluded / clean, the worst; the figure
shows one target's occluded images, fits and segmentations.
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from _common import package

CONDITIONS = ("clean", "glasses", "hair", "hand")


def fit(model, truth_model, img, lms, truth, iterations, segmentation, seed=0, mode_finder=False, image_evidence=True):
    from momo_prt.core.fitting.problem.metrics import ground_truth_errors
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.fitting.running.run import FitRun
    o = FitOptions(iterations=None if mode_finder else iterations, n_shape=10, n_color=10, n_expression=0, seed=seed,
                   mode_finder=mode_finder, segmentation=segmentation, image_evidence=image_evidence)
    setup = FitSetup(model, img, lms, o)
    run = FitRun(setup)
    result = run.run()
    e = ground_truth_errors(setup.view_renderer, result.best, truth, img, truth_model)
    seg = result.segmentations[0] if result.segmentations else None
    return {"shape_error": e["avgShapeError"], "image_error": e["avgImageError"],
            "render": setup.view_renderer.render(result.best),
            "segmentation": None if seg is None else seg.face_probability}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--targets", type=int, default=6)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--iterations", type=int, default=3000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--mode-finder", action="store_true",
                    help="the mode finder and its default 2,000 chain iterations instead of the chain alone")
    ap.add_argument("--no-image-evidence", action="store_true", help="every pixel independent (--no-image-evidence)")
    ap.add_argument("--figure", default="")
    ap.add_argument("--json", default="")
    a = ap.parse_args()
    package()
    from momo_prt.core.synthetic import synthesize
    from momo_prt.core.experiments.occluders import OCCLUDERS
    from mode_finder import out_of_model_targets
    face = synthesize("low", 0, lambda p, t, n: 0.75 + 0.25 * np.tanh(n[:, 2])).face
    model = face.truncate(10, 10, 0).neutral()
    truth_model = face.truncate(20, 20, 0).neutral()
    targets = out_of_model_targets(truth_model, a.targets, a.seed)
    jobs = []
    for k, (img, lms, truth) in enumerate(targets):
        at = {lm.name: lm.point[:2] for lm in lms}
        for cond in CONDITIONS:
            painted = img if cond == "clean" else OCCLUDERS[cond](img, at)
            painted = np.round(np.clip(painted, 0, 1) * 255) / 255
            for seg in (False, True):
                jobs.append((k, cond, seg, painted, lms, truth))

    def work(job):
        k, cond, seg, painted, lms, truth = job
        return fit(model, truth_model, painted, lms, truth, a.iterations, seg, mode_finder=a.mode_finder,
                   image_evidence=not a.no_image_evidence)
    if a.jobs > 1:
        import sys
        sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1] / "tests"))
        from conftest import in_two_processes_of_one_thread
        results = in_two_processes_of_one_thread(work, jobs)
    else:
        results = [work(j) for j in jobs]
    table = {}
    for (k, cond, seg, *_), r in zip(jobs, results):
        table[(k, cond, seg)] = r
    print("| target | " + " | ".join(f"{c} {'seg' if s else 'no seg'} mm" for c in CONDITIONS for s in (False, True)) + " |")
    print("|---|" + "---|" * (2 * len(CONDITIONS)))
    for k in range(len(targets)):
        print(f"| {k} | " + " | ".join(f"{table[(k, c, s)]['shape_error']:.2f}" for c in CONDITIONS
                                      for s in (False, True)) + " |")
    print()
    print("| condition | segmentation | median shape mm | worst mm | median ratio to clean (same arm) |")
    print("|---|---|---|---|---|")
    summary = {}
    for c in CONDITIONS:
        for s in (False, True):
            v = np.array([table[(k, c, s)]["shape_error"] for k in range(len(targets))])
            clean = np.array([table[(k, "clean", s)]["shape_error"] for k in range(len(targets))])
            summary[f"{c}:{'seg' if s else 'noseg'}"] = {"median": float(np.median(v)), "worst": float(v.max()),
                                                         "ratio": float(np.median(v / clean))}
            print(f"| {c} | {'on' if s else 'off'} | {np.median(v):.2f} | {v.max():.2f} | {np.median(v / clean):.2f} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"table": {f"{k}:{c}:{s}": {"shape_error": r["shape_error"], "image_error": r["image_error"]}
                                 for (k, c, s), r in table.items()}, "summary": summary}, f, indent=1)
    if a.figure:
        figure(a.figure, jobs, table)


def figure(path, jobs, table, k=0):
    """One target: per condition the painted target, the fit without and with the segmentation
    over it, and the segmentation."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    painted = {c: j[3] for j in jobs if j[0] == k for c in [j[1]]}
    fig, axes = plt.subplots(len(CONDITIONS), 4, figsize=(8, 2.1 * len(CONDITIONS)))
    for row, c in enumerate(CONDITIONS):
        img = painted[c][..., :3]
        cells = [(img, "target")]
        for s in (False, True):
            r = table[(k, c, s)]
            over = np.where(r["render"][..., 3:] > 0, r["render"][..., :3], img * 0.4)
            cells.append((over, f"{'with' if s else 'no'} segmentation: {r['shape_error']:.2f} mm"))
        seg = table[(k, c, True)]["segmentation"]
        cells.append((np.repeat(seg[..., None], 3, 2) if seg is not None else img * 0, "segmentation (white: face)"))
        for ax, (im, title) in zip(axes[row], cells):
            ax.imshow(np.clip(im, 0, 1))
            ax.set_title(title, fontsize=7)
            ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print("figure:", path)


if __name__ == "__main__":
    main()
