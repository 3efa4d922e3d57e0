"""The CLI through the bpy-wheel Python: synth with real ray casting; PLY that Blender imports."""
import json

import bpy
import numpy as np
import pytest

from momo_prt.core.files.model_io import read_model


def test_synth_writes_both_models(cli, tmp_path):
    r = cli("synth", "--out", tmp_path, "--level", "low", "--seed", "2")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    face, delum = read_model(out["face"]), read_model(out["deluminated"])
    assert face.n_vertices == delum.n_vertices == 1520
    ratio = face.color.mean / delum.color.mean
    assert ratio.min() < 0.85 and ratio.max() <= 1.0 + 1e-6
    dense = {k: v.vertex for k, v in delum.landmarks.items() if k.startswith("mediapipe.")}
    assert len(dense) > 350 and dense == {k: v.vertex for k, v in face.landmarks.items() if k.startswith("mediapipe.")}
    assert "note: dense landmarks: " in r.stderr


def test_synth_with_skin_tones_writes_the_skin_tone_colour_model(cli, tmp_path):
    """``synth --skin-tones`` (real ray casting, no dense landmarks: not what this checks): its
    mean albedo scaled per channel in the first three colour modes of both files, the option in
    its result; the default's is not."""
    from momo_prt.core.model.albedo_span import scaled_mean_rank
    r = cli("synth", "--out", tmp_path, "--level", "low", "--skin-tones", "--no-dense-landmarks")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["skin_tones"] is True
    for key in ("face", "deluminated"):
        m = read_model(out[key])
        assert scaled_mean_rank(m.color.mean, m.color.basis) == 3, key
        assert m.color.variance[0] > 100 * m.color.variance[3]
    r = cli("synth", "--out", tmp_path / "default", "--level", "low", "--no-dense-landmarks")
    m = read_model(json.loads(r.stdout.strip().splitlines()[-1])["face"])
    assert scaled_mean_rank(m.color.mean, m.color.basis) in (None, 40)


def test_instance_ply_imports_into_blender_with_colours(cli, synthetic_low, tmp_path):
    out = tmp_path / "face.ply"
    r = cli("instance", synthetic_low["face"], "--shape", "1.5,-1", "--color", "2", "--out", out)
    assert r.returncode == 0, r.stderr
    # LINEAR: bytes are taken as they are (byte/255); the model's colours are linear RGB
    bpy.ops.wm.ply_import(filepath=str(out), import_colors="LINEAR")
    obj = bpy.context.selected_objects[0]
    model = read_model(synthetic_low["face"])
    assert len(obj.data.vertices) == model.n_vertices
    assert len(obj.data.polygons) == model.n_triangles
    attr = obj.data.color_attributes[0]
    assert attr.domain == "POINT"
    buf = np.empty(len(attr.data) * 4, np.float32)
    attr.data.foreach_get("color", buf)
    expected = np.floor(np.clip(model.colors([2.0]), 0, 1) * 255) / 255
    np.testing.assert_allclose(buf.reshape(-1, 4)[:, :3], expected, atol=1e-6)


def test_render_writes_png_and_landmarks_matching_the_core(cli, synthetic_low, tmp_path):
    from momo_prt.blender.images import read_image, to_bytes
    from momo_prt.core.files.landmarks import read_tlms
    from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter
    from momo_prt.core.files.params_io import write_rps
    from momo_prt.core.render.renderer import MoMoRenderer
    p = RenderParameter.default_square().with_image_size(ImageSize(200, 150)).with_pose(
        Pose(1.0, (0, 10, -1000), yaw=0.3)).with_momo(MoMoInstance((0.5, 0.2), (1.0,)))
    write_rps(tmp_path / "p.rps", p)
    out, lms = tmp_path / "r.png", tmp_path / "r.tlms"
    r = cli("render", synthetic_low["face"], "--params", tmp_path / "p.rps", "--out", out, "--landmarks-out", lms,
            "--shape", "1.5")
    assert r.returncode == 0, r.stderr
    model = read_model(synthetic_low["face"])
    expected_params = p.with_momo(p.momo.copy_with(shape=(1.5,)))
    expected = MoMoRenderer(model).render(expected_params)
    np.testing.assert_array_equal(read_image(out), to_bytes(expected) / 255.0)
    got = {l.name: l.point for l in read_tlms(lms, 2)}
    for lm in MoMoRenderer(model).render_landmarks(expected_params):
        np.testing.assert_allclose(got[lm.name], lm.point, atol=1e-4)   # TLMS is float32


def test_render_bad_rps_names_the_field(cli, synthetic_low, tmp_path):
    (tmp_path / "bad.rps").write_text('{"version": "V4.0", "pose": {}}')
    r = cli("render", synthetic_low["face"], "--params", tmp_path / "bad.rps", "--out", tmp_path / "x.png")
    assert r.returncode == 1 and "missing field" in r.stderr and "bad.rps" in r.stderr
    assert not (tmp_path / "x.png").exists()


@pytest.mark.slow
def test_bake_and_transfer_model_and_prt_render(cli, synthetic_low, tmp_path):
    from momo_prt.blender.images import read_image
    from momo_prt.core.render.params import ImageSize, RenderParameter, SphericalHarmonicsLight
    from momo_prt.core.files.params_io import write_rps
    from momo_prt.core.files.transfer_model_io import read_transfer_model
    delum = synthetic_low["deluminated"]
    r = cli("bake", delum, "--out", tmp_path / "t.h5", "--samples", "128")
    assert r.returncode == 0, r.stderr
    baked = json.loads(r.stdout.strip().splitlines()[-1])
    assert 0.3 < baked["ambient_occlusion"]["min"] < 0.9 and baked["ambient_occlusion"]["mean"] > 0.9
    r = cli("transfer-model", delum, "--out", tmp_path / "tm.h5", "--components", "3", "--shapes", "10",
            "--expression-components", "2", "--samples", "128", "--cache", tmp_path / "cache")
    assert r.returncode == 0, r.stderr
    tm = read_transfer_model(tmp_path / "tm.h5")
    assert tm.n_components == 3 and tm.n_expression_components == 2 and tm.shape_samples == 10 and tm.backend == "bvh"
    assert tm.held_out["samples"] == 2 and tm.held_out["transferRelRMS"] < 0.15
    assert len(list((tmp_path / "cache").iterdir())) == 12
    L = np.zeros((9, 3))
    L[0], L[1] = 1.0, 0.6                                       # light from above
    p = RenderParameter.default_square().with_image_size(ImageSize(128, 128)).with_environment_map(
        SphericalHarmonicsLight(L))
    write_rps(tmp_path / "p.rps", p)
    for name, extra in (("prt", ["--transfer-model", tmp_path / "tm.h5"]), ("local", [])):
        r = cli("render", delum, "--params", tmp_path / "p.rps", "--out", tmp_path / f"{name}.png", *extra)
        assert r.returncode == 0, r.stderr
    prt, local = read_image(tmp_path / "prt.png"), read_image(tmp_path / "local.png")
    m = prt[..., 3] == 1
    assert (prt[m, :3] <= local[m, :3] + 2 / 255).mean() > 0.97     # occlusion only darkens
    assert (local[m, :3] - prt[m, :3]).max() > 0.1                 # and visibly so somewhere


@pytest.mark.slow
def test_transfer_model_bad_input(cli, synthetic_low, tmp_path):
    r = cli("transfer-model", synthetic_low["face"], "--out", tmp_path / "tm.h5", "--components", "5",
            "--shapes", "3")
    assert r.returncode == 1 and "at least K+J+1" in r.stderr
    r = cli("bake", synthetic_low["face"], "--out", tmp_path / "t.h5", "--bands", "7")
    assert r.returncode == 1 and "bands" in r.stderr
    r = cli("bake", synthetic_low["face"], "--out", tmp_path / "t.h5", "--bounces", "1")
    assert r.returncode == 1 and "Cycles" in r.stderr
    assert not (tmp_path / "tm.h5").exists() and not (tmp_path / "t.h5").exists()


def test_deluminating_face_h5_recovers_the_albedo_model(cli, synthetic_low, tmp_path):
    from momo_prt.core.prt.delumination import principal_angles
    face, delum = synthetic_low["face"], synthetic_low["deluminated"]
    r = cli("transfer-model", face, "--out", tmp_path / "tm.h5", "--components", "3", "--shapes", "6",
            "--expression-components", "0", "--samples", "128")
    assert r.returncode == 0, r.stderr
    r = cli("deluminate", face, "--transfer-model", tmp_path / "tm.h5", "--out", tmp_path / "d.h5")
    assert r.returncode == 0, r.stderr
    got, truth, original = read_model(tmp_path / "d.h5"), read_model(delum), read_model(face)
    err = np.abs(got.color.mean - truth.color.mean) / truth.color.mean
    before = np.abs(original.color.mean - truth.color.mean) / truth.color.mean
    assert err.mean() < 0.02 and err.mean() < 0.5 * before.mean()
    angles = np.degrees(principal_angles(np.asarray(got.color.basis)[:, :5], np.asarray(truth.color.basis)[:, :5]))
    print("principal angles of the first 5 colour components (degrees):", np.round(angles, 2))
    assert angles.max() < 5, angles
    np.testing.assert_allclose(got.color.variance[:5], truth.color.variance[:5], rtol=0.1)
    assert got.color.rank == truth.color.rank
    np.testing.assert_array_equal(got.shape.basis, original.shape.basis)
    assert got.landmarks.keys() == original.landmarks.keys()


def test_bake_with_cycles_backend(cli, synthetic_low, tmp_path):
    from momo_prt.core.files.transfer_model_io import read_transfer_model
    r = cli("bake", synthetic_low["deluminated"], "--out", tmp_path / "t.h5", "--samples", "32", "--backend", "cycles")
    assert r.returncode == 0, r.stderr
    t = read_transfer_model(tmp_path / "t.h5")
    assert t.backend == "cycles" and t.n_coefficients == 9 and t.n_components == 0
    assert 0.8 < json.loads(r.stdout.strip().splitlines()[-1])["ambient_occlusion"]["mean"] < 1.0


def test_cli_errors_are_one_clean_line(cli, synthetic_low, tmp_path):
    """No exception class names, no Blender log lines: one `error: …` line naming the file."""
    r = cli("synth", "--out", "/proc/nope", "--level", "low")
    assert r.returncode == 1 and r.stderr.strip() == "error: /proc/nope: No such file or directory", r.stderr
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    (tmp_path / "t.tlms").write_text("center.nose.tip 1 3 3\n")
    r = cli("fit", synthetic_low["face"], "--image", bad, "--landmarks", tmp_path / "t.tlms", "--out", tmp_path / "o")
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == [f"error: {bad}: cannot read image (unsupported or corrupt file)"], r.stderr
    assert "IMB_" not in r.stdout + r.stderr and "Error" not in r.stdout
