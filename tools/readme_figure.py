"""The README's picture of a fit: photo → fit → albedo → shading → relit.

    .venv/bin/python tools/readme_figure.py [--out out/readme] [--figure docs/images/fit.png]

Runs the README's first fit from the command line on the astronaut photo (public domain, from
the scikit-image wheel): the built-in face, its transfer model, detected landmarks, a PRT fit.
Then renders, at the photo's size, the fit, its albedo (ambient white light), its shading with
self-shadowing (the rendering divided by the albedo) and the fitted face relit by a warm light
from the subject's right, each over the photo, cropped to the face.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tools"))
import cli  # noqa: E402

cli.load_package()
import fetch_astronaut  # noqa: E402

from momo_prt.core.experiments.qualitative import shading_only  # noqa: E402
from momo_prt.core.files.model_io import read_model  # noqa: E402
from momo_prt.core.files.params_io import read_rps  # noqa: E402
from momo_prt.core.files.transfer_model_io import read_transfer_model  # noqa: E402
from momo_prt.core.render.params import SphericalHarmonicsLight  # noqa: E402
from momo_prt.core.render.renderer import MoMoRenderer, PRTRenderer  # noqa: E402


def run_cli(*args):
    print("$ cli.py " + " ".join(map(str, args)), flush=True)
    subprocess.run([sys.executable, os.path.join(ROOT, "cli.py"), *map(str, args)], check=True)


def first_fit(out, iterations):
    """The README's commands; returns (photo path, fit folder, model folder)."""
    photo = os.path.join(ROOT, ".cache", "data", "astronaut.png")
    fetch_astronaut.fetch(os.path.dirname(photo))
    m = os.path.join(out, "model")
    if not os.path.exists(os.path.join(m, "tm.h5")):
        run_cli("synth", "--out", m, "--level", "medium")
        run_cli("transfer-model", os.path.join(m, "face_deluminated.h5"), "--out", os.path.join(m, "tm.h5"),
                "--components", 10, "--expression-components", 5, "--shapes", 30, "--samples", 400)
    lms = os.path.join(out, "astronaut.tlms")
    run_cli("landmarks", "detect", photo, "--out", lms, "--model", os.path.join(m, "face.h5"))
    fit = os.path.join(out, "fit")
    run_cli("fit", os.path.join(m, "face_deluminated.h5"), "--transfer-model", os.path.join(m, "tm.h5"),
            "--image", photo, "--landmarks", lms, "--out", fit, "--iterations", iterations, "--robust-light", 0.2)
    return photo, fit, m


def over(photo, img):
    out = photo[..., :3].copy()
    m = img[..., 3] == 1
    out[m] = np.clip(img[m, :3], 0, 1)
    return out, m


def panels(photo_path, fit_dir, model_dir):
    from PIL import Image
    photo = np.asarray(Image.open(photo_path).convert("RGB"), np.float64) / 255.0
    params = read_rps(os.path.join(fit_dir, "fit.rps"))
    delum = read_model(os.path.join(model_dir, "face_deluminated.h5"))
    prt = PRTRenderer(delum, read_transfer_model(os.path.join(model_dir, "tm.h5")))
    fit_img, mask = over(photo, prt.render(params))
    albedo, _ = over(photo, MoMoRenderer(delum).render(params.albedo_view()))
    shading = shading_only(prt, params)
    s = shading[..., 3] == 1
    shading[s, :3] *= 0.9 / max(float(np.percentile(shading[s, :3], 99)), 1e-6)
    shading, _ = over(photo, shading)
    side = SphericalHarmonicsLight.from_ambient_diffuse((0.45, 0.42, 0.4), (1.1, 0.95, 0.75), (-0.7, 0.3, 0.65))
    relit, _ = over(photo, prt.render(params.with_environment_map(side.with_number_of_bands(2))))
    ys, xs = np.nonzero(mask)
    h = int(1.25 * max(ys.max() - ys.min(), xs.max() - xs.min()))
    cy, cx = (ys.min() + ys.max()) // 2, (xs.min() + xs.max()) // 2
    y0, x0 = max(cy - h // 2, 0), max(cx - h // 2, 0)
    crop = (slice(y0, y0 + h), slice(x0, x0 + h))
    return [("photo", photo[crop]), ("fit (PRT)", fit_img[crop]), ("albedo", albedo[crop]),
            ("shading with self-shadowing", shading[crop]), ("relit", relit[crop])]


def figure(items, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(items), figsize=(2.2 * len(items), 2.5), dpi=110)
    for ax, (title, img) in zip(axes, items):
        ax.imshow(img)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    os.makedirs(os.path.dirname(path), exist_ok=True)
    fig.savefig(path)
    print(path)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=os.path.join(ROOT, "out", "readme"))
    p.add_argument("--figure", default=os.path.join(ROOT, "docs", "images", "fit.png"))
    p.add_argument("--iterations", type=int, default=3000)
    a = p.parse_args(argv)
    figure(panels(*first_fit(a.out, a.iterations)), a.figure)


if __name__ == "__main__":
    main()
