"""File > Import with face models of other formats (converted beside the source, reused while it
is unchanged), blendshape sliders with their names, and a fit that leaves the blendshapes as
named shape keys (SFM's six here; ICT's 53 ARKit names in the ICT test)."""
from __future__ import annotations

import json
import shutil

import bpy
import numpy as np
import pytest

from momo_prt.blender import faces, shape_keys
from momo_prt.blender.images import write_png
from momo_prt.core.files.landmarks import write_tlms
from momo_prt.core.files.model_io import read_model
from momo_prt.core.files.params_io import from_json
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer


@pytest.fixture()
def sfm_copy(eos_sfm, tmp_path):
    """eos's files copied into a writable folder (../shared is read-only)."""
    for name in ("sfm_shape_3448.bin", "expression_blendshapes_3448.bin", "ibug_to_sfm.txt"):
        shutil.copy(eos_sfm / name, tmp_path / name)
    return tmp_path / "sfm_shape_3448.bin"


def test_import_converts_beside_the_source_and_reuses_it(sfm_copy):
    assert bpy.ops.momo_prt.import_model(filepath=str(sfm_copy)) == {"FINISHED"}
    h5 = sfm_copy.with_suffix(".h5")
    assert h5.is_file()
    obj = bpy.context.active_object
    assert obj.momo_prt.model_path == str(h5) and len(obj.data.vertices) == 3448
    assert [c.name for c in obj.momo_prt.expression] == ["anger", "disgust", "fear", "happiness", "sadness", "surprise"]
    stamp = h5.stat().st_mtime_ns
    assert bpy.ops.momo_prt.import_model(filepath=str(sfm_copy)) == {"FINISHED"}
    assert h5.stat().st_mtime_ns == stamp                    # reused, not converted again


def test_a_bad_source_is_one_error_and_leaves_the_scene(tmp_path):
    bad = tmp_path / "generic_model.pkl"
    bad.write_bytes(b"\x80\x02cos\nsystem\nq\x00.")
    before = set(bpy.data.objects.keys())
    with pytest.raises(RuntimeError, match=r"generic_model.pkl: the pickle asks for os.system"):
        bpy.ops.momo_prt.import_model(filepath=str(bad))
    assert set(bpy.data.objects.keys()) == before and not bad.with_suffix(".h5").exists()


def test_a_fit_leaves_named_blendshape_keys_with_their_weights(sfm_copy, tmp_path):
    bpy.ops.momo_prt.import_model(filepath=str(sfm_copy))
    obj = bpy.context.active_object
    model = read_model(obj.momo_prt.model_path)
    L = np.zeros((9, 3))
    L[0], L[1] = [1.0, 0.9, 0.8], [0.3, 0.25, 0.2]
    weights = (0.0, 0.0, 0.0, 0.8, 0.0, 0.0)                  # happiness
    truth = RenderParameter.default_square().with_image_size(ImageSize(128, 128)).with_pose(
        Pose(1.0, (0, 0, -1000), yaw=0.15)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance((0.5,) * 6, (), weights))
    r = MoMoRenderer(model.truncate(6, 6, 6))
    img = r.render(truth)
    img[img[..., 3] == 0, :3] = 0.4
    img[..., 3] = 1.0
    write_png(tmp_path / "t.png", img)
    write_tlms(tmp_path / "t.tlms", r.render_landmarks(truth))
    s = bpy.context.scene.momo_prt
    s.fit_shape_components, s.fit_color_components = 6, 6
    assert bpy.ops.momo_prt.fit(image=str(tmp_path / "t.png"), landmarks=str(tmp_path / "t.tlms"),
                                iterations=600) == {"FINISHED"}
    params = from_json(json.loads(obj.momo_prt.fit_rps))
    w = np.asarray(params.momo.expression)
    assert w.size == 6 and w.min() >= 0 and w.max() <= 1
    keys = obj.data.shape_keys.key_blocks
    assert [k.name for k in keys] == ["Basis", "anger", "disgust", "fear", "happiness", "sadness", "surprise",
                                      shape_keys.EXPRESSION_MIX_KEY, shape_keys.NEUTRAL_IDENTITY_KEY]
    for name, value in zip(model.expression.names, w):
        assert keys[name].value == pytest.approx(value, abs=1e-6)
        assert (keys[name].slider_min, keys[name].slider_max) == (0.0, 1.0)
    happy = np.array([v.co for v in keys["happiness"].data]) - np.array([v.co for v in keys["Basis"].data])
    np.testing.assert_allclose(happy, model.expression.deltas[:, 3].reshape(-1, 3), atol=1e-3)   # full strength
    # the photo texture lands in the source's own UV layout (SFM's per-vertex UVs, as corners)
    assert bpy.ops.momo_prt.bake_photo_texture(size=128) == {"FINISHED"}
    from momo_prt.blender.textures import UV_MAP, read_uv_map
    uvs, corners = model.uv
    np.testing.assert_allclose(read_uv_map(obj.data, UV_MAP), uvs[corners.ravel()], atol=1e-6)


@pytest.fixture(scope="module")
def ict_copy(ict_facekit, tmp_path_factory):
    """The ICT subset copied into a writable folder once: the first import converts beside it,
    the next ones reuse the converted file."""
    folder = tmp_path_factory.mktemp("ictcopy") / "FaceXModel"
    shutil.copytree(ict_facekit, folder)
    return folder


@pytest.mark.slow
def test_ict_imports_from_its_mesh_file_with_arkit_sliders(ict_copy):
    folder = ict_copy
    tmp_path = folder.parent
    assert bpy.ops.momo_prt.import_model(filepath=str(folder / "generic_neutral_mesh.obj"), region="face") == {"FINISHED"}
    obj = bpy.context.active_object
    assert obj.momo_prt.model_path == str(tmp_path / "FaceXModel_face.h5")
    names = [c.name for c in obj.momo_prt.expression]
    assert len(names) == 53 and {"jawOpen", "mouthSmile_L", "eyeBlink_R"} <= set(names)
    assert len(obj.data.vertices) == 9409 and faces.LANDMARK_PREFIX + "center.nose.tip" in obj.vertex_groups


def _evaluated(obj):
    dg = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(dg)
    me = ev.to_mesh()
    a = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", a)
    ev.to_mesh_clear()
    return a.reshape(-1, 3).astype(np.float64)


@pytest.mark.slow
def test_ict_parts_follow_the_face_and_its_arkit_keys(ict_copy, tmp_path):
    """Eyeballs, teeth, … come along as child objects; sliders move them; after a fit they have
    the face's key names, driven by the face's keys (jawOpen on the face opens the teeth)."""
    folder = ict_copy
    bpy.ops.momo_prt.import_model(filepath=str(folder), region="face")
    obj = bpy.context.active_object
    model = read_model(obj.momo_prt.model_path)
    parts = {c["momo_prt_part"]: c for c in obj.children}
    assert set(parts) == {p.name for p in model.parts} >= {"teeth", "sclera_left", "iris_left", "sclera_right", "iris_right", "gums_and_tongue"}
    teeth = next(p for p in model.parts if p.name == "teeth")
    jaw = model.expression.names.index("jawOpen")
    obj.momo_prt.expression[jaw].value = 1.0                      # a slider
    want = teeth.instance(None, np.eye(model.expression.rank)[jaw])
    np.testing.assert_allclose(faces.read_points(parts["teeth"].data), want, atol=1e-3)
    raw = np.array([[float(t) for t in l.split()[1:4]] for l in open(folder / "jawOpen.obj") if l.startswith("v ")])
    np.testing.assert_allclose(want, raw[17039:21451] * 10.0, atol=2e-3)          # the source's open jaw
    obj.momo_prt.expression[jaw].value = 0.0

    L = np.zeros((9, 3))
    L[0] = [1.0, 0.9, 0.8]
    w = np.zeros(model.expression.rank)
    w[jaw] = 0.6
    truth = RenderParameter.default_square().with_image_size(ImageSize(96, 96)).with_pose(
        Pose(1.0, (0, 0, -900), yaw=0.1)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance((0.0,) * 5, (), tuple(w)))
    r = MoMoRenderer(model.truncate(5, 5))
    img = r.render(truth)
    img[img[..., 3] == 0, :3] = 0.4
    img[..., 3] = 1.0
    write_png(tmp_path / "t.png", img)
    write_tlms(tmp_path / "t.tlms", r.render_landmarks(truth))
    s = bpy.context.scene.momo_prt
    s.fit_shape_components, s.fit_color_components = 5, 5
    assert bpy.ops.momo_prt.fit(image=str(tmp_path / "t.png"), landmarks=str(tmp_path / "t.tlms"),
                                iterations=100) == {"FINISHED"}
    face_keys = obj.data.shape_keys.key_blocks
    teeth_keys = parts["teeth"].data.shape_keys.key_blocks
    assert "jawOpen" in teeth_keys and "mouthSmile_L" in teeth_keys
    for k in face_keys:
        if k.name != "Basis":
            k.value = 0.0
    face_keys["jawOpen"].value = 1.0
    shape = np.array([c.value for c in obj.momo_prt.shape])
    np.testing.assert_allclose(_evaluated(parts["teeth"]), teeth.instance(shape, np.eye(model.expression.rank)[jaw]),
                               atol=1e-3)
