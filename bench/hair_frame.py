"""Where the truth is known, with hair framing the face: does the fit's camera walk to a fisheye,
and what does holding it do?

    .venv/bin/python bench/hair_frame.py PEOPLE ARMS_JSON [hair|clean] [SKIN_FIT_FOLDER]
    e.g. bench/hair_frame.py 2 '{"default": {}, "hold_distance": {"mode_finder_hold_distance": true}}'

ICT-FaceKit renders as ``bench/likeness.py`` makes them (all 40 identity modes rendered, 20
fitted, three blendshapes, a random light, the albedo at half its prior σ, the astronaut photo's
corner behind, noise σ 0.01, 8 bits, landmarks detected), yaw −0.3, 0, +0.3 per person, with a
dark hairdo painted over the top of the forehead, the temples and beside the face (``clean``:
without). Each fitted with 500 chain iterations and each arm's FitOptions. Per fit: the shape
error (mean vertex distance to the truth, mm) and the fitted focal length against the truth's.

With ``HAIR_FRAME_LENS=spread`` each render's lens is drawn log-uniform in ×0.4…×2.5 of the fit's
initial one (the camera as much further away: the face the same size), else it is the initial one.

SKIN_FIT_FOLDER: a ``cli.py fit`` of the astronaut photo with the same model (e.g. one
``bench/real_photos.py`` wrote). Its photo's detail is carried onto every render's albedo: per face
vertex the photo's colour over the fit's rendering there (where the fit sees the vertex; clipped to
0.4–2.5), times the render's own albedo — her eyebrows, lips, freckles, highlights and the hair over
her forehead, which no colour model of the fit holds. The renders are then out of model as a photo
is (the image temperature T > 1), with the truth known.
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
skin_fit = sys.argv[4] if len(sys.argv) > 4 else None
model = read_model(ict_model())
photo = Image.open(os.path.join(REPO, ".cache", "data", "astronaut.png")).convert("RGB")


def photo_detail(folder):
    """Per face vertex (N, 3): the astronaut photo's colour over the fit's rendering at the vertex
    (1 where the fit does not see it)."""
    from momo_prt.core.files.params_io import read_rps
    from momo_prt.core.render import projection
    fit = read_rps(os.path.join(folder, "fit.rps"))
    fit = fit.with_momo(fit.momo.copy_with(color=tuple(fit.momo.color[:model.color.rank])))
    fr = MoMoRenderer(model)
    rendering = fr.render(fit)
    rendered = rendering[..., :3]
    img = np.asarray(photo, np.float64) / 255
    pts, _ = fr.shape(fit.momo)
    win = projection.project(fit, pts)
    seen = fr.vertex_visibility(fit)
    x = np.clip(np.round(win[:, 0]).astype(int), 0, img.shape[1] - 1)
    y = np.clip(np.round(win[:, 1]).astype(int), 0, img.shape[0] - 1)
    ratio = img[y, x] / np.maximum(rendered[y, x], 1e-3)
    covered = rendering[y, x, 3] > 0
    return np.where((seen & covered)[:, None], np.clip(ratio, 0.4, 2.5), 1.0)


detail = photo_detail(skin_fit) if skin_fit else None
bg = np.asarray(photo.crop((0, 0, 180, 180)).resize((768, 768)), np.float64) / 255
r = MoMoRenderer(with_rendered_parts(model)); n_face = len(model.points)
rows = []
for person in range(int(os.environ.get("HAIR_FRAME_FIRST", "0")), people):    # HAIR_FRAME_FIRST: skip the first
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
        if os.environ.get("HAIR_FRAME_LENS") == "spread":    # the truth's lens log-uniform in ×0.4…×2.5 of the
            k = float(np.exp(rng.uniform(np.log(0.4), np.log(2.5))))   # fit's init, the camera as much further
            t = p.pose.translation
            p = p.with_camera(p.camera.copy_with(focal_length=p.camera.focal_length * k)).with_pose(
                p.pose.with_translation((t[0], t[1], t[2] * k)))
        if detail is None:
            img = r.render(p)
        else:           # the albedo with the photo's detail: a colour model of that albedo, at its mean
            from dataclasses import replace
            albedo = np.clip(model.colors(color) * detail, 0, 1)
            skinned = replace(model, color=replace(model.color, mean=albedo.reshape(-1)))
            img = MoMoRenderer(with_rendered_parts(skinned)).render(
                p.with_momo(p.momo.copy_with(color=tuple(np.zeros(model.color.rank)))))
        H, W = img.shape[:2]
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
        if os.environ.get("HAIR_FRAME_RENDERS"):      # a folder: each render written there to look at
            os.makedirs(os.environ["HAIR_FRAME_RENDERS"], exist_ok=True)
            Image.fromarray((rgb * 255).astype(np.uint8)).save(
                os.path.join(os.environ["HAIR_FRAME_RENDERS"], f"person{person}_yaw{yaw:+.1f}.png"))
        lms = detector.detect(rgb, names=set(model.landmarks)).tlms()
        target = np.concatenate([rgb, np.ones((H, W, 1))], 2)
        for name, extra in arms.items():
            o = FitOptions(iterations=500, n_shape=20, n_color=model.color.rank, seed=1, **extra)
            t0 = time.perf_counter()
            result = run_fit(FitSetup(model, target, lms, o))
            best = result.best
            fit_pts = model.instance(best.momo.shape, None).points[:n_face]
            err = float(np.linalg.norm(fit_pts - truth_pts, axis=1).mean())
            row = {"person": person, "yaw": yaw, "arm": name, "shape_error": round(err, 3),
                   "focal_ratio": round(best.camera.focal_length / p.camera.focal_length, 3),
                   "T": result.image_temperature,
                   "s": round(time.perf_counter() - t0, 1)}
            rows.append(row); print(json.dumps(row), flush=True)
for name in arms:
    e = [x["shape_error"] for x in rows if x["arm"] == name]; f = [x["focal_ratio"] for x in rows if x["arm"] == name]
    print(name, "median shape", np.median(e), "mean", round(float(np.mean(e)), 3), "focal ratio median", np.median(f), "min", min(f))
