"""Tier 3, extension path: the real linux zip installed with Blender's own
``blender --command extension install-file``, enabled, then used headless: import a model
and fit a target (Debian 13's Blender 4.3.2, Python 3.13, in the Debian 13 tier)."""
import json
import os

import pytest

pytestmark = pytest.mark.real_blender


def test_zip_installs_with_blenders_extension_command_and_fits(blender, blender_version, blender_run, built_zips,
                                                             repo, synthetic_model, tmp_path):
    if blender_version < (4, 2, 0):
        pytest.skip(f"Blender {'.'.join(map(str, blender_version))} has no extension system "
                    "(its legacy add-on path is tested in test_blender_binary.py)")
    linux = next(z for z in built_zips if "linux_x64" in z.name)
    env = {"BLENDER_USER_RESOURCES": str(tmp_path / "user")}
    r = blender_run(["--command", "extension", "install-file", "-r", "user_default", "-e", linux], env_extra=env)
    assert r.returncode == 0 and 'Installed "momo_prt"' in r.stdout, r.stdout + r.stderr
    assert "Traceback" not in r.stdout + r.stderr, r.stdout + r.stderr
    # a later Blender process finds the extension enabled in the saved preferences
    r = blender_run(["-b", "-P", repo / "tools" / "install_smoke.py", "--", "-", synthetic_model.parent /
                     "face_deluminated.h5", tmp_path / "work"], env_extra=env)
    assert r.returncode == 0, r.stdout + r.stderr
    out = json.loads(next(l for l in r.stdout.splitlines() if l.startswith("SMOKE "))[6:])
    assert out["enabled"], out
    python = os.environ.get("MOMO_PRT_BLENDER_PYTHON")
    if python:
        assert out["python"] == [int(v) for v in python.split(".")], out
    site = f"/extensions/.local/lib/python{out['python'][0]}.{out['python'][1]}/site-packages/"
    assert site in out["h5py"] and site in out["scipy"], out
    assert out["import_result"] == ["FINISHED"] and out["vertices"] == 1520, out
    assert out["fit_result"] == ["FINISHED"] and out["fit_iterations"] == 150, out
    assert out["fit_landmark_error"] < 3.0 and out["fit_image_error"] < 0.1, out
    # the worker process (the modal fit's) runs the installed package with the extension's wheels
    assert out["worker_last"] == "result" and out["worker_same_fit"], out
    # the detector runs from the installed package, with the model files the zip carries
    assert out["detect_unavailable"] is None and "momo_prt" in out["face_models"], out
    assert out["detect_result"] == ["FINISHED"] and out["detected"] >= 20, out
    assert "Traceback" not in r.stderr, r.stderr
