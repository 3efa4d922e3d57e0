"""Likeness as a number: do fits of one person's photos land nearer each other than fits of
different people?

    .venv/bin/python bench/likeness.py [MODEL.h5] [--people 5] [--fitted-modes 20] [--iterations 2000]
                                       [--variants chain,chain-outline,mode,landmarks,joint] [--exact-landmarks]
                                       (a variant ending in -evidence-off: --no-image-evidence;
                                       with +focal=S in it: --mode-finder-focal-sdev S)
                                       [--dense-lm-sdev PX] [--no-expressions] [--json out.json]
                                       [--figure likeness.png]

A test set anyone can make again: ``--people`` identities of the model (default ICT-FaceKit's test
subset, converted once: 40 identity modes) drawn N(0, 1) in all its identity modes, of which the fit
has the first ``--fitted-modes`` — each person lies partly outside the fitted model. Each person is
rendered three times (seeded): yaw −0.4, 0 and +0.4 rad (± 0.1), pitch N(0, 0.08²), a random SH
light (DC 1, first band N(0, 0.3²)), three random ARKit blendshapes at U(0, 0.5), the albedo drawn
from the model's colour prior at half its σ (N(0, 0.5²) in its colour modes, the same per person:
N(0, 1) in all forty at once gives grey and blue skin), eyes and mouth rendered; 512² over a crop of
the astronaut photo without her face (another per render), N(0, 0.01²) noise, 8 bits.
Landmarks are *detected* on each render, as on a photo. Each render is fitted alone (``cli.py fit``'s
defaults but for the components: ``--fitted-modes`` identity modes, the colour model's, every
blendshape). Variants: ``chain`` (the chain alone, the face's outline sliding), ``chain-outline``
(without the outline, ``contour=False``), ``mode`` (with the mode finder), ``landmarks`` (the landmark
stage alone: no image term), ``joint`` (each person's three renders fitted together, the defaults:
the mode finder on; reported also: how many photos' landmark error is no worse, within 0.05 px, than
their single fit's in each other variant run). ``--no-expressions``: the renders without blendshapes, fitted without
expressions (what the expressions cost the likeness). ``--exact-landmarks``: the truth's landmarks
(the same names as detected, placed by the renderer) instead of the detector's — what the detector
costs the likeness.

Reported per variant: the fraction of renders whose nearest other fit — mean vertex distance of
the fitted neutral identities (the face's vertices, model units) — is one of the same person's
(chance: 2 in 3·people − 1), and the same after each pair's best similarity (scale, rotation,
translation: the shape without its size); the fitted faces' size against the truth's (RMS radius
ratio: 10th, 50th, 90th percentile); the median distance between fits of one person and between fits of
different people; the median shape error against the truth (mean vertex distance, mm); per fitted
identity mode the slope of the fitted coefficient on the true one (1: recovered, 0: the mean) and
their correlation across renders (medians); the albedo error (mean RGB distance of the fitted
albedo from the true one over the face's vertices, in the photo's values: the light's and the
albedo's split), median; seconds.
"""
from __future__ import annotations

import argparse
import json
import os
import time
import warnings

import numpy as np

from _common import REPO, ict_model, package

VIEW_YAWS = (-0.4, 0.0, 0.4)
COLOR_SDEV = 0.5        # the albedo's coefficients: N(0, 1) in all 40 modes at once gives grey-blue skin
# parts of the astronaut photo without a face (x0, y0, x1, y1 of the 512² photo), each scaled to 768²
BACKGROUNDS = ((0, 0, 180, 180), (330, 0, 512, 260), (0, 330, 200, 512), (300, 300, 512, 512))


def targets(model, people, seed, background, expressions=True, exact=False):
    """[(person, render (512, 512, 4), true identity coefficients, TLMS landmarks, true colour
    coefficients)]; the landmarks
    detected on the render, or with ``exact`` the truth's own (the detector's names, placed by the
    renderer: the outline on the silhouette, hidden points marked unseen)."""
    from momo_prt.core.detection import correspondence, detector
    from momo_prt.core.model.rendered_parts import with_rendered_parts
    from momo_prt.core.render.params import MoMoInstance, SphericalHarmonicsLight
    from momo_prt.core.render.renderer import MoMoRenderer
    shown = with_rendered_parts(model)
    r = MoMoRenderer(shown)
    out = []
    for person in range(people):
        rng = np.random.default_rng(seed + person)
        shape = rng.normal(0, 1, model.shape.rank)
        color = rng.normal(0, COLOR_SDEV, model.color.rank)
        for view, yaw in enumerate(VIEW_YAWS):
            expr = np.zeros(model.expression.rank)
            expr[rng.choice(model.expression.rank, 3, replace=False)] = rng.uniform(0, 0.5, 3) if expressions else 0.0
            L = np.zeros((9, 3))
            L[0], L[1:4] = 1.0, rng.normal(0, 0.3, (3, 1))
            p = correspondence.view(model, yaw + rng.uniform(-0.1, 0.1))
            p = p.with_pose(p.pose.with_rotation(pitch=float(rng.normal(0, 0.08)))).with_environment_map(
                SphericalHarmonicsLight(L)).with_momo(MoMoInstance(tuple(shape), tuple(color), tuple(expr)))
            img = r.render(p)
            H, W = img.shape[:2]
            bg = background[int(rng.integers(len(background)))]
            y0, x0 = rng.integers(0, bg.shape[0] - H + 1), rng.integers(0, bg.shape[1] - W + 1)
            rgb = np.where(img[..., 3:] > 0, img[..., :3], bg[y0:y0 + H, x0:x0 + W])
            rgb = np.round(np.clip(rgb + rng.normal(0, 0.01, rgb.shape), 0, 1) * 255) / 255
            try:
                lms = detector.detect(rgb, names=set(model.landmarks)).tlms()
            except detector.NoFaceFound:
                print(f"person {person} view {view}: no face detected; left out", flush=True)
                continue
            if exact:
                lms = [l for l in r.render_landmarks(p, [l.name for l in lms], occlusion=True) if l.visible]
            out.append((person, np.concatenate([rgb, np.ones((H, W, 1))], 2), shape, lms, color))
    return out


def aligned_distance(a, b):
    """Mean vertex distance of ``b`` from ``a`` (n, 3) after the similarity (scale, rotation,
    translation) that best maps ``b`` onto ``a``: shape without size."""
    ca, cb = a - a.mean(0), b - b.mean(0)
    U, S, Vt = np.linalg.svd(cb.T @ ca)
    d = np.sign(np.linalg.det(U @ Vt))
    S[-1] *= d
    U[:, -1] *= d
    R = U @ Vt
    scale = S.sum() / (cb * cb).sum()
    return float(np.linalg.norm(scale * cb @ R - ca, axis=1).mean())


def nearest_same(D, who):
    """Per render, whether its nearest other (distance matrix ``D``) is of the same person."""
    D = D + np.diag(np.full(len(D), np.inf))
    return np.array([who[np.argmin(D[i])] == who[i] for i in range(len(D))])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("model", nargs="?")
    ap.add_argument("--people", type=int, default=5)
    ap.add_argument("--seed", type=int, default=500)
    ap.add_argument("--fitted-modes", type=int, default=20)
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--variants", default="chain,chain-outline,mode")
    ap.add_argument("--no-expressions", action="store_true",
                    help="targets without blendshapes, fitted without expressions (what expressions cost)")
    ap.add_argument("--exact-landmarks", action="store_true",
                    help="the truth's landmarks (rendered) instead of the detected ones")
    ap.add_argument("--dense-lm-sdev", type=float, help="the fit's dense landmark σ (px; default FitOptions')")
    ap.add_argument("--json")
    ap.add_argument("--figure")
    a = ap.parse_args()
    a.model = a.model or ict_model()
    package()
    warnings.simplefilter("ignore")
    from PIL import Image
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.fitting.running.run import run_fit
    from momo_prt.core.render.params import MoMoInstance
    from momo_prt.core.render.renderer import MoMoRenderer
    from momo_prt.core.fitting.problem.metrics import landmark_error
    model = read_model(a.model)
    photo = Image.open(os.path.join(REPO, ".cache", "data", "astronaut.png")).convert("RGB")
    background = [np.asarray(photo.crop(box).resize((768, 768)), np.float64) / 255 for box in BACKGROUNDS]
    t0 = time.perf_counter()
    renders = targets(model, a.people, a.seed, background, not a.no_expressions, a.exact_landmarks)
    print(f"{len(renders)} renders of {a.people} people in {time.perf_counter() - t0:.0f} s", flush=True)
    who = np.array([r[0] for r in renders])
    n_face = len(model.points)
    truth = [model.instance(r[2], None).points[:n_face] for r in renders]
    colour_renderer = MoMoRenderer(model)

    def albedo_of(color):
        """The face's albedo (n_face, 3) of colour coefficients ``color``."""
        return np.asarray(colour_renderer.colors(MoMoInstance((), tuple(color))), np.float64).reshape(-1, 3)[:n_face]
    results = {}
    for variant in a.variants.split(","):
        o = FitOptions(iterations=0 if variant == "landmarks" else a.iterations, n_shape=a.fitted_modes,
                       n_color=model.color.rank, seed=1,
                       mode_finder=variant.startswith("mode"), contour=variant != "chain-outline",
                       image_evidence=not variant.endswith("-evidence-off"),
                       mode_finder_focal_sdev=next((float(x[6:]) for x in variant.split("+") if x.startswith("focal=")),
                                                   FitOptions().mode_finder_focal_sdev),
                       n_expression=0 if a.no_expressions else None,
                       **({} if a.dense_lm_sdev is None else {"dense_lm_sdev": a.dense_lm_sdev}))
        fits, seconds, errors, coefficients, lm_errors = [], [], [], [], []
        if variant == "joint":          # each person's three renders fitted together (the defaults' mode finder)
            o = FitOptions(iterations=a.iterations, n_shape=a.fitted_modes, n_color=model.color.rank, seed=1,
                           n_expression=0 if a.no_expressions else None)
            fitted = {}
            for person in sorted(set(who.tolist())):
                ks = [k for k in range(len(renders)) if who[k] == person]
                setups = [FitSetup(model, renders[k][1], renders[k][3], o) for k in ks]
                t = time.perf_counter()
                states = run_fit(setups).best
                took = (time.perf_counter() - t) / len(ks)
                for k, st, setup in zip(ks, states, setups):
                    fitted[k] = (st, setup, took)
            jobs = [fitted[k] for k in range(len(renders))]
        else:
            jobs = None
        albedo_errors = []
        for k, (person, target, shape, lms, color) in enumerate(renders):
            t = time.perf_counter()
            if jobs is None:
                setup = FitSetup(model, target, lms, o)
                best = run_fit(setup).best
                seconds.append(time.perf_counter() - t)
            else:
                best, setup, took = jobs[k]
                seconds.append(took)
            fits.append(model.instance(best.momo.shape, None).points[:n_face])
            coefficients.append([round(float(c), 4) for c in best.momo.shape])
            errors.append(float(np.linalg.norm(fits[-1] - truth[k], axis=1).mean()))
            lm_errors.append(landmark_error(setup.renderer, best, setup.landmarks))
            fitted_albedo = albedo_of(best.momo.color)
            albedo_errors.append(float(np.linalg.norm(fitted_albedo - albedo_of(color), axis=1).mean()))
            print(json.dumps({"variant": variant, "render": k, "person": int(person), "shape_error": round(errors[-1], 3),
                              "landmark_error_px": round(lm_errors[-1], 2),
                              "albedo_error": round(albedo_errors[-1], 3), "seconds": round(seconds[-1], 1)}),
                  flush=True)
        F = np.stack(fits)
        D = np.array([[float(np.linalg.norm(F[i] - F[j], axis=1).mean()) for j in range(len(F))] for i in range(len(F))])
        same = nearest_same(D, who)
        DA = np.array([[aligned_distance(F[i], F[j]) for j in range(len(F))] for i in range(len(F))])
        same_aligned = nearest_same(DA, who)
        size = [float(np.sqrt(((f - f.mean(0)) ** 2).sum(1).mean() / ((t - t.mean(0)) ** 2).sum(1).mean()))
                for f, t in zip(fits, truth)]
        C = np.array(coefficients)
        Tc = np.array([r[2][:C.shape[1]] for r in renders])
        slope = (C * Tc).sum(0) / (Tc * Tc).sum(0)       # per fitted mode: fitted ≈ slope · true (1: no shrinkage)
        corr = [float(np.corrcoef(C[:, m], Tc[:, m])[0, 1]) for m in range(C.shape[1])]
        pairs = np.triu_indices(len(F), 1)
        one = who[pairs[0]] == who[pairs[1]]
        results[variant] = {"nearest_is_same_person": f"{int(same.sum())} of {len(same)}",
                            "fraction": round(float(same.mean()), 3),
                            "median_distance_same_person": round(float(np.median(D[pairs][one])), 3),
                            "median_distance_other_people": round(float(np.median(D[pairs][~one])), 3),
                            "median_shape_error": round(float(np.median(errors)), 3),
                            "median_albedo_error": round(float(np.median(albedo_errors)), 3),
                            "nearest_is_same_person_without_size": f"{int(same_aligned.sum())} of {len(same)}",
                            "coefficient_slope_modes_1_5_10_20": [round(float(slope[m]), 2) for m in (0, 4, 9, 19)
                                                                  if m < len(slope)],
                            "median_coefficient_slope": round(float(np.median(slope)), 2),
                            "median_coefficient_correlation": round(float(np.median(corr)), 2),
                            "size_ratio_to_truth": [round(float(np.percentile(size, q)), 3) for q in (10, 50, 90)],
                            "median_seconds": round(float(np.median(seconds)), 1),
                            "median_landmark_error_px": round(float(np.median(lm_errors)), 2),
                            "landmark_errors_px": [round(e, 2) for e in lm_errors], "distances": D.round(3).tolist(),
                            "coefficients": coefficients}
        print(json.dumps({k: v for k, v in results[variant].items() if k not in ("distances", "coefficients")}),
              flush=True)
    if "joint" in results:           # each photo's landmark error against its own single fit's
        for single in (v for v in results if v != "joint"):
            pairs = zip(results["joint"]["landmark_errors_px"], results[single]["landmark_errors_px"])
            results["joint"][f"photos_no_worse_than_{single}"] = f"{sum(j <= s + 0.05 for j, s in pairs)} of {len(renders)}"
    T = np.stack(truth)
    DT = np.array([[float(np.linalg.norm(T[i] - T[j], axis=1).mean()) for j in range(len(T))] for i in range(len(T))])
    chance = 2 / (len(renders) - 1)
    summary = {"renders": len(renders), "people": a.people, "chance": round(chance, 3),
               "truth_median_distance_other_people": round(float(np.median(DT[np.triu_indices(len(T), 1)][
                   who[np.triu_indices(len(T), 1)[0]] != who[np.triu_indices(len(T), 1)[1]]])), 3),
               "variants": {k: {m: v for m, v in r.items() if m not in ("distances", "coefficients")}
                            for k, r in results.items()}}
    print(json.dumps(summary, indent=1))
    if a.json:
        json.dump({**summary, "who": who.tolist(), "truth": [[round(float(c), 4) for c in r[2]] for r in renders],
                   "distances": {k: r["distances"] for k, r in results.items()},
                   "coefficients": {k: r["coefficients"] for k, r in results.items()}}, open(a.json, "w"), indent=1)
    if a.figure:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, axes = plt.subplots(1, len(results) + 1, figsize=(4 * (len(results) + 1), 4))
        for ax, (name, D) in zip(axes, [("truth", DT)] + [(k, np.array(r["distances"])) for k, r in results.items()]):
            ax.imshow(D, cmap="viridis")
            ax.set_title(f"{name}" + (f": {results[name]['nearest_is_same_person']}" if name in results else ""))
            ax.set_xticks(range(len(who)), who, fontsize=6)
            ax.set_yticks(range(len(who)), who, fontsize=6)
        fig.suptitle("mean vertex distance between fits (mm), renders ordered by person")
        fig.tight_layout()
        fig.savefig(a.figure, dpi=90)


if __name__ == "__main__":
    main()
