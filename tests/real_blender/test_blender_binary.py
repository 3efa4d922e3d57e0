"""Tier 3: the real blender binary runs the CLI and loads the legacy add-on."""
import json
import pathlib

import numpy as np
import pytest

from momo_prt.core.files.model_io import read_model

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


def test_every_cli_command_end_to_end_in_blender(blender_run, repo, synthetic_model, tmp_path):
    """render → params → bake → transfer-model → deluminate → fit (local and PRT) → experiment
    (quantitative and qualitative), each through `blender -b -P cli.py -- …`, as a user runs them."""
    face, delum = synthetic_model, synthetic_model.parent / "face_deluminated.h5"

    def cli(*args):
        r = blender_run(["-b", "--factory-startup", "-P", repo / "cli.py", "--", *map(str, args)], timeout=600)
        assert r.returncode == 0, f"{args[0]}: " + r.stdout[-3000:] + r.stderr[-3000:]
        assert "Traceback" not in r.stderr and "ERROR" not in r.stdout + r.stderr, r.stdout + r.stderr
        return r

    from momo_prt.core.render.params import Pose, RenderParameter
    from momo_prt.core.files.params_io import write_rps
    write_rps(tmp_path / "truth.rps", RenderParameter.default_square().with_pose(Pose(1.0, (10, -5, -1000), yaw=0.2)))
    cli("render", face, "--params", tmp_path / "truth.rps", "--size", "96x96", "--shape", "1,-0.5", "--out", tmp_path / "t.png",
        "--landmarks-out", tmp_path / "t.tlms")
    assert (tmp_path / "t.png").stat().st_size > 1000
    assert '"version"' in cli("params", "--show", tmp_path / "truth.rps").stdout
    cli("bake", delum, "--out", tmp_path / "bake.h5", "--samples", "64")
    cli("transfer-model", delum, "--out", tmp_path / "tm.h5", "--components", "3", "--shapes", "4",
        "--expression-components", "0", "--samples", "64")
    cli("deluminate", face, "--transfer-model", tmp_path / "tm.h5", "--out", tmp_path / "learnt.h5")
    assert read_model(tmp_path / "learnt.h5").n_vertices == read_model(face).n_vertices
    # the local fit also samples with two chains in processes (Blender 3.4 once crashed at exit after a pool)
    chains = ["--samples", "6", "--sample-every", "2", "--sample-burn-in", "10", "--chains", "2"]
    for name, extra in (("local", chains), ("prt", ["--transfer-model", tmp_path / "tm.h5"])):
        model = face if name == "local" else delum
        out = tmp_path / f"fit_{name}"
        r = cli("fit", model, "--image", tmp_path / "t.png", "--landmarks", tmp_path / "t.tlms", "--out", out,
                "--iterations", "60", "--landmark-iterations", "30", "--shape-components", "4",
                "--color-components", "4", *extra)
        summary = json.loads((out / "summary.json").read_text())
        assert summary["prt"] == (name == "prt") and summary["iterations_done"] == 60
        for f in ("fit.rps", "fit.png", "albedo.png", "compare.png", "trace.csv"):
            assert (out / f).stat().st_size > 0, f
        assert _json_line(r.stdout)["landmark_error_px"] < 10
        if name == "local":
            assert json.loads((out / "uncertainty.json").read_text())["samples"] == 12
    r = cli("experiment", "quantitative", "--model", face, "--deluminated", delum, "--transfer-model",
            tmp_path / "tm.h5", "--out", tmp_path / "quant", "--targets", "2", "--candidates", "3",
            "--iterations", "20")
    assert (tmp_path / "quant" / "report.md").exists()
    assert (tmp_path / "quant" / "targets" / "target_000" / "prt" / "fit.rps").exists()
    cli("experiment", "qualitative", "--model", face, "--deluminated", delum, "--transfer-model", tmp_path / "tm.h5",
        "--out", tmp_path / "qual", "--image", tmp_path / "t.png", "--landmarks", tmp_path / "t.tlms",
        "--iterations", "20")
    assert (tmp_path / "qual" / "report.md").exists() and (tmp_path / "qual" / "fits" / "prt" / "fit.rps").exists()
