"""The mode finder against the reference's chain alone, side by side on noise-free in-model targets.

    .venv/bin/python bench/mode_finder.py [--targets 12] [--seed 7] [--iterations 10000] [--jobs 2]
                                          [--variant in-model|out-of-model]
                                          [--plot docs/images/time_to_quality.png] [--json out.json]
                                          [--options JSON]

Targets: ``core.uncertainty.posterior.calibration_targets`` (the built-in face, low mesh, 10 shape /
10 colour components, no expression; coefficients N(0, 1), yaw ±0.6, pitch ±0.15, random SH
light, 128²), rounded to 8 bits as a PNG would be; landmarks exact. Per target two fits with the
same seed: the mode finder off with ``--iterations`` image iterations (the reference's chain,
today's default before the mode finder) and the default (the mode finder, the default chain length, the
polish; with ``--unsharpened`` also the mode finder without its sharpening). Along each fit the best state's image error (mean RGB distance
over the face) and shape error (mean vertex distance, mm) are taken at every mode-finder step and
every 250 image iterations, against the fit's own wall time (the measuring itself not counted).

Prints per target and a summary (medians, worst, failures = shape error > 3 mm, wall time), the
image error relative to the truth's (8-bit rounding). ``--plot``: time to quality, median image error / truth's against seconds, both ways.

``--variant out-of-model``: targets the fitted model cannot represent exactly — rendered with 20
shape and 20 colour components (10 of each fitted), over a real background (the top right
128² of the astronaut photo: ``tools/fetch_astronaut.py`` fetches it into .cache/data), with
sensor noise (σ = 0.01 per channel) before the 8-bit rounding; errors against that truth.
"""
from __future__ import annotations

import argparse
import json
import time

from _common import package

CHECK_EVERY = 250


def one_fit(model, target, mode_finder, iterations, seed=0, truth_model=None, sharpen=True, image_evidence=True,
            extra=None):
    """A fit of one target; returns its curve [(seconds, image error, shape error)] and totals
    (errors against the truth rendered with ``truth_model``, by default ``model``)."""
    from momo_prt.core.fitting.problem.metrics import avg_image_error, ground_truth_errors
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.render.renderer import MoMoRenderer
    from momo_prt.core.fitting.running.run import FitRun
    from momo_prt.core.fitting.problem.setup import FitSetup
    img, lms, truth = target
    o = FitOptions(iterations=iterations, n_shape=10, n_color=10, n_expression=0, seed=seed, mode_finder=mode_finder,
                   mode_finder_sharpen=sharpen, image_evidence=image_evidence, **(extra or {}))
    setup = FitSetup(model, img, lms, o)
    run = FitRun(setup)
    curve, measuring = [], 0.0
    start = time.perf_counter()

    def check(best):
        nonlocal measuring
        t0 = time.perf_counter()
        e = ground_truth_errors(setup.view_renderer, best, truth, img, truth_model)
        curve.append((t0 - start - measuring, e["avgImageError"], e["avgShapeError"]))
        measuring += time.perf_counter() - t0
    for step in run.steps():
        if step.phase in ("mode", "sharpen", "init") or (step.phase == "image" and step.iteration % CHECK_EVERY == 0):
            check(step.best)
    seconds = time.perf_counter() - start - measuring
    truth_render = MoMoRenderer(truth_model) if truth_model is not None else setup.view_renderer
    truth_error = avg_image_error(truth_render.render(truth), img)
    final = ground_truth_errors(setup.view_renderer, run.result.best, truth, img, truth_model)
    return {"curve": curve, "seconds": seconds, "truth_image_error": truth_error,
            "image_error": final["avgImageError"], "shape_error": final["avgShapeError"],
            "mode_steps": run.result.acceptance.get("mode:steps"), "image_temperature": run.result.image_temperature}


def out_of_model_targets(truth_model, count, seed):
    """Targets of ``truth_model`` (as ``calibration_targets``) over the astronaut photo's top right
    128², with N(0, 0.01²) sensor noise, rounded to 8 bits."""
    import os
    import numpy as np
    import matplotlib.image
    from momo_prt.core.uncertainty.posterior import calibration_targets
    photo = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".cache", "data", "astronaut.png")
    if not os.path.exists(photo):
        raise SystemExit(f"{photo} not found: run tools/fetch_astronaut.py first")
    background = np.asarray(matplotlib.image.imread(photo), np.float64)[:128, -128:, :3]
    rng = np.random.default_rng(seed + 1)
    out = []
    for img, lms, truth in calibration_targets(truth_model, count, seed):
        from momo_prt.core.render.renderer import MoMoRenderer
        mask = MoMoRenderer(truth_model).render(truth)[..., 3] == 1
        img = img.copy()
        img[~mask, :3] = background[~mask]
        img[..., :3] = np.clip(img[..., :3] + rng.normal(0, 0.01, img[..., :3].shape), 0, 1)
        out.append((np.round(img * 255) / 255, lms, truth))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--targets", type=int, default=12)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--iterations", type=int, default=10000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--variant", choices=("in-model", "out-of-model"), default="in-model")
    ap.add_argument("--plot", default="")
    ap.add_argument("--json", default="")
    ap.add_argument("--unsharpened", action="store_true",
                    help="also the mode finder without its sharpening (--no-mode-finder-sharpen)")
    ap.add_argument("--evidence-off", action="store_true",
                    help="also the chain alone with every pixel independent evidence (--no-image-evidence)")
    ap.add_argument("--chain-only", action="store_true", help="the chain alone (no mode-finder fits)")
    ap.add_argument("--options", default="{}", help="more FitOptions of the mode-finder fits, as JSON "
                    "(e.g. '{\"mode_finder_focal_sdev\": 0.25}')")
    a = ap.parse_args()
    extra = __import__("json").loads(a.options)
    package()
    import numpy as np
    from momo_prt.core.synthetic import synthesize
    from momo_prt.core.uncertainty.posterior import calibration_targets
    face = synthesize("low", 0, lambda p, t, n: 0.75 + 0.25 * np.tanh(n[:, 2])).face
    model = face.truncate(10, 10, 0).neutral()
    truth_model = None
    if a.variant == "in-model":
        targets = [(np.round(img * 255) / 255, lms, truth) for img, lms, truth in
                   calibration_targets(model, a.targets, a.seed)]
    else:
        truth_model = face.truncate(20, 20, 0).neutral()
        targets = out_of_model_targets(truth_model, a.targets, a.seed)

    def work(k):
        out = {"off": one_fit(model, targets[k], False, a.iterations, truth_model=truth_model)}
        if not a.chain_only:
            out["on"] = one_fit(model, targets[k], True, None, truth_model=truth_model, extra=extra)
        if a.evidence_off:
            out["evidence-off"] = one_fit(model, targets[k], False, a.iterations, truth_model=truth_model,
                                          image_evidence=False)
        if a.chain_only:
            return out
        if a.unsharpened:
            out["unsharpened"] = one_fit(model, targets[k], True, None, truth_model=truth_model, sharpen=False,
                                         extra=extra)
        return out
    if a.jobs > 1:
        import sys
        sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1] / "tests"))
        from conftest import in_two_processes_of_one_thread
        rows = in_two_processes_of_one_thread(work, list(range(len(targets))))
    else:
        rows = [work(k) for k in range(len(targets))]
    arms = [key for key in ("off", "evidence-off", "unsharpened", "on") if key in rows[0]]
    print("| target | " + " | ".join(f"{key}: image / truth's | {key}: shape mm | {key}: s" for key in arms) + " |")
    print("|---|" + "---|---|---|" * len(arms))
    table = {key: [] for key in arms}
    for k, r in enumerate(rows):
        t = r["off"]["truth_image_error"]
        for key in arms:
            table[key].append((r[key]["image_error"] / t, r[key]["shape_error"], r[key]["seconds"]))
        print(f"| {k} | " + " | ".join(f"{x:.2f} | {y:.3f} | {z:.1f}" for x, y, z in
                                      (table[key][-1] for key in arms)) + " |")
    print()
    print("| fit | median image / truth's | median shape mm | worst shape mm | failures (> 3 mm) | median s |")
    print("|---|---|---|---|---|---|")
    from momo_prt.core.fitting.problem.options import FitOptions
    after = f"{FitOptions(mode_finder=True).resolved(1).chain_iterations:,}"
    names = {"off": f"mode finder off, {a.iterations} iterations (the reference's chain)",
             "evidence-off": f"mode finder off, {a.iterations} iterations, every pixel independent (--no-image-evidence)",
             "unsharpened": f"mode finder without sharpening, {after} iterations and the polish",
             "on": f"mode finder on, {after} iterations and the polish"}
    for key, vals in table.items():
        v = np.array(vals)
        print(f"| {names[key]} | {np.median(v[:, 0]):.2f} | {np.median(v[:, 1]):.3f} | {v[:, 1].max():.3f} | "
              f"{int((v[:, 1] > 3).sum())} of {len(v)} | {np.median(v[:, 2]):.1f} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f)
    if a.plot:
        plot(rows, a.plot)


def plot(rows, path):
    """Median over targets of the best's image error / the truth's against seconds."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for key, label, colour in (("off", "Metropolis-Hastings alone (reference)", "tab:gray"),
                               ("on", "mode finder, then Metropolis-Hastings", "tab:blue")):
        end = max(r[key]["curve"][-1][0] for r in rows)
        grid = np.linspace(0, end, 200)
        curves = []
        for r in rows:
            t = np.array([c[0] for c in r[key]["curve"]])
            e = np.array([c[1] for c in r[key]["curve"]]) / r[key]["truth_image_error"]
            idx = np.searchsorted(t, grid, side="right") - 1
            curves.append(np.where(idx >= 0, e[np.maximum(idx, 0)], np.nan))
        ax.plot(grid, np.nanmedian(np.array(curves), 0), label=label, color=colour)
    ax.axhline(1.5, color="tab:red", lw=0.8, ls="--", label="1.5 × the truth's")
    ax.set_yscale("log")
    ax.set_xlabel("seconds (one fit, 2 fits at once on 2 cores)")
    ax.set_ylabel("image error / the truth's (median)")
    ax.set_title(f"Time to quality, {len(rows)} noise-free in-model targets")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)


if __name__ == "__main__":
    main()
