"""Textures in Blender: cli.py texture after a real fit, the exports opened again by Blender's
OBJ and glTF importers, and the Bake Photo Texture / Show Texture operators."""
import json
import os

import addon_utils
import bpy
import numpy as np
import pytest

from momo_prt.blender import textures
from momo_prt.blender.images import read_image, write_png
from momo_prt.core.files.landmarks import write_tlms
from momo_prt.core.files.model_io import read_model
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.files.params_io import read_rps, write_rps
from momo_prt.core.render.renderer import MoMoRenderer, PRTRenderer
from momo_prt.core.texture import photo_texture as tx
from momo_prt.core.texture import uv as uvm


def _truth(n=8):
    L = np.zeros((9, 3))
    L[0], L[1], L[2], L[3] = [1.0, 0.95, 0.9], [0.5, 0.45, 0.4], [0.25, 0.25, 0.25], [-0.3, -0.3, -0.3]
    return RenderParameter.default_square().with_image_size(ImageSize(160, 160)).with_pose(
        Pose(1.0, (15, -10, -1000), yaw=0.3, pitch=-0.05)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance(tuple(np.random.default_rng(0).normal(0, 1, n)), tuple(np.random.default_rng(1).normal(0, 1, n))))


@pytest.fixture(scope="module")
def fitted(synthetic_low, tmp_path_factory, cli):
    """A PRT target of the built-in face (transfer model by the CLI), fitted by the CLI with PRT."""
    d = tmp_path_factory.mktemp("texture_fit")
    r = cli("transfer-model", synthetic_low["deluminated"], "--out", d / "tm.h5", "--components", "4",
            "--shapes", "8", "--expression-components", "0", "--samples", "256")
    assert r.returncode == 0, r.stderr
    from momo_prt.core.files.transfer_model_io import read_transfer_model
    tm = read_transfer_model(d / "tm.h5")
    delum = read_model(synthetic_low["deluminated"]).truncate(8, 8).neutral()
    truth = _truth()
    img = PRTRenderer(delum, tm).render(truth)
    img[img[..., 3] == 0, :3] = [0.35, 0.4, 0.45]
    img[..., 3] = 1.0
    write_png(d / "t.png", img)
    write_tlms(d / "t.tlms", MoMoRenderer(delum).render_landmarks(truth))
    write_rps(d / "gt.rps", truth)
    r = cli("fit", synthetic_low["deluminated"], "--image", d / "t.png", "--landmarks", d / "t.tlms",
            "--out", d / "fit", "--iterations", "600", "--landmark-iterations", "200", "--shape-components", "8",
            "--color-components", "8", "--expression-components", "0", "--transfer-model", d / "tm.h5", "--seed", "1")
    assert r.returncode == 0, r.stderr
    return {"dir": d, "tm": d / "tm.h5", "fit": d / "fit" / "fit.rps", "image": d / "t.png", "truth": truth,
            "model": synthetic_low["deluminated"]}


@pytest.mark.slow
def test_cli_texture_after_a_fit_writes_textures_and_meshes_that_blender_opens(fitted, cli, tmp_path):
    out = tmp_path / "tex"
    r = cli("texture", fitted["model"], "--fit", fitted["fit"], "--image", fitted["image"], "--out", out,
            "--size", "256", "--transfer-model", fitted["tm"])
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["delighting"] == "prt" and 0.2 < res["photo_fraction"] < 0.9
    for f in ("texture_photo.png", "texture_albedo.png", "texture_albedo_local.png",
              "texture_delighting_difference.png", "face.obj", "face.mtl", "face.glb"):
        assert (out / f).exists(), f
    assert read_image(out / "texture_albedo.png").shape == (256, 256, 4)
    # the layout is stored next to the model, and used again
    assert os.path.exists(uvm.layout_path(fitted["model"]))
    # the photo texture looked up again under the fitted camera matches the photo about as well as the fit
    model = read_model(fitted["model"])
    fit = read_rps(fitted["fit"])
    target = read_image(fitted["image"])
    uv = uvm.layout_for(model, fitted["model"])
    back = tx.render_textured(model, fit, uv, read_image(out / "texture_photo.png")[..., :3])
    m = back[..., 3] > 0
    err_texture = np.abs(back[..., :3] - target[..., :3]).mean(2)[m].mean()
    summary = json.loads((fitted["fit"].parent / "summary.json").read_text())
    assert err_texture < max(0.5 * summary["avgImageError"], 0.01), (err_texture, summary["avgImageError"])

    bpy.ops.wm.obj_import(filepath=str(out / "face.obj"))
    obj = bpy.context.selected_objects[0]
    assert len(obj.data.vertices) == model.n_vertices and len(obj.data.uv_layers) == 1
    mat = obj.active_material
    assert mat is not None and any(n.type == "TEX_IMAGE" and n.image is not None and n.image.size[0] == 256
                                   for n in mat.node_tree.nodes)
    addon_utils.enable("io_scene_gltf2", default_set=True)
    bpy.ops.import_scene.gltf(filepath=str(out / "face.glb"))
    g = bpy.context.selected_objects[0]
    assert len(g.data.vertices) == model.n_vertices and len(g.data.uv_layers) == 1
    tex = [n for n in g.active_material.node_tree.nodes if n.type == "TEX_IMAGE"]
    assert tex and tex[0].image.size[:] == (256, 256)
    # the same place and size in both: OBJ in mm (Blender shows it as imported), glTF in metres
    obj_pts = np.array([v.co for v in obj.data.vertices]) @ np.array(obj.matrix_world)[:3, :3].T
    g_pts = np.array([v.co for v in g.data.vertices]) @ np.array(g.matrix_world)[:3, :3].T
    np.testing.assert_allclose(g_pts * 1000, obj_pts, atol=1e-2)


@pytest.mark.slow
def test_cli_texture_bad_inputs_are_one_line_errors(fitted, cli, tmp_path, synthetic_low):
    base = [fitted["model"], "--fit", fitted["fit"], "--image", fitted["image"], "--out", tmp_path / "o"]
    r = cli("texture", *base, "--size", "0")
    assert r.returncode == 1 and "--size must be a positive" in r.stderr and r.stderr.count("\n") == 1
    r = cli("texture", fitted["model"], "--fit", fitted["fit"], "--image", tmp_path / "missing.png",
            "--out", tmp_path / "o")
    assert r.returncode == 1 and "missing.png: image file not found" in r.stderr and r.stderr.count("\n") == 1
    other = read_rps(fitted["fit"])
    write_rps(tmp_path / "other.rps", other.with_momo(other.momo.copy_with(shape=(0.1,) * (read_model(fitted["model"]).shape.rank + 1))))
    r = cli("texture", fitted["model"], "--fit", tmp_path / "other.rps", "--image", fitted["image"],
            "--out", tmp_path / "o")
    assert r.returncode == 1 and "a fit of another model" in r.stderr and r.stderr.count("\n") == 1
    # the same ranks, another model (face.h5's colours carry occlusion): the fit's manifest tells
    r = cli("texture", synthetic_low["face"], "--fit", fitted["fit"], "--image", fitted["image"],
            "--out", tmp_path / "o")
    assert r.returncode == 1 and "this fit is of" in r.stderr and "model fingerprint differs" in r.stderr, r.stderr
    r = cli("render", synthetic_low["face"], "--params", fitted["fit"], "--out", tmp_path / "o.png")
    assert r.returncode == 1 and "this fit is of" in r.stderr and r.stderr.count("\n") == 1
    # two pairs given swapped: the photo of another size than the fit's image, named with its pair
    from momo_prt.blender.images import read_image, write_png
    small = read_image(fitted["image"])[::2, ::2]
    write_png(tmp_path / "small.png", small)
    small_fit = other.with_image_size(type(other.image_size)(small.shape[1], small.shape[0]))
    write_rps(tmp_path / "small.rps", small_fit)
    r = cli("texture", fitted["model"], "--fit", fitted["fit"], "--image", tmp_path / "small.png", "--fit",
            tmp_path / "small.rps", "--image", fitted["image"], "--out", tmp_path / "o")
    assert r.returncode == 1 and r.stderr.count("\n") == 1 and "(pair 1: give each --fit with its own --image" in r.stderr, \
        r.stderr
    assert not (tmp_path / "o").exists() and not (tmp_path / "o.png").exists()    # nothing written on errors


@pytest.mark.slow
def test_bake_photo_texture_operator_after_a_fit(synthetic_low, fitted, tmp_path):
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    s = bpy.context.scene.momo_prt
    s.deluminated_model_path, s.transfer_model_path = fitted["model"], str(fitted["tm"])
    s.fit_use_prt = True
    lms = fitted["dir"] / "t.tlms"
    assert bpy.ops.momo_prt.fit(image=str(fitted["image"]), landmarks=str(lms), iterations=200) == {"FINISHED"}
    face = bpy.context.active_object
    assert bpy.ops.momo_prt.bake_photo_texture(size=128) == {"FINISHED"}
    me = face.data
    assert textures.UV_MAP in me.uv_layers
    uv = textures.read_uv_map(me)
    loops = np.empty(len(me.loops), np.int64)
    me.loops.foreach_get("vertex_index", loops)
    layout = uvm.layout_for(read_model(fitted["model"]), fitted["model"])
    np.testing.assert_allclose(uv, layout[loops], atol=1e-6)
    for kind, name, *_ in textures.TEXTURES:
        img = bpy.data.images[name]
        assert img.size[:] == (128, 128) and img.packed_file is not None, name
    mat = me.materials[0]
    assert mat.name == textures.MATERIAL
    nodes = mat.node_tree.nodes
    assert nodes["texture"].image.name == textures.TEXTURES[0][1] and nodes["unlit"].inputs["Fac"].default_value == 0
    albedo = textures.image_array(bpy.data.images[textures.TEXTURES[0][1]])
    assert 0.2 < albedo.mean() < 0.9
    assert bpy.ops.momo_prt.show_texture(kind="PHOTO") == {"FINISHED"}
    assert nodes["texture"].image.name == "MoMo photo texture" and nodes["unlit"].inputs["Fac"].default_value == 1
    assert s.texture_mode == "PHOTO"
    # the exports write a set: a new folder gets it with its manifest; a folder of other files is refused
    from momo_prt.core.files.output_set import is_complete
    assert bpy.ops.momo_prt.export_textured_face(directory=str(tmp_path / "tex"), size=64) == {"FINISHED"}
    assert is_complete(tmp_path / "tex") and (tmp_path / "tex" / "face.glb").exists()
    assert bpy.ops.momo_prt.export_fit(directory=str(tmp_path / "fitset")) == {"FINISHED"}
    assert is_complete(tmp_path / "fitset") and (tmp_path / "fitset" / "fit.rps").exists()
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine")
    with pytest.raises(RuntimeError, match="mine: holds files this command did not write"):
        bpy.ops.momo_prt.export_fit(directory=str(tmp_path / "mine"))
    assert sorted(p.name for p in (tmp_path / "mine").iterdir()) == ["notes.txt"]
    # the .blend keeps the packed images, also those the material does not show
    path = tmp_path / "textured.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    img = bpy.data.images["MoMo albedo texture"]
    np.testing.assert_allclose(textures.image_array(img), albedo, atol=1 / 255 + 1e-6)


def test_bake_photo_texture_errors(synthetic_low, fitted, tmp_path):
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    with pytest.raises(RuntimeError, match="fit the face first"):
        bpy.ops.momo_prt.bake_photo_texture()
    with pytest.raises(RuntimeError, match="bake the photo texture first"):
        bpy.ops.momo_prt.show_texture(kind="ALBEDO")
