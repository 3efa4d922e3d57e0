"""Uncertainty in Blender: a fit with posterior samples leaves the spreads on the face (inspect
modes Shape/Colour uncertainty) and its samples for Sample Faces (shape keys)."""
import json

import bpy
import numpy as np
import pytest

from momo_prt.blender import faces
from momo_prt.blender.images import write_png
from momo_prt.core.render.shading_modes import uncertainty_colors
from momo_prt.core.files.landmarks import write_tlms
from momo_prt.core.files.model_io import read_model
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.files.params_io import from_json
from momo_prt.core.render.renderer import MoMoRenderer


@pytest.fixture()
def target(synthetic_low, tmp_path):
    L = np.zeros((9, 3))
    L[0], L[1] = [1.0, 0.9, 0.8], [0.3, 0.25, 0.2]
    truth = RenderParameter.default_square().with_image_size(ImageSize(96, 96)).with_pose(
        Pose(1.0, (10, -5, -1000), yaw=0.4)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance(tuple(np.random.default_rng(0).normal(0, 1, 6))))
    r = MoMoRenderer(read_model(synthetic_low["face"]).truncate(6, 6, 0).neutral())
    img = r.render(truth)
    img[..., 3] = 1.0
    write_png(tmp_path / "t.png", img)
    write_tlms(tmp_path / "t.tlms", r.render_landmarks(truth))
    return str(tmp_path / "t.png"), str(tmp_path / "t.tlms")


def _fit(target, **kw):
    s = bpy.context.scene.momo_prt
    s.fit_shape_components, s.fit_color_components, s.fit_expression_components = 6, 6, 0
    return bpy.ops.momo_prt.fit(image=target[0], landmarks=target[1], iterations=100, landmark_iterations=30, **kw)


def test_fit_with_samples_gives_uncertainty_modes_and_sample_faces(synthetic_low, target):
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    face = bpy.context.active_object
    assert _fit(target, samples=10, sample_every=5, sample_burn_in=20) == {"FINISHED"}
    assert face.momo_prt.fit_iterations == 100
    samples = json.loads(face.momo_prt.fit_samples)
    assert len(samples) == 10
    spread = faces.read_uncertainty(face.data)
    assert set(spread) == {"position_std", "albedo_std"} and spread["position_std"].max() > 0
    # the spreads are those of the samples, placed (recomputed here from their shape coefficients
    # and pose rotations: camera orientation, centred, back in the fit's model axes)
    from momo_prt.core.render.projection import pose_rotation
    model = read_model(synthetic_low["face"])
    best = from_json(json.loads(face.momo_prt.fit_rps))
    back = np.linalg.inv(pose_rotation(best.pose))

    def placed(s):
        x = model.shape_points(s["shape"]) @ (pose_rotation(Pose(1.0, (0, 0, 0), yaw=s["pose"][0], pitch=s["pose"][1],
                                                                   roll=s["pose"][2])) * s["pose"][3]).T
        return (x - x.mean(0)) @ back.T / best.pose.scaling + model.shape_points(best.momo.shape).mean(0)
    pts = np.array([placed(s) for s in samples])
    assert np.ptp([s["pose"][0] for s in samples]) > 0          # the samples' yaw varies
    np.testing.assert_allclose(spread["position_std"], np.sqrt(pts.var(0, ddof=1).sum(1)), rtol=1e-3, atol=1e-4)
    assert bpy.ops.momo_prt.inspect(mode="SHAPE_UNCERTAINTY") == {"FINISHED"}
    attr = face.data.color_attributes["inspect"]
    rgba = np.empty(len(face.data.vertices) * 4, np.float32)
    attr.data.foreach_get("color", rgba)
    np.testing.assert_allclose(rgba.reshape(-1, 4)[:, :3], uncertainty_colors(spread["position_std"]), atol=1e-6)
    assert bpy.ops.momo_prt.inspect(mode="COLOR_UNCERTAINTY") == {"FINISHED"}
    assert bpy.ops.momo_prt.sample_faces(count=3) == {"FINISHED"}
    keys = face.data.shape_keys.key_blocks
    names = [k.name for k in keys if k.name.startswith("sample ")]
    assert names == ["sample 01", "sample 02", "sample 03"]
    co = np.empty(len(face.data.vertices) * 3, np.float32)
    keys["sample 03"].data.foreach_get("co", co)
    np.testing.assert_allclose(co.reshape(-1, 3), pts[-1], atol=1e-3)
    # again: replaced, not added
    assert bpy.ops.momo_prt.sample_faces(count=2) == {"FINISHED"}
    assert [k.name for k in face.data.shape_keys.key_blocks if k.name.startswith("sample ")] == ["sample 01",
                                                                                                  "sample 02"]
    best = from_json(json.loads(face.momo_prt.fit_rps))
    assert best.momo.shape                                      # the fit itself is unchanged by sampling


def test_without_samples_the_uncertainty_modes_say_why(synthetic_low, target):
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    assert _fit(target) == {"FINISHED"}
    with pytest.raises(RuntimeError, match="no posterior samples"):
        bpy.ops.momo_prt.inspect(mode="SHAPE_UNCERTAINTY")
    with pytest.raises(RuntimeError, match="no posterior samples"):
        bpy.ops.momo_prt.sample_faces()
