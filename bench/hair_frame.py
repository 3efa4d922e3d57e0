"""Where the truth is known, with hair framing the face: does the fit's camera walk to a fisheye,
and what does holding it do?

    .venv/bin/python bench/hair_frame.py PEOPLE ARMS_JSON [hair|clean]
    e.g. bench/hair_frame.py 2 '{"default": {}, "hold_distance": {"mode_finder_hold_distance": true}}'

ICT-FaceKit renders as ``bench/likeness.py`` makes them (all 40 identity modes rendered, 20
fitted, three blendshapes, a random light, the albedo at half its prior σ, the astronaut photo's
corner behind, noise σ 0.01, 8 bits, landmarks detected), yaw −0.3, 0, +0.3 per person, with a
dark hairdo painted over the top of the forehead, the temples and beside the face (``clean``:
without). Each fitted with 500 chain iterations and each arm's FitOptions. Per fit: the shape
error (mean vertex distance to the truth, mm) and the fitted focal length against the truth's.
"""
import json
import os
import sys
import time
import warnings

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from _common import REPO, ict_model, package  # noqa: E402

if len(sys.argv) < 3:
    sys.exit(__doc__)
package()
warnings.simplefilter("ignore")
from PIL import Image
from momo_prt.core.files.model_io import read_model
from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.fitting.running.run import run_fit
from momo_prt.core.detection import correspondence, detector
from momo_prt.core.model.rendered_parts import with_rendered_parts
from momo_prt.core.render.params import MoMoInstance, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer
people = int(sys.argv[1]); arms = json.loads(sys.argv[2]); hair_on = sys.argv[3] == "hair" if len(sys.argv) > 3 else True
model = read_model(ict_model())
photo = Image.open(os.path.join(REPO, ".cache", "data", "astronaut.png")).convert("RGB")
bg = np.asarray(photo.crop((0, 0, 180, 180)).resize((768, 768)), np.float64) / 255
r = MoMoRenderer(with_rendered_parts(model)); n_face = len(model.points)
rows = []
for person in range(people):
    rng = np.random.default_rng(500 + person)
    shape = rng.normal(0, 1, model.shape.rank); color = rng.normal(0, 0.5, model.color.rank)
    truth_pts = model.instance(shape, None).points[:n_face]
    for yaw in (-0.3, 0.0, 0.3):
        expr = np.zeros(model.expression.rank)
        expr[rng.choice(model.expression.rank, 3, replace=False)] = rng.uniform(0, 0.5, 3)
        L = np.zeros((9, 3)); L[0], L[1:4] = 1.0, rng.normal(0, 0.3, (3, 1))
        p = correspondence.view(model, yaw + rng.uniform(-0.1, 0.1))
        p = p.with_pose(p.pose.with_rotation(pitch=float(rng.normal(0, 0.08)))).with_environment_map(
            SphericalHarmonicsLight(L)).with_momo(MoMoInstance(tuple(shape), tuple(color), tuple(expr)))
        img = r.render(p); H, W = img.shape[:2]
        rgb = np.where(img[..., 3:] > 0, img[..., :3], bg[:H, :W])
        if hair_on:
            mask = img[..., 3] > 0
            ys, xs = np.nonzero(mask)
            cx, cy = xs.mean(), ys.mean(); w, h = np.ptp(xs), np.ptp(ys)
            yy, xx = np.mgrid[0:H, 0:W]
            inner = ((xx - cx) / (0.40 * w)) ** 2 + ((yy - (cy + 0.05 * h)) / (0.52 * h)) ** 2 < 1
            outer = ((xx - cx) / (0.62 * w)) ** 2 + ((yy - cy) / (0.66 * h)) ** 2 < 1
            hair = (~inner) & (yy < cy + 0.05 * h) & (mask | outer)
            tone = np.array([0.24, 0.15, 0.08]) * (1 + 0.25 * rng.normal(0, 1, (H, W, 1)))
            rgb = np.where(hair[..., None], np.clip(tone, 0, 1), rgb)
        rgb = np.round(np.clip(rgb + rng.normal(0, 0.01, rgb.shape), 0, 1) * 255) / 255
        lms = detector.detect(rgb, names=set(model.landmarks)).tlms()
        target = np.concatenate([rgb, np.ones((H, W, 1))], 2)
        for name, extra in arms.items():
            o = FitOptions(iterations=500, n_shape=20, n_color=model.color.rank, seed=1, **extra)
            t0 = time.perf_counter()
            best = run_fit(FitSetup(model, target, lms, o)).best
            fit_pts = model.instance(best.momo.shape, None).points[:n_face]
            err = float(np.linalg.norm(fit_pts - truth_pts, axis=1).mean())
            row = {"person": person, "yaw": yaw, "arm": name, "shape_error": round(err, 3),
                   "focal_ratio": round(best.camera.focal_length / p.camera.focal_length, 3),
                   "s": round(time.perf_counter() - t0, 1)}
            rows.append(row); print(json.dumps(row), flush=True)
for name in arms:
    e = [x["shape_error"] for x in rows if x["arm"] == name]; f = [x["focal_ratio"] for x in rows if x["arm"] == name]
    print(name, "median shape", np.median(e), "mean", round(float(np.mean(e)), 3), "focal ratio median", np.median(f), "min", min(f))
