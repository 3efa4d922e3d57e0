"""Tier 3: the real blender binary runs the CLI and loads the legacy add-on."""
import json
import pathlib

import numpy as np
import pytest

from momo_prt.core.model_io import read_model

HERE = pathlib.Path(__file__).parent
pytestmark = pytest.mark.real_blender


def _json_line(stdout, prefix=""):
    """The last stdout line that starts with ``prefix`` + '{', parsed (Blender prints banners too)."""
    line = next(l for l in reversed(stdout.splitlines()) if l.startswith(prefix + "{"))
    return json.loads(line[len(prefix):])


def test_cli_info_in_blender(blender_run, repo, scalismo_data):
    r = blender_run(["-b", "--factory-startup", "-P", repo / "cli.py", "--", "info", scalismo_data / "random-l4.h5"])
    assert r.returncode == 0, r.stdout + r.stderr
    info = _json_line(r.stdout)
    assert info["vertices"] == 1529 and len(info["landmarks"]) == 60


def test_cli_error_in_blender_exits_1(blender_run, repo, tmp_path):
    r = blender_run(["-b", "--factory-startup", "-P", repo / "cli.py", "--", "info", tmp_path / "missing.h5"])
    assert r.returncode == 1
    assert f"error: {tmp_path / 'missing.h5'}: file not found" in r.stderr
    assert "Traceback" not in r.stderr


def test_cli_synth_and_instance_in_blender(blender_run, repo, tmp_path):
    r = blender_run(["-b", "--factory-startup", "-P", repo / "cli.py", "--", "synth", "--out", tmp_path,
                     "--level", "low"])
    assert r.returncode == 0, r.stdout + r.stderr
    face = read_model(tmp_path / "face.h5")
    assert face.n_vertices == 1520 and (face.color.mean < read_model(tmp_path / "face_deluminated.h5").color.mean - 1e-4).any()
    r = blender_run(["-b", "--factory-startup", "-P", repo / "cli.py", "--", "instance", tmp_path / "face.h5",
                     "--shape", "1", "--out", tmp_path / "f.ply"])
    assert r.returncode == 0 and (tmp_path / "f.ply").stat().st_size > 1520 * 15


def test_legacy_addon_enables_and_imports(blender_run, legacy_scripts, scalismo_data, tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_text("not a model")
    model = scalismo_data / "random-l4.h5"
    r = blender_run(["-b", "--factory-startup", "-P", HERE / "enable_and_import.py", "--", model, bad],
                    env_extra={"BLENDER_USER_SCRIPTS": str(legacy_scripts)})
    assert r.returncode == 0, r.stdout + r.stderr
    out = _json_line(r.stdout, "RESULT ")
    assert out["enabled"] and out["in_import_menu"] and out["import"] == ["FINISHED"]
    assert out["vertices"] == 1529 and out["landmark_groups"] == 60
    m = read_model(model)
    np.testing.assert_allclose(out["moved_vertex0"], m.shape_points([1.5])[0], atol=1e-3)
    assert "not an HDF5 file" in out["bad"] and out["objects_unchanged"]
    assert "Traceback" not in r.stderr, r.stderr


def test_cycles_prt_bake_in_real_blender_agrees_with_bvh(blender_run, legacy_scripts, synthetic_model):
    delum = synthetic_model.parent / "face_deluminated.h5"
    r = blender_run(["-b", "--factory-startup", "-P", HERE / "cycles_bake_check.py", "--", delum],
                    env_extra={"BLENDER_USER_SCRIPTS": str(legacy_scripts)})
    assert r.returncode == 0, r.stdout + r.stderr
    out = _json_line(r.stdout, "RESULT ")
    assert out["rms"] < 0.05, out
    assert abs(out["t0"][0] - out["t0"][1]) < 0.02, out
    assert out["batch_equals_loop"] and out["clean"], out
