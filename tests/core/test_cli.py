"""cli.py through a subprocess of this Python: output, exit codes, one-line errors."""
import json

import numpy as np

from momo_prt.core.files.model_io import read_model


def test_info_prints_json(cli, scalismo_data):
    r = cli("info", scalismo_data / "random-momo.h5")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["vertices"] == 25 and info["triangles"] == 32
    assert info["components"] == {"shape": 10, "color": 10, "expression": 10}
    assert len(info["landmarks"]) == 5 and info["version"]["shape"] == "0.9"


def test_bad_arguments_exit_2_with_usage(cli):
    for args in ([], ["frobnicate"], ["instance", "m.h5"], ["synth", "--out", "x", "--level", "huge"]):
        r = cli(*args)
        assert r.returncode == 2, args
        assert "usage:" in r.stderr


def test_errors_exit_1_with_one_line(cli, tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_text("no")
    r = cli("info", bad)
    assert r.returncode == 1
    assert r.stderr.strip() == f"error: {bad}: not an HDF5 file"
    assert "Traceback" not in r.stderr
    r = cli("--debug", "info", bad)
    assert r.returncode == 1 and "Traceback" in r.stderr


def _read_ply(path):
    data = open(path, "rb").read()
    head, body = data.split(b"end_header\n", 1)
    lines = head.decode().splitlines()
    nv = int(next(l for l in lines if l.startswith("element vertex")).split()[-1])
    nf = int(next(l for l in lines if l.startswith("element face")).split()[-1])
    v = np.frombuffer(body[: nv * 15], dtype=[("p", "<f4", 3), ("c", "u1", 3)])
    f = np.frombuffer(body[nv * 15:], dtype=[("n", "u1"), ("i", "<i4", 3)])
    assert len(f) == nf
    return v["p"], v["c"], f["i"]


def test_instance_writes_coloured_ply(cli, scalismo_data, tmp_path):
    out = tmp_path / "face.ply"
    r = cli("instance", scalismo_data / "random-momo.h5", "--shape", "1,-0.5", "--color", "0.5", "--out", out)
    assert r.returncode == 0, r.stderr
    pts, cols, tris = _read_ply(out)
    m = read_model(scalismo_data / "random-momo.h5")
    inst = m.instance([1, -0.5], [0.5])
    np.testing.assert_allclose(pts, inst.points, atol=1e-5)
    np.testing.assert_array_equal(cols, np.floor(np.clip(inst.colors, 0, 1) * 255).astype(np.uint8))
    np.testing.assert_array_equal(tris, m.triangles)


def test_instance_rejects_too_many_coefficients(cli, scalismo_data, tmp_path):
    r = cli("instance", scalismo_data / "random-momo.h5", "--shape", ",".join(["1"] * 11), "--out", tmp_path / "x.ply")
    assert r.returncode == 1 and "11 coefficients" in r.stderr
    assert not (tmp_path / "x.ply").exists()


def test_synth_without_mathutils_is_a_clear_error(repo, tmp_path):
    import subprocess
    import sys
    # None in sys.modules makes `import bpy` / `import mathutils` raise ImportError
    code = ("import sys; sys.modules['bpy'] = sys.modules['mathutils'] = None; "
            f"sys.argv = ['cli.py', 'synth', '--out', {str(tmp_path)!r}]; "
            f"__file__ = {str(repo / 'cli.py')!r}; exec(compile(open(__file__).read(), __file__, 'exec'))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 1, r.stderr
    assert r.stderr.startswith("error: ray casting needs Blender")
    assert not (tmp_path / "face.h5").exists()


def test_params_show_any_version_as_v4(cli, scalismo_data):
    from momo_prt.core.files.params_io import from_json, read_rps
    r = cli("params", "--show", scalismo_data / "renderParametersV1.rps")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["version"] == "V4.0"
    assert from_json(doc) == read_rps(scalismo_data / "renderParametersV1.rps")
    assert r.stdout.count("\n") > 10        # pretty-printed


def test_run_script_usage_is_clean(repo):
    import subprocess
    r = subprocess.run(["bash", str(repo / "run"), "foo"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert lines[0] == "unknown command 'foo'" and any("./run test" in l for l in lines)
    assert not any(l.startswith(("set ", "#")) for l in lines), r.stderr


def test_numpy_floating_point_warnings_are_no_notes_but_the_cores_notes_are(monkeypatch, capsys, tmp_path):
    """A command whose numbers overflow on the way (numpy's "overflow encountered in cast") prints
    no such line; a note the core issues still reaches the user as one line."""
    import warnings
    from momo_prt import commands
    from momo_prt.commands import info

    def noisy(args):
        np.float32(np.float64(1e300))                     # RuntimeWarning: overflow encountered in cast
        np.array([1.0]) / np.array([0.0])                 # RuntimeWarning: divide by zero
        warnings.warn("the model has no expression model")
        return 0
    monkeypatch.setattr(info, "run", noisy)
    with warnings.catch_warnings():
        assert commands.main(["info", str(tmp_path / "m.h5")]) == 0
    err = capsys.readouterr().err
    assert "encountered" not in err
    assert "note: the model has no expression model" in err


def test_coefficients_beyond_any_face_models_are_refused(cli, tmp_path):
    r = cli("instance", tmp_path / "m.h5", "--shape", "1e200,1", "--out", tmp_path / "x.ply")
    assert r.returncode == 2 and "expected numbers within ±1e+15, got '1e200,1'" in r.stderr
