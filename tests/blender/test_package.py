"""The extension zips: one per platform with wheels for Python 3.11 and 3.13, only the add-on's
files, installed into a venv with bpy but without h5py/scipy (bpy 5.0.1 on Python 3.11 in the
main tier, bpy 5.3.1 on Python 3.13 in the current-Blender tier)."""
import json
import os
import subprocess
import sys
import tomllib
import zipfile

import pytest

PYTHON_TAGS = {"cp311", "cp313"}


def _wheels(files):
    """{(package, python tag)} of the wheels in a zip's file list."""
    return {(w.split("/")[1].split("-")[0], w.split("-")[2]) for w in files if w.startswith("wheels/")}


@pytest.mark.slow
def test_one_validated_zip_per_platform_with_wheels_for_both_pythons(built_zips):
    names = [z.name for z in built_zips]
    assert len(names) == 3 and all(any(p in n for n in names) for p in ("linux_x64", "windows_x64", "macos_arm64")), names
    for z in built_zips:
        with zipfile.ZipFile(z) as f:
            files = f.namelist()
            manifest = tomllib.loads(f.read("blender_manifest.toml").decode())
        packages = {"h5py", "scipy"} | (set() if "macos_arm64" in z.name else {"embreex"})
        assert _wheels(files) == {(p, cp) for p in packages for cp in PYTHON_TAGS}, (z.name, files)
        # Blender computes python_versions from the wheel names: both Pythons are accepted
        listed = manifest["build"]["generated"]["wheels"]
        assert {w.split("-")[2] for w in listed} == PYTHON_TAGS
        assert len(manifest["build"]["generated"]["platforms"]) == 1


@pytest.mark.slow
def test_a_zip_holds_only_the_tracked_addon_files_and_wheels(built_zips, repo):
    """Built in a checkout made to look used (demo output, screenshots, an untracked file):
    exactly git's tracked files less the manifest's exclusions, plus wheels and the landmark
    detector's model files (MediaPipe's, with their licence; checked by SHA-256)."""
    import hashlib
    from momo_prt.core.detection import models
    sys.path.insert(0, str(repo / "tools"))
    try:
        import build_extension
    finally:
        sys.path.pop(0)
    with open(repo / "blender_manifest.toml", "rb") as f:
        patterns = tomllib.load(f)["build"]["paths_exclude_pattern"]
    expected = set(build_extension.addon_files(patterns))
    assert {"__init__.py", "blender_manifest.toml", "core/files/model_io.py", "operators/fit_ops.py"} <= expected
    assert not any(e.startswith(("tests/", "bench/", "tools/", "docs/", ".ci/", "out/", "screenshots/")) for e in expected)
    assert "CHANGELOG.md" not in expected
    for z in built_zips:
        with zipfile.ZipFile(z) as f:
            files = [n for n in f.namelist() if not n.startswith(("wheels/", "face_models/"))]
            face_models = {n[len("face_models/"):]: f.read(n) for n in f.namelist() if n.startswith("face_models/")}
        assert set(files) == expected, (z.name, sorted(set(files) ^ expected))
        assert set(face_models) == set(models.SHA256) | {models.EDGES, "LICENSE"}, (z.name, sorted(face_models))
        for name, digest in models.SHA256.items():
            assert hashlib.sha256(face_models[name]).hexdigest() == digest
        assert b"Apache License" in face_models["LICENSE"]
        assert not any(f.startswith(("out/", "screenshots/")) or "zip_probe" in f for f in files)


def _clean_python(require):
    var = "MOMO_PRT_CLEAN_PYTHON" if sys.version_info[:2] == (3, 11) else \
        f"MOMO_PRT_CLEAN_PYTHON{sys.version_info[0]}{sys.version_info[1]}"
    clean = os.environ.get(var, "")
    require(bool(clean) and os.path.exists(clean), f"{var} (a venv with bpy only, this Python) is not set")
    return clean


@pytest.mark.slow
def test_install_into_clean_venv_import_and_fit(built_zips, repo, synthetic_low, tmp_path, require):
    clean = _clean_python(require)
    check = subprocess.run([clean, "-c", "import importlib.util as u, sys; print(sys.version_info[:2]); "
                                         "print(u.find_spec('h5py') or u.find_spec('scipy') or u.find_spec('embreex'))"],
                           capture_output=True, text=True)
    version, spec = check.stdout.split("\n")[:2]
    assert spec.strip() == "None", "the clean venv must not have h5py, scipy or embreex"
    assert version == str(sys.version_info[:2]), "the clean venv must run this tier's Python"
    linux = next(z for z in built_zips if "linux_x64" in z.name)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    r = subprocess.run([clean, str(repo / "tools" / "install_smoke.py"), linux, synthetic_low["face"], tmp_path / "work"],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    out = json.loads(next(l for l in r.stdout.splitlines() if l.startswith("SMOKE "))[6:])
    assert out["enabled"], out
    site = f"/extensions/.local/lib/python{sys.version_info[0]}.{sys.version_info[1]}/site-packages/"
    assert all(site in out[k] for k in ("h5py", "scipy", "embreex")), out
    assert out["ray_method"] == "embree" and out["ray_hits"] == [True, False], out
    assert out["import_result"] == ["FINISHED"] and out["vertices"] == 1520
    assert out["face_module"].startswith("bl_ext.user_default.momo_prt")
    assert out["fit_result"] == ["FINISHED"] and out["fit_iterations"] == 150, out
    assert out["fit_landmark_error"] < 3.0 and out["fit_image_error"] < 0.1, out
    # the modal fit's worker process: the installed package, the zip's wheels, the same fit
    assert out["worker_last"] == "result" and out["worker_same_fit"], out
    # the detector runs from the installed package, with the model files the zip carries
    assert out["detect_unavailable"] is None and "momo_prt" in out["face_models"], out
    assert out["detect_result"] == ["FINISHED"] and out["detected"] >= 20, out
