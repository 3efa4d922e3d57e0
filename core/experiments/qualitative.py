"""The tutorial's qualitative experiment: fit one real photo with the PRT model and with the
local model from the same init and settings, and compare what each explains with shape and
light versus what it paints into the albedo.

Settings as the tutorial's (the FitOptions defaults): pose initialisation, distance and focal
length fitted, 50 shape / 30 colour components, σ_pixel 0.043, σ_landmark 2 px, the SH light
optimiser.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from ..detection import detector
from ..files import strict_json
from ..files.atomic import atomic_write_text
from ..files.params_io import read_rps, to_json
from ..fitting.problem.options import FitOptions
from ..fitting.running.run import FitRun
from ..fitting.problem.setup import FitSetup
from ..render.params import ColorTransform, RenderParameter
from ..render.renderer import MoMoRenderer
from ..fitting.problem.metrics import avg_image_error, landmark_error
from .report import html_page, save_png


def detected_landmarks(target, model, source="photo"):
    """The photo's landmarks from the offline detector, the names the model has (TLMS 2D)."""
    return detector.detect(target, names=set(model.landmarks), source=source).tlms()


@dataclass(frozen=True)
class ModelSet:
    """A second face model for the experiment (e.g. a converted ICT-FaceKit model beside the
    built-in face): its name in the report, the standard and the deluminated model (the same for
    a model without baked-in occlusion) and the deluminated model's transfer model."""

    name: str
    model: object
    deluminated: object
    transfer_model: object


def run(model, deluminated, transfer_model, target, landmarks, out_dir, iterations=10000, seed=0,
        robust_light=None, progress=None, samples=0, mode_finder=False, compare: ModelSet | None = None):
    """``landmarks`` None: detected in the photo (``detected_landmarks``). A photo larger than the
    fitting size is fitted on its crop around the face; the panels show that crop. ``samples`` >
    0: that many posterior samples per fit (the default sampling settings), their files in
    ``fits/{prt,local}`` (samples.h5, uncertainty.png, uncertainty.json, posterior_mean.rps) and
    both uncertainty maps in the report. ``compare``: the same two fits with a second model (its
    files in ``compare/<name>/fits/{prt,local}``), its panels and errors beside the first's and
    both fitted shapes side by side (``images/shapes.png``)."""
    os.makedirs(os.path.join(out_dir, "images"), exist_ok=True)
    source = "detected" if landmarks is None else "given"
    given = landmarks
    if landmarks is None:
        landmarks = detected_landmarks(target, deluminated)
    t0 = time.perf_counter()
    opts = FitOptions(iterations=iterations, seed=seed, robust_light=robust_light, samples=samples,
                      mode_finder=mode_finder)
    fits, uncertainty = _fit_both(model, deluminated, transfer_model, target, landmarks, opts, out_dir, progress)
    summary = {"iterations": iterations, "seed": seed, "wall_seconds": 0.0, "fits": {},
               "landmarks": {"source": source, "count": len(landmarks),
                             "visible": sum(lm.visible for lm in landmarks)}}
    rows = _panels(fits, summary)
    save_png(os.path.join(out_dir, "images", "comparison.png"), np.concatenate(rows, axis=1))
    for i, im in enumerate(rows):
        save_png(os.path.join(out_dir, "images", f"{i}_{PANELS[i].split(' (')[0].replace(' ', '_')}.png"), im)
    if compare is not None:
        c_landmarks = given if given is not None else detected_landmarks(target, compare.deluminated)
        c_fits, _ = _fit_both(compare.model, compare.deluminated, compare.transfer_model, target, c_landmarks, opts,
                              os.path.join(out_dir, "compare", _slug(compare.name)),
                              (lambda n, st: progress(f"{compare.name} {n}", st)) if progress else None)
        c_summary = {"fits": {}}
        c_rows = _panels(c_fits, c_summary)
        save_png(os.path.join(out_dir, "images", f"comparison_{_slug(compare.name)}.png"), np.concatenate(c_rows, axis=1))
        save_png(os.path.join(out_dir, "images", "shapes.png"), shapes_side_by_side([fits["prt"], c_fits["prt"]]))
        summary["compare"] = {"name": compare.name, "model": getattr(compare.deluminated, "source", "") or "",
                              "landmarks": len(c_landmarks), "fits": c_summary["fits"]}
    if uncertainty:
        summary["uncertainty"] = {name: {k: u[k] for k in ("samples", "temperature", "position_std", "depth_std",
                                                          "albedo_std", "rhat_warning")}
                                  for name, u in uncertainty.items()}
    summary["wall_seconds"] = time.perf_counter() - t0
    strict_json.write(os.path.join(out_dir, "summary.json"), summary, indent=2)
    text = _report_text(summary, uncertainty, len(fits["prt"][0].landmarks))
    if compare is not None:
        text += _compare_text(summary, getattr(deluminated, "source", "") or "the first model")
    atomic_write_text(os.path.join(out_dir, "report.md"), text)
    atomic_write_text(os.path.join(out_dir, "report.html"), html_page(text, "Qualitative experiment"))
    return summary


PANELS = ["target (landmarks red)", "PRT fit (fitted landmarks green)", "PRT albedo", "PRT shading",
          "local fit", "local albedo", "local shading"]


def _fit_both(model, deluminated, transfer_model, target, landmarks, opts, out_dir, progress):
    """The PRT fit (deluminated model) and the local fit from the same init and options, each
    fit's files in ``fits/{prt,local}``; returns ({name: (setup, best)}, {name: uncertainty summary})."""
    H, W = target.shape[:2]
    init = RenderParameter.default_square().fit_to_image_size(W, H)
    fits, uncertainty = {}, {}
    for name, m, tm in (("prt", deluminated, transfer_model), ("local", model, None)):
        setup = FitSetup(m, target, landmarks, opts, tm, init)
        fit = FitRun(setup)
        fit.run((lambda s, n=name: progress(n, s)) if progress else None)
        fits[name] = (setup, fit.best)
        _, u = fit.write(os.path.join(out_dir, "fits", name), save_png, model_uri=getattr(m, "source", "") or "",
                         seeds=(opts.seed,))
        if u is not None:
            uncertainty[name] = u
    return fits, uncertainty


def _panels(fits, summary):
    """The report's images (``PANELS``) of the fitting image (a large photo's crop); each fit's
    image and landmark errors go into ``summary["fits"]``."""
    target, landmarks = fits["prt"][0].target, fits["prt"][0].landmarks
    tgt = np.array(target[..., :3])
    rows = [_mark(tgt.copy(), [lm.point for lm in landmarks if lm.visible], (1.0, 0.1, 0.1))]
    for name in ("prt", "local"):
        setup, p = fits[name]
        r = setup.renderer
        img = r.render(p)
        albedo = setup.local_renderer.render(p.albedo_view())
        shading = shading_only(r, p)
        m = shading[..., 3] == 1
        if m.any():                        # display scale: the 99th percentile maps to 0.9
            shading[m, :3] *= 0.9 / max(float(np.percentile(shading[m, :3], 99)), 1e-6)
        fitted = [lm.point for lm in r.render_landmarks(p) if lm.name in {t.name for t in landmarks if t.visible}]
        for k, im in enumerate((img, albedo, shading)):
            panel = np.where(im[..., 3:4] == 1, im[..., :3], tgt * 0.35)
            if k == 0:     # target (red) and fitted (green) landmarks on the fit
                panel = _mark(_mark(panel, [lm.point for lm in landmarks if lm.visible], (1.0, 0.1, 0.1)),
                              fitted, (0.1, 1.0, 0.2))
            rows.append(panel)
        summary["fits"][name] = {"params": to_json(p), "avgImageError": avg_image_error(img, target),
                                 "landmark_error_px": landmark_error(r, p, landmarks)}
    return rows


def _report_text(summary, uncertainty, n_landmarks) -> str:
    """report.md: the panels, both fits' errors, and with samples both uncertainty maps."""
    fits, lms = summary["fits"], summary["landmarks"]
    visible = f", {lms['visible']} visible" if lms["visible"] < n_landmarks else ""
    md = ["# Qualitative experiment", "",
          f"{summary['iterations']} iterations per fit, seed {summary['seed']}, wall time "
          f"{summary['wall_seconds']:.0f} s.", "",
          "Left to right: " + " · ".join(PANELS) + ".", "", "![comparison](images/comparison.png)", "",
          f"Landmarks: {n_landmarks} ({lms['source']}{visible}).", "",
          f"Image error (mean RGB distance on the face): PRT {fits['prt']['avgImageError']:.4f}, "
          f"local {fits['local']['avgImageError']:.4f}. Landmark error (px, fitting image): PRT "
          f"{fits['prt']['landmark_error_px']:.2f}, local {fits['local']['landmark_error_px']:.2f}.",
          "",
          "The albedo columns are the tutorial's \"disable illumination and shape\" view: where the local model "
          "darkens the albedo (eye sockets, under the nose), it paints self-shadowing into the texture; the PRT "
          "model explains it with shape and light instead."]
    for name, u in uncertainty.items():
        rhat = "; split-R̂ > 1.1: " + ", ".join(u["rhat_warning"]) if u["rhat_warning"] else ""
        md += ["", f"**{'PRT' if name == 'prt' else 'Local'} posterior** ({u['samples']} samples, temperature "
               f"{u['temperature']:g}): median position std {u['position_std']['median']:.2f} mm, depth std "
               f"{u['depth_std']['median']:.2f} mm (placed frame){rhat}. "
               "Position std, depth std and albedo std at the fitted pose (top) and turned to the side the photo "
               "saw least (bottom):", "",
               f"![{name} uncertainty](fits/{name}/uncertainty.png)"]
    return "\n".join(md)


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name) or "model"


def _compare_text(summary, first_model) -> str:
    c = summary["compare"]
    slug = _slug(c["name"])
    first = os.path.splitext(os.path.basename(first_model))[0] or "first model"
    rows = [(first, os.path.basename(first_model), summary["fits"], summary["landmarks"]["count"]),
            (c["name"], os.path.basename(c["model"]), c["fits"], c["landmarks"])]
    md = ["", "", f"## The same photo with {c['name']}", "",
          "Left to right as above (its own landmarks: the names the model has).", "",
          f"![{c['name']}](images/comparison_{slug}.png)", "",
          "| model | file | landmarks | PRT image error | local image error | PRT landmark error (px) | "
          "local landmark error (px) |", "|---|---|---|---|---|---|---|"]
    for label, file, fits, n in rows:
        md.append(f"| {label} | {file} | {n} | {fits['prt']['avgImageError']:.4f} | {fits['local']['avgImageError']:.4f}"
                  f" | {fits['prt']['landmark_error_px']:.2f} | {fits['local']['landmark_error_px']:.2f} |")
    md += ["", "The fitted shapes (PRT fits, grey, lit from the camera): at the fitted pose and turned by 0.9 rad; "
           f"{first} top, " + c["name"] + " bottom.", "", "![shapes](images/shapes.png)"]
    return "\n".join(md)


def shapes_side_by_side(fits, turn: float = 0.9):
    """Each fit's shape as grey clay (albedo 0.7, a light from the camera), at its pose and turned
    by ``turn`` rad of yaw, one row per fit: (rows·H, 2·W, 3)."""
    L = np.zeros((9, 3))
    L[0], L[2] = 0.45, 0.35          # ambient + a light along the camera's axis (+z)
    out = []
    for setup, p in fits:
        local = setup.local_renderer
        clay = p.with_momo(p.momo.copy_with(color=())).with_color_transform(ColorTransform.neutral())
        clay = clay.with_environment_map(type(p.environment_map)(L))
        row = []
        for yaw in (0.0, turn):
            q = clay.with_pose(p.pose.copy_with(yaw=p.pose.yaw + yaw))
            img = MoMoRenderer(_grey(local.model)).render(q)
            row.append(np.where(img[..., 3:4] == 1, np.clip(img[..., :3], 0, 1), 0.15))
        out.append(np.concatenate(row, axis=1))
    return np.concatenate(out, axis=0)


def _grey(model):
    from ..model.morphable import PCAModel
    grey = PCAModel(np.full(model.n_vertices * 3, 0.7), np.zeros((model.n_vertices * 3, 0)), np.zeros(0))
    return model.with_color_model(grey)


def _mark(img, points, colour, radius=1):
    H, W = img.shape[:2]
    for x, y in points:
        xi, yi = int(round(x)), int(round(y))
        img[max(yi - radius, 0):min(yi + radius + 1, H), max(xi - radius, 0):min(xi + radius + 1, W)] = colour
    return img


def shading_only(r, p):
    """The rendering divided by the mean albedo: the light each pixel receives (with the PRT
    renderer, including self-shadowing)."""
    white = p.with_momo(p.momo.copy_with(color=()))
    img = r.render(white.with_color_transform(ColorTransform.neutral()))
    base = MoMoRenderer(r.model).render(white.albedo_view())
    out = img.copy()
    m = img[..., 3] == 1
    out[m, :3] = img[m, :3] / np.maximum(base[m, :3], 1e-6)      # divide the mean albedo out
    return out


def compare_landmark_sets(model, deluminated, transfer_model, target, sets: dict, out_dir, iterations, seed=0,
                          robust_light=None, progress=None) -> dict:
    """The qualitative experiment once per landmark set (``sets``: name → TLMS 2D landmarks of
    the photo, e.g. detected and hand-placed) into ``out_dir/<name>``; every PRT fit's landmark
    error is then measured in photo pixels against *every* set (fit.rps is for the whole photo),
    so a fit to 6 points is also judged on the detector's 33, and vice versa. Writes
    ``out_dir/landmark_sets.md`` and ``.json``; returns the table."""
    table = {}
    for name, lms in sets.items():
        summary = run(model, deluminated, transfer_model, target, lms, os.path.join(out_dir, name), iterations, seed,
                      robust_light, progress)
        row = {"landmarks": len(lms), "avgImageError": {k: summary["fits"][k]["avgImageError"] for k in ("prt", "local")}}
        for fit in ("prt", "local"):
            params = read_rps(os.path.join(out_dir, name, "fits", fit, "fit.rps"))
            m = deluminated if fit == "prt" else model
            r = MoMoRenderer(m)           # the coefficients the fit has (shape, colour, expression)
            row[f"{fit}_landmark_error_photo_px"] = {ref: landmark_error(r, params, ref_lms)
                                                     for ref, ref_lms in sets.items()}
        table[name] = row
    strict_json.write(os.path.join(out_dir, "landmark_sets.json"), table, indent=2)
    names = list(sets)
    md = ["# The astronaut fit with detected vs hand-placed landmarks", "",
          f"{iterations} iterations per fit, seed {seed}. Landmark errors in photo pixels (mean distance of the fitted "
          "model's landmarks to the set's points, visible ones), image error = mean RGB distance on the face.", "",
          "| fitted to | points | PRT image error | local image error | "
          + " | ".join(f"PRT error vs {n}" for n in names) + " |",
          "|---|---|---|---|" + "---|" * len(names)]
    for name, row in table.items():
        md.append(f"| {name} | {row['landmarks']} | {row['avgImageError']['prt']:.4f} | "
                  f"{row['avgImageError']['local']:.4f} | "
                  + " | ".join(f"{row['prt_landmark_error_photo_px'][n]:.2f}" for n in names) + " |")
    atomic_write_text(os.path.join(out_dir, "landmark_sets.md"), "\n".join(md) + "\n")
    return table
