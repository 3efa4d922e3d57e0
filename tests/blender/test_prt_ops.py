"""Self-shadowing operators through bpy.ops (execute path; the modal path runs in the UI tier)."""
import bpy
import numpy as np
import pytest

from momo_prt.blender import raycast
from momo_prt.core.prt import transfer as tr
from momo_prt.core.model.mesh import vertex_normals
from momo_prt.core.files.model_io import read_model
from momo_prt.core.files.transfer_model_io import read_transfer_model
from momo_prt.blender.faces import AO_ATTRIBUTE, read_transfer_attributes


@pytest.fixture()
def face(synthetic_low):
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    s = bpy.context.scene.momo_prt
    s.prt_samples, s.prt_components, s.prt_shapes = 64, 2, 3
    s.prt_expression_components = 0
    return bpy.context.active_object


def test_bake_transfer_writes_attributes_and_ao(face, synthetic_low):
    assert bpy.ops.momo_prt.bake_transfer() == {"FINISHED"}
    t = read_transfer_attributes(face.data)
    m = read_model(synthetic_low["face"])
    ref = raycast.bake_transfer(m.points, m.triangles, vertex_normals(m.points, m.triangles), 64, 3)
    np.testing.assert_allclose(t, ref, atol=1e-5)
    ao = face.data.color_attributes[AO_ATTRIBUTE]
    buf = np.empty(len(ao.data) * 4, np.float32)
    ao.data.foreach_get("color", buf)
    np.testing.assert_allclose(buf.reshape(-1, 4)[:, 0], np.clip(tr.ambient_occlusion(ref), 0, 1), atol=1e-5)
    assert face.data.color_attributes.active_color.name == AO_ATTRIBUTE


def test_bake_with_cycles_backend(face):
    bpy.context.scene.momo_prt.prt_backend = "CYCLES"
    bpy.context.scene.momo_prt.prt_samples = 16
    assert bpy.ops.momo_prt.bake_transfer() == {"FINISHED"}
    assert read_transfer_attributes(face.data).shape == (len(face.data.vertices), 9)


def test_build_transfer_model_and_deluminate(face, tmp_path):
    out = tmp_path / "tm.h5"
    assert bpy.ops.momo_prt.build_transfer_model(filepath=str(out)) == {"FINISHED"}
    tm = read_transfer_model(out)
    assert tm.n_components == 2 and tm.shape_samples == 3 and tm.held_out["samples"] == 2
    assert bpy.context.scene.momo_prt.transfer_model_path == str(out)
    assert len(list((tmp_path / ".transfer-cache").iterdir())) == 5
    d = tmp_path / "d.h5"
    assert bpy.ops.momo_prt.deluminate_model(filepath=str(d)) == {"FINISHED"}
    assert read_model(d).color.rank == read_model(face.momo_prt.model_path).color.rank


def test_errors_are_reported_and_jobs_do_not_overlap(face):
    bpy.context.scene.momo_prt.prt_bounces = 2
    with pytest.raises(RuntimeError, match="Cycles backend"):
        bpy.ops.momo_prt.bake_transfer()
    assert not bpy.context.window_manager.momo_prt.is_running       # ended cleanly
    bpy.context.scene.momo_prt.prt_bounces = 0
    bpy.context.window_manager.momo_prt.is_running = True
    assert not bpy.ops.momo_prt.bake_transfer.poll()
    bpy.context.window_manager.momo_prt.is_running = False
    with pytest.raises(RuntimeError, match="transfer model"):
        bpy.ops.momo_prt.deluminate_model(filepath="/tmp/never.h5")


def test_experiment_operators(face, synthetic_low, tmp_path):
    s = bpy.context.scene.momo_prt
    assert bpy.ops.momo_prt.build_transfer_model(filepath=str(tmp_path / "tm.h5")) == {"FINISHED"}
    s.deluminated_model_path = synthetic_low["deluminated"]
    s.experiment_targets, s.experiment_candidates, s.experiment_iterations = 2, 2, 10
    s.experiment_folder = str(tmp_path / "exp")
    s.fit_shape_components = 50
    assert bpy.ops.momo_prt.run_experiment(kind="QUANTITATIVE") == {"FINISHED"}
    assert s.experiment_report.endswith("report.md") and (tmp_path / "exp/quantitative/metrics.csv").exists()
    assert "boxplots.png" in bpy.data.images
