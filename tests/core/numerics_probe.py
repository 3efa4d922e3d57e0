"""Renders and a short fit whose numbers must not depend on the numpy version (1.26 vs 2.x).

    python tests/core/numerics_probe.py OUT.npz

Run by test_numpy_versions.py once in this interpreter and once in a peer interpreter with the
other numpy major version. Needs only numpy/scipy (no bpy, no files): the low synthetic face
with a deterministic stand-in occlusion, a local and a PRT render, and a 150 + 300 iteration fit.
"""
import json
import os
import runpy
import sys

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
runpy.run_path(os.path.join(REPO, "cli.py"))["load_package"]()     # the checkout as momo_prt

from momo_prt.core.prt import transfer
from momo_prt.core.fitting.pipeline.fitter import fit_steps  # noqa: E402
from momo_prt.core.fitting.problem.options import FitOptions  # noqa: E402
from momo_prt.core.fitting.problem.setup import FitSetup  # noqa: E402
from momo_prt.core.model.mesh import vertex_normals
from momo_prt.core.files.model_io import read_model, write_model
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.files.params_io import to_json
from momo_prt.core.render.renderer import MoMoRenderer, PRTRenderer
from momo_prt.core.synthetic import synthesize
from momo_prt.core.model.transfer_model import LinearTransferModel
from momo_prt.core.steps import drive  # noqa: E402


def fake_ao(points, triangles, normals):
    return 0.75 + 0.25 * np.tanh(normals[:, 2])


def main(out):
    # through the HDF5 file, as the product reads models: float32 bases, where a float64 scalar
    # promotes differently in numpy 1 (value-based) and 2 (NEP 50)
    path = os.path.splitext(out)[0] + "_face.h5"
    write_model(synthesize("low", 0, fake_ao).face, path)
    face = read_model(path).truncate(8, 8)
    assert face.shape.basis.dtype == np.float32
    L = np.zeros((9, 3))
    L[0], L[1], L[4] = [1.0, 0.9, 0.8], [0.3, 0.25, 0.2], [0.1, -0.05, 0.0]
    truth = RenderParameter.default_square().with_image_size(ImageSize(96, 96)).with_pose(
        Pose(1.0, (12, -8, -1000), yaw=0.3, pitch=-0.1)).with_environment_map(
        SphericalHarmonicsLight(L)).with_momo(MoMoInstance((1.0, -0.5, 0.3, 0, 0, 0, 0, 0),
                                                           (0.5, 0.2, 0, 0, 0, 0, 0, 0)))
    local = MoMoRenderer(face)
    img = local.render(truth)
    # PRT: a transfer model whose mean is the unoccluded transfer, damped by a stand-in AO
    mean = face.mean().points
    n = vertex_normals(mean, face.triangles)
    t0 = transfer.unoccluded_transfer(n, 3) * fake_ao(mean, face.triangles, n)[:, None]
    basis = np.random.default_rng(1).normal(0, 0.01, (2, *t0.shape))
    tm = LinearTransferModel(t0, basis, 3)
    prt = PRTRenderer(face, tm).render(truth)
    target = img.copy()
    target[..., 3] = 1.0
    lms = local.render_landmarks(truth)
    opts = FitOptions(iterations=300, landmark_iterations=150, n_shape=8, n_color=8, seed=3)
    trace = []
    result = drive(fit_steps(FitSetup(face, target, lms, opts, None, RenderParameter.default_square())),
                   lambda s: trace.append((s.phase, s.proposal, bool(s.accepted), float(s.log_image))))
    np.savez(out, local=img, prt=prt, trace=json.dumps(trace), best=json.dumps(to_json(result.best)),
             best_log_image=result.best_log_image, numpy=np.__version__)


if __name__ == "__main__":
    main(sys.argv[1])
