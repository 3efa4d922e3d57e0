"""The digest of a short fit, run in the checkout given as argv[1] (its own cli.py bootstrap): a
sha256 over fit.rps's document and the trace rows. argv[2]: "reference" (the checkout's defaults,
for commits before the mode finder existed), "off" (mode_finder=False), "on" (the mode finder
with its sharpening); argv[3] (optional) "blas-shading": the SH shading summed by BLAS's matrix
product, as before it was an einsum (the earlier commits' order of the sums). Written for every layout of the package since the mode finder's commit:
modules are looked up at their current place first, then at their earlier one; terms added
since (the exposure prior) are left out, the built-in face is the earlier one (its colour
model before the skin tones) and its target's colour drawn as before (not bounded)."""
import hashlib
import importlib
import json
import runpy
import sys


def module(*names):
    for name in names:
        try:
            return importlib.import_module(name)
        except ModuleNotFoundError:
            continue
    raise ModuleNotFoundError(names[0])


runpy.run_path(sys.argv[1] + "/cli.py")["load_package"]()
import numpy as np  # noqa: E402

if sys.argv[3:] == ["blas-shading"]:
    sh = module("momo_prt.core.render.sh")

    def blas_rows(normal_rows, coefficients):
        L = np.asarray(coefficients, np.float64).reshape(-1, 3)
        n = min(len(L), 9)
        return (sh.LAMBERT_KERNEL[:n, None] * L[:n]).T @ sh.basis_rows(normal_rows, n)
    sh.lambert_irradiance_rows = blas_rows

synthesize = module("momo_prt.core.synthetic", "momo_prt.core.model.synthetic").synthesize
calibration_targets = module("momo_prt.core.uncertainty.posterior").calibration_targets
FitOptions = module("momo_prt.core.fitting.problem.options", "momo_prt.core.fitting.options").FitOptions
FitSetup = module("momo_prt.core.fitting.problem.setup", "momo_prt.core.fitting.setup").FitSetup
FitRun = module("momo_prt.core.fitting.running.run", "momo_prt.core.fitting.run").FitRun
to_json = module("momo_prt.core.files.params_io").to_json

ao = lambda p, t, n: 0.75 + 0.25 * np.tanh(n[:, 2])      # noqa: E731
skin = {"skin_tones": False} if "skin_tones" in synthesize.__code__.co_varnames else {}   # the earlier colour model
model = synthesize("low", 0, ao, **skin).face.truncate(10, 10, 0).neutral()
unbounded = {"albedo_bounded": False} if "albedo_bounded" in calibration_targets.__code__.co_varnames else {}
img, lms, truth = calibration_targets(model, 2, 7, **unbounded)[0]
img = np.round(img * 255) / 255
flag = sys.argv[2]
extra = ({"mode_finder": False} if flag == "off" else
         {"mode_finder": True, "mode_finder_iterations": 6, "iterations": 120} if flag == "on" else {})
if "exposure_prior" in FitOptions.__dataclass_fields__:     # terms added since: off, for the same posterior
    extra["exposure_prior"] = False
if flag == "on" and "mode_finder_coarse" in FitOptions.__dataclass_fields__:    # the search at full size only
    extra["mode_finder_coarse"] = False
o = FitOptions(**{"iterations": 300, "landmark_iterations": 100, "n_shape": 10, "n_color": 10, "n_expression": 0,
                  **extra})
run = FitRun(FitSetup(model, img, lms, o), trace=True)
run.run()
doc = json.dumps(to_json(run.best), sort_keys=True) + json.dumps(run.rows, sort_keys=True, default=repr)
print(hashlib.sha256(doc.encode()).hexdigest())
