import os

import bpy
import numpy as np
import pytest

from momo_prt.blender import faces
from momo_prt.core.files.model_io import read_model


def _import(path):
    return bpy.ops.momo_prt.import_model(filepath=str(path))


def test_import_creates_active_face_with_albedo_and_landmarks(synthetic_low):
    assert _import(synthetic_low["face"]) == {"FINISHED"}
    obj = bpy.context.active_object
    model = read_model(synthetic_low["face"])
    assert obj.momo_prt.is_face and obj.type == "MESH"
    assert len(obj.data.vertices) == model.n_vertices
    assert len(obj.data.polygons) == model.n_triangles
    assert tuple(obj.scale) == pytest.approx((0.001,) * 3)
    np.testing.assert_allclose(faces.read_points(obj.data), model.mean().points, atol=1e-4)
    np.testing.assert_allclose(faces.read_colors(obj.data), model.mean().colors, atol=1e-6)
    names = {vg.name for vg in obj.vertex_groups}
    assert {faces.LANDMARK_PREFIX + n for n in model.landmarks} == names
    vg = obj.vertex_groups[faces.LANDMARK_PREFIX + "center.nose.tip"]
    members = [v.index for v in obj.data.vertices if any(g.group == vg.index for g in v.groups)]
    assert members == [model.landmarks["center.nose.tip"].vertex]
    assert os.path.samefile(obj.momo_prt.model_path, synthetic_low["face"])
    assert len(obj.momo_prt.shape) == model.shape.rank
    assert obj.active_material.name == faces.MATERIAL_NAME


def test_slider_updates_mesh_live(synthetic_low):
    _import(synthetic_low["face"])
    obj = bpy.context.active_object
    model = read_model(synthetic_low["face"])
    obj.momo_prt.shape[0].value = 2.0
    obj.momo_prt.color[1].value = -1.5
    np.testing.assert_allclose(faces.read_points(obj.data), model.shape_points([2.0]), atol=1e-3)
    np.testing.assert_allclose(faces.read_colors(obj.data), model.colors([0.0, -1.5]), atol=1e-5)


def test_random_is_seeded_and_reset_restores_mean(synthetic_low):
    _import(synthetic_low["face"])
    obj = bpy.context.active_object
    model = read_model(synthetic_low["face"])
    assert bpy.ops.momo_prt.random_face(seed=7) == {"FINISHED"}
    expected = model.sample(np.random.default_rng(7))
    np.testing.assert_allclose([c.value for c in obj.momo_prt.shape], expected.shape, atol=1e-6)
    np.testing.assert_allclose([c.value for c in obj.momo_prt.expression], expected.expression, atol=1e-6)
    np.testing.assert_allclose(faces.read_points(obj.data), model.shape_points(expected.shape, expected.expression),
                               atol=2e-3)
    assert bpy.ops.momo_prt.reset_face() == {"FINISHED"}
    np.testing.assert_allclose(faces.read_points(obj.data), model.mean().points, atol=1e-4)


def test_bad_file_adds_nothing(tmp_path):
    bad = tmp_path / "not_a_model.h5"
    bad.write_bytes(b"this is not hdf5")
    n_objects, n_meshes = len(bpy.data.objects), len(bpy.data.meshes)
    with pytest.raises(RuntimeError, match="not an HDF5 file"):
        _import(bad)
    assert len(bpy.data.objects) == n_objects and len(bpy.data.meshes) == n_meshes


def test_reopened_blend_reloads_model_and_reports_moved_file(synthetic_low, tmp_path):
    import shutil
    model_copy = tmp_path / "copy.h5"
    shutil.copy(synthetic_low["face"], model_copy)
    _import(model_copy)
    blend = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    faces.forget_models()
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    obj = bpy.data.objects["copy"]
    obj.momo_prt.shape[0].value = 1.0          # re-opens the model on demand
    assert obj.momo_prt.status == ""
    model = read_model(model_copy)
    np.testing.assert_allclose(faces.read_points(obj.data), model.shape_points([1.0]), atol=1e-3)
    os.remove(model_copy)
    faces.forget_models()
    obj.momo_prt.shape[0].value = 0.5
    assert "model file not found" in obj.momo_prt.status


def test_register_unregister_round_trip(registered_addon):
    registered_addon.unregister()
    assert not hasattr(bpy.types.Scene, "momo_prt")
    registered_addon.register()
    assert hasattr(bpy.types.Scene, "momo_prt")
    assert hasattr(bpy.ops.momo_prt, "import_model")
