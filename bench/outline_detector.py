"""Where the detector puts the face's outline on a model's renderings: on the model's silhouette
(the sliding outline, :mod:`core.render.outline`) or on the outline's frontal vertices?

    .venv/bin/python bench/outline_detector.py [MODEL.h5] [--figure outline.png] [--json out.json]

MODEL: a model with its dense correspondence (default: ICT-FaceKit's test subset, converted once;
``low`` / ``medium``: the built-in face). Its mean (mean colour, soft frontal light, 512², the face
half the image high, :func:`core.detection.correspondence.view`) is rendered at yaws 0, ±0.3, ±0.6
and pitches ±0.25; the detector runs on each rendering. Per view: the mean distance (px), along the
detected outline's normals, of the detected outline points (``mesh_names.CONTOUR``) from where the
sliding outline puts them (:class:`core.fitting.problem.contour.ContourTerm` at the rendered state)
and from the projected frontal vertices (the outline as fixed points); split into the points whose
frontal vertex the rendering shows (seen) and those it hides (the far side).
"""
from __future__ import annotations

import argparse
import json
import warnings

import numpy as np

from _common import ict_model, package

VIEWS = ((0.0, 0.0), (0.3, 0.0), (-0.3, 0.0), (0.6, 0.0), (-0.6, 0.0), (0.0, 0.25), (0.0, -0.25))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("model", nargs="?")
    ap.add_argument("--figure")
    ap.add_argument("--json")
    a = ap.parse_args()
    package()
    warnings.simplefilter("ignore")
    from momo_prt.core.detection import correspondence, detector
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.fitting.problem.contour import ContourTerm
    from momo_prt.core.model.mesh_names import CONTOUR, mesh_name
    from momo_prt.core.render import projection
    from momo_prt.core.render.renderer import MoMoRenderer
    from momo_prt.core.synthetic import synthesize
    if a.model in ("low", "medium"):
        face = synthesize(a.model, 0, lambda p, t, n: 0.75 + 0.25 * np.tanh(n[:, 2])).deluminated
        face = correspondence.with_dense_landmarks(face, correspondence.build(face, detector.mesh_and_facing))
    else:
        face = read_model(a.model or ict_model())
        face = face.neutral() if face.expression is not None else face
    names = [mesh_name(i) for i in CONTOUR if mesh_name(i) in face.landmarks]
    if len(names) < 3:
        raise SystemExit("the model has no outline points (convert it again)")
    r = MoMoRenderer(face)
    frontal_v = np.array([face.landmarks[n].vertex for n in names])
    rows, shown = [], []
    for yaw, pitch in VIEWS:
        p = correspondence.view(face, 0.0)
        p = p.with_pose(p.pose.with_rotation(yaw=yaw, pitch=pitch))
        img = r.render(p)
        rgb = np.where(img[..., 3:] > 0, img[..., :3], 0.5)
        mesh, _ = detector.mesh_and_facing(rgb)
        det = np.array([mesh[int(n.split(".")[1]), :2] - 0.5 for n in names])
        term = ContourTerm(face, names, det, 1.0)
        sliding = np.abs(term.residuals(p))
        frontal = projection.project(p, face.points[frontal_v])[:, :2]
        fixed = np.abs(((frontal - det) * term.normals).sum(1))
        seen = r.vertex_visibility(p, frontal_v)
        row = {"yaw": yaw, "pitch": pitch, "sliding_px": round(float(sliding.mean()), 2),
               "fixed_px": round(float(fixed.mean()), 2), "hidden_points": int((~seen).sum())}
        for part, m in (("seen", seen), ("hidden", ~seen)):
            if m.any():
                row[f"sliding_{part}_px"] = round(float(sliding[m].mean()), 2)
                row[f"fixed_{part}_px"] = round(float(fixed[m].mean()), 2)
        rows.append(row)
        print(json.dumps(row), flush=True)
        shown.append((rgb, det, term.selected(p)[1], frontal, row))
    if a.json:
        json.dump(rows, open(a.json, "w"), indent=1)
    if a.figure:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, axes = plt.subplots(1, len(shown), figsize=(3.2 * len(shown), 3.6))
        for ax, (rgb, det, sil, frontal, row) in zip(axes, shown):
            ax.imshow(rgb)
            ax.plot(det[:, 0], det[:, 1], "c.-", ms=3, lw=1, label="detector")
            ax.plot(sil[:, 0], sil[:, 1], "r+", ms=5, label="sliding")
            ax.plot(frontal[:, 0], frontal[:, 1], "y.", ms=3, label="frontal vertex")
            ys, xs = np.nonzero(np.any(rgb != 0.5, axis=2))
            ax.set_xlim(xs.min() - 5, xs.max() + 5)
            ax.set_ylim(ys.max() + 5, ys.min() - 5)
            ax.set_title(f"yaw {row['yaw']}, pitch {row['pitch']}\nsliding {row['sliding_px']} px, "
                         f"fixed {row['fixed_px']} px", fontsize=8)
            ax.axis("off")
        axes[0].legend(fontsize=6, loc="lower left")
        fig.tight_layout()
        fig.savefig(a.figure, dpi=80)


if __name__ == "__main__":
    main()
