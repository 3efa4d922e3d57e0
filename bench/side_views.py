"""Fits of a real photo side by side as a person looks at them: the fit over the photo and the
fitted head (its identity, the expression at rest, its albedo under a soft frontal light) from
0°, 45° and 90°, with the fitted focal length and camera distance above each row.

    .venv/bin/python bench/side_views.py OUT.png MODEL.h5 LABEL@FIT_FOLDER [LABEL@FIT_FOLDER …]

FIT_FOLDER: a ``cli.py fit`` output folder (fit.rps, fit.png), e.g. those ``bench/real_photos.py``
writes; MODEL: the model they were fitted with.
"""
from __future__ import annotations

import os
import sys

import numpy as np

from _common import package


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) < 3:
        sys.exit(__doc__)
    out, model_path, rows = argv[0], argv[1], argv[2:]
    package()
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from momo_prt.blender.images import read_image
    from momo_prt.core.detection.correspondence import view
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.files.params_io import read_rps
    from momo_prt.core.model.rendered_parts import with_rendered_parts
    from momo_prt.core.render.params import SphericalHarmonicsLight
    from momo_prt.core.render.renderer import MoMoRenderer
    model = read_model(model_path)
    renderer = MoMoRenderer(with_rendered_parts(model))
    L = np.zeros((9, 3))
    L[0], L[2] = 1.0, 0.3
    fig, axes = plt.subplots(len(rows), 4, figsize=(12, 3.1 * len(rows)), squeeze=False)
    for i, spec in enumerate(rows):
        label, folder = spec.split("@", 1)
        best = read_rps(os.path.join(folder, "fit.rps"))
        fit = read_image(os.path.join(folder, "fit.png"))
        shown = fit[..., :3] if fit.shape[2] < 4 else np.where(fit[..., 3:] > 0, fit[..., :3], 1.0)
        axes[i, 0].imshow(np.clip(shown, 0, 1))
        axes[i, 0].set_ylabel(label, fontsize=8)
        distance = -float(best.pose.translation[2]) / 1000.0
        axes[i, 0].set_title(f"focal {best.camera.focal_length:.2f} mm, camera ≈ {distance:.2f} m", fontsize=8)
        rest = best.momo.copy_with(expression=tuple(0.0 for _ in best.momo.expression))
        for j, yaw in enumerate((0.0, np.pi / 4, np.pi / 2)):
            img = renderer.render(view(model, -yaw).with_momo(rest).with_environment_map(SphericalHarmonicsLight(L)))
            axes[i, j + 1].imshow(np.where(img[..., 3:] > 0, img[..., :3], 0.85))
            axes[i, j + 1].set_title(f"{round(np.degrees(yaw))}°", fontsize=8)
        for a in axes[i]:
            a.set_xticks([])
            a.set_yticks([])
    plt.tight_layout()
    plt.savefig(out, dpi=70)


if __name__ == "__main__":
    main()
