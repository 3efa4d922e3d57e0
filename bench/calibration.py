"""Calibrating the sampling's effective pixels (temperature T = image pixels / effective pixels):
how often the posterior's 2σ band covers the true surface of synthetic targets.

    .venv/bin/python bench/calibration.py [--targets 4] [--effective-pixels 1.6,16,160,1600]
                                          [--held-out 4] [--samples 100] [--fit-seeds 1,2,3]
                                          [--mode-finder]

Targets: the built-in face (low mesh, 10 shape / 10 colour components, no expression) with
random coefficients N(0, 1), yaw in ±0.6, pitch ±0.15, random SH light, rendered at 128²
(local renderer; fitted with the local model). Per target and temperature: a fit (1000 image
iterations) then the sampling phase (burn-in 2000, every 20th state); coverage = fraction of
vertex coordinates within 2σ of the posterior mean (nominal 0.954), placed frame
(core/uncertainty/posterior.py; in brackets the model frame's), Spearman ρ between per-vertex std and true
error, medians of std and error (mm), effective sample sizes of the shape coefficients (median), yaw
and distance. The temperature whose mean coverage is
closest to nominal is printed (by
effective pixels; at 128², 8 effective pixels is T = 2048); --held-out targets (other seeds) check it.

One fit per target is one realisation of the chains: the same targets with another fit seed (or
another BLAS thread count, which changes the rounding and so the chains' paths) cover quite
differently (8 effective pixels: per fit 0.35–1.0; most fits cover 1.0, about one in
five ends off along the perspective ridge), so use ≥ 10 targets (--targets 12: ≈ 6 min for two
temperatures). On these noiseless in-model targets coverage is flat in the temperature: it
measures the sampler's mixing (docs/results.md, Uncertainty). --fit-seeds
runs every target with each seed; coverage is then the mean over targets and seeds, and the
spread of the per-seed means is printed.
"""
from __future__ import annotations

import argparse
import json
import time

from _common import package


def targets(model, count, seed):
    from momo_prt.core.uncertainty.posterior import calibration_targets
    return calibration_targets(model, count, seed)


def run(model, target, temperature, samples, seed=1, mode_finder=False):
    import numpy as np
    from momo_prt.core.uncertainty import posterior as un
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.fitting.running.run import run_fit
    img, lms, truth = target
    o = FitOptions(iterations=1000, landmark_iterations=300, n_shape=10, n_color=10, n_expression=0, seed=seed,
                   samples=samples, sample_every=20, sample_burn_in=2000, sample_effective_pixels=temperature,
                   mode_finder=mode_finder)
    res = run_fit(FitSetup(model, img, lms, o))
    s = un.summarise(model, res.best, [res.samples])
    shape_ess = [un.effective_sample_size([[p.params.momo.shape[k] for p in res.samples]]) for k in range(len(truth.momo.shape))]
    return {**un.calibration(model, s, truth), "temperature": temperature, "ess_shape": float(np.median(shape_ess)),
            "ess_yaw": s.ess["yaw"], "ess_distance": s.ess["distance"]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--targets", type=int, default=4)
    ap.add_argument("--held-out", type=int, default=4)
    ap.add_argument("--effective-pixels", dest="temperatures", default="1.6,16,160,1600")
    ap.add_argument("--samples", type=int, default=100)
    ap.add_argument("--fit-seeds", default="1", help="comma-separated fit seeds: each target is fitted with each")
    ap.add_argument("--mode-finder", action="store_true", help="fits with the mode finder (the chain starts at the mode)")
    a = ap.parse_args()
    seeds = [int(x) for x in a.fit_seeds.split(",")]
    package()
    import numpy as np
    from momo_prt.core.synthetic import synthesize
    model = synthesize("low", 0, lambda p, t, n: 0.75 + 0.25 * np.tanh(n[:, 2])).face.truncate(10, 10, 0).neutral()
    temps = [float(t) for t in a.temperatures.split(",")]
    t0 = time.perf_counter()
    table = {T: [run(model, tg, T, a.samples, seed, a.mode_finder) for seed in seeds for tg in targets(model, a.targets, 100)]
             for T in temps}
    print(f"calibration targets: {a.targets}, fit seeds {seeds}, {time.perf_counter() - t0:.0f} s")
    print("| effective pixels | coverage (mean; model frame) | coverage per target (seed by seed) | Spearman ρ | median std (mm) "
          "| median error (mm) | ESS shape (median) / yaw / distance |")
    print("|---|---|---|---|---|---|---|")
    for T, rows in table.items():
        cov = [r["coverage"] for r in rows]
        model_cov = np.mean([r["model_frame"]["coverage"] for r in rows])
        print(f"| {T:g} | {np.mean(cov):.3f} ({model_cov:.3f}) | {' '.join(f'{c:.2f}' for c in cov)} | "
              f"{np.mean([r['rank_correlation'] for r in rows]):.2f} | {np.median([r['median_std'] for r in rows]):.3f}"
              f" | {np.median([r['median_error'] for r in rows]):.2f} | {np.median([r['ess_shape'] for r in rows]):.0f} / "
              f"{np.median([r['ess_yaw'] for r in rows]):.0f} / {np.median([r['ess_distance'] for r in rows]):.0f} |")
    if len(seeds) > 1:
        for T, rows in table.items():
            per_seed = [np.mean([r["coverage"] for r in rows[k * a.targets:(k + 1) * a.targets]]) for k in range(len(seeds))]
            print(f"effective pixels {T:g}: mean coverage per fit seed {' '.join(f'{c:.2f}' for c in per_seed)} "
                  f"(min {min(per_seed):.2f}, max {max(per_seed):.2f})")
    best = min(temps, key=lambda T: abs(np.mean([r["coverage"] for r in table[T]]) - 0.954))
    print(f"closest to nominal 0.954: T = {best:g}")
    if a.held_out:
        rows = [run(model, tg, best, a.samples, seed, a.mode_finder) for seed in seeds for tg in targets(model, a.held_out, 200)]
        cov = [r["coverage"] for r in rows]
        per_seed = [np.mean(cov[k * a.held_out:(k + 1) * a.held_out]) for k in range(len(seeds))]
        print(f"held-out targets at T = {best:g}: coverage {np.mean(cov):.3f} ({' '.join(f'{c:.2f}' for c in cov)}; "
              f"model frame {np.mean([r['model_frame']['coverage'] for r in rows]):.3f}), "
              f"ρ {np.mean([r['rank_correlation'] for r in rows]):.2f}; per fit seed "
              f"{' '.join(f'{c:.2f}' for c in per_seed)}")
    print(json.dumps({str(T): rows for T, rows in table.items()}))


if __name__ == "__main__":
    main()
