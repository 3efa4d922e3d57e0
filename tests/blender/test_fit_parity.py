"""One fit, three ways in: `cli.py fit`, bpy.ops.momo_prt.fit + Export Fit Results, and the core
FitSetup write the same fit.rps (to 1e-9) on the same photo, landmarks and seed — with the
defaults each of them derives from FitOptions, and with options given explicitly."""
import json
import pathlib

import bpy
import numpy as np
import pytest

from momo_prt.blender import faces
from momo_prt.blender.images import write_png
from momo_prt.core.fitting.problem.options import OPTION_SPECS, FitOptions, as_dict
from momo_prt.core.files.landmarks import write_tlms
from momo_prt.core.files.model_io import read_model
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.files.params_io import from_json, read_rps, to_json
from momo_prt.core.render.renderer import MoMoRenderer


HERE = pathlib.Path(__file__).parent



def _target(model_path, folder, yaw=0.25, name="t"):
    L = np.zeros((9, 3))
    L[0], L[1] = [1.0, 0.9, 0.8], [0.3, 0.25, 0.2]
    truth = RenderParameter.default_square().with_image_size(ImageSize(96, 96)).with_pose(
        Pose(1.0, (12, -6, -1000), yaw=yaw)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance(tuple(np.random.default_rng(4).normal(0, 1, 6)), tuple(np.random.default_rng(5).normal(0, 1, 6))))
    r = MoMoRenderer(read_model(model_path).truncate(6, 6))
    img = r.render(truth)
    img[..., 3] = 1.0
    write_png(folder / f"{name}.png", img)
    write_tlms(folder / f"{name}.tlms", r.render_landmarks(truth))
    return folder / f"{name}.png", folder / f"{name}.tlms"


CASES = {
    # only the run lengths and seed given: every other option is each side's default (the mode
    # finder's auto: on, as for any photo fitted with the image evidence)
    "defaults": {"iterations": 150, "landmark_iterations": 60, "seed": 3, "mode_finder_iterations": 10},
    # every kind of option given explicitly, incl. switches turned off and the reference deviations
    "explicit": {"iterations": 120, "landmark_iterations": 40, "seed": 7, "n_shape": 5, "n_color": 4,
                 "pixel_sdev": 0.05, "lm_sdev": 3.0, "adapt_distance": False, "with_focal_length": False,
                 "robust_light": 0.2, "reference_bugs": True},
}


@pytest.mark.parametrize("case", [c if c == "defaults" else pytest.param(c, marks=pytest.mark.slow) for c in sorted(CASES)])
def test_cli_operator_and_core_write_the_same_fit(case, cli, synthetic_low, tmp_path, numbers_of):
    """Each way in runs in a fresh process (as users run them)."""
    import subprocess
    import sys
    values = CASES[case]
    image, lms = _target(synthetic_low["face"], tmp_path)
    specs = {s.name: s for s in OPTION_SPECS}
    flags = []
    for name, v in values.items():
        s = specs[name]
        flags += [s.flag if v else "--no-" + s.flag[2:]] if s.type is bool else [s.flag, str(v)]
    r = cli("fit", synthetic_low["face"], "--image", image, "--landmarks", lms, "--out", tmp_path / "cli", *flags)
    assert r.returncode == 0, r.stderr
    results = {}
    for side in ("operator", "core"):
        r = subprocess.run([sys.executable, str(HERE / "fit_in_fresh_process.py"), side, synthetic_low["face"],
                            str(image), str(lms), str(tmp_path / side), json.dumps(values)],
                           capture_output=True, text=True, timeout=1800)
        assert r.returncode == 0, r.stdout + r.stderr
        results[side] = json.loads(next(l for l in r.stdout.splitlines() if l.startswith("RESULT "))[7:])
    assert results["operator"]["inputs"]["options"] == as_dict(FitOptions(**values))
    fits = {side: numbers_of(to_json(read_rps(tmp_path / side / "fit.rps"))) for side in ("cli", "operator", "core")}
    assert len(fits["cli"]) > 20
    np.testing.assert_allclose(fits["operator"], fits["cli"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(fits["core"], fits["cli"], rtol=0, atol=1e-9)
    for f in ("fit.png", "albedo.png", "compare.png", "summary.json"):
        assert (tmp_path / "operator" / f).exists(), f
    s_cli = json.loads((tmp_path / "cli" / "summary.json").read_text())
    s_op = json.loads((tmp_path / "operator" / "summary.json").read_text())
    assert s_cli["options"] == s_op["options"] == as_dict(FitOptions(**values).resolved(1))
    assert s_cli["landmark_error_px"] == pytest.approx(s_op["landmark_error_px"], abs=1e-9)


@pytest.mark.slow
@pytest.mark.lane_b      # CI's lanes evened out (testing.md)
def test_several_photos_the_cli_the_operator_and_core_run_the_same_fit(cli, synthetic_low, tmp_path, numbers_of):
    """Two photos of one face, only the run lengths and seed given: the command line, the Fit
    button with a More Photos entry and the core's problem of two setups run the same fit (the
    mode finder's auto: on for several photos, everywhere), each photo's fit.rps alike."""
    import subprocess
    import sys
    values = {"iterations": 40, "landmark_iterations": 30, "seed": 2, "mode_finder_iterations": 4}
    photos = [_target(synthetic_low["face"], tmp_path, yaw, f"p{k}") for k, yaw in enumerate((0.3, -0.35))]
    specs = {s.name: s for s in OPTION_SPECS}
    flags = [x for name, v in values.items() for x in (specs[name].flag, str(v))]
    args = [x for image, lms in photos for x in ("--image", image, "--landmarks", lms)]
    r = cli("fit", synthetic_low["face"], *args, "--out", tmp_path / "cli", *flags)
    assert r.returncode == 0, r.stderr
    trace = (tmp_path / "cli" / "trace.csv").read_text()
    assert ",mode," in trace.replace("\n", ",") and "polish" in trace          # auto: the mode finder ran
    fits = {"cli": [numbers_of(to_json(read_rps(tmp_path / "cli" / f"photo_0{k}" / "fit.rps"))) for k in (1, 2)]}
    for side in ("operator", "core"):
        r = subprocess.run([sys.executable, str(HERE / "fit_in_fresh_process.py"), side, synthetic_low["face"],
                            "|".join(str(i) for i, _ in photos), "|".join(str(t) for _, t in photos),
                            str(tmp_path / side), json.dumps(values)], capture_output=True, text=True, timeout=1800)
        assert r.returncode == 0, r.stdout + r.stderr
        result = json.loads(next(l for l in r.stdout.splitlines() if l.startswith("RESULT "))[7:])
        fits[side] = [numbers_of(d) for d in result["photos"]]
    for k in range(2):
        assert len(fits["cli"][k]) > 20
        np.testing.assert_allclose(fits["operator"][k], fits["cli"][k], rtol=0, atol=1e-9)
        np.testing.assert_allclose(fits["core"][k], fits["cli"][k], rtol=0, atol=1e-9)


def test_the_operator_shows_the_fit_on_the_face(synthetic_low, tmp_path):
    image, lms = _target(synthetic_low["face"], tmp_path)
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    assert bpy.ops.momo_prt.fit(image=str(image), landmarks=str(lms), iterations=50, landmark_iterations=20) \
        == {"FINISHED"}
    obj = bpy.context.active_object
    fitted = from_json(json.loads(obj.momo_prt.fit_rps))
    np.testing.assert_allclose(faces.read_points(obj.data),
                               read_model(synthetic_low["face"]).shape_points(fitted.momo.shape), atol=1e-3)
