"""Blender's camera and world from render parameters agree with the core renderer."""
import dataclasses

import numpy as np
import pytest

import bpy
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

from momo_prt.blender import faces, view
from momo_prt.blender.images import read_image
from momo_prt.core.render import sh
from momo_prt.core.files.model_io import read_model
from momo_prt.core.render.params import Camera, ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight, ViewParameter
from momo_prt.core.render.renderer import MoMoRenderer


def _params(size=(160, 120), pp=(0.04, -0.06)):
    L = np.zeros((9, 3))
    L[0], L[1], L[3] = [1.0, 0.9, 0.8], [0.3, 0.3, 0.3], [-0.2, -0.1, 0.0]
    return RenderParameter.default_square().with_image_size(ImageSize(*size)).with_camera(
        Camera(7.5 * 1.2, pp, (2.0, 2.0 * size[1] / size[0]), 10, 1e6)).with_pose(
        Pose(1.0, (12, -8, -1000), roll=0.08, yaw=0.35, pitch=-0.12)).with_view(
        ViewParameter((5, 3, 20), pitch=0.02, yaw=-0.03, roll=0.01)).with_environment_map(
        SphericalHarmonicsLight(L)).with_momo(MoMoInstance((1.0, -0.5, 0.3), (0.4,)))


@pytest.fixture()
def face_and_params(synthetic_low):
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    obj = bpy.context.active_object
    p = _params()
    view.setup_view(bpy.context, p, obj)
    return obj, p, read_model(synthetic_low["face"])


def test_camera_projection_of_landmarks_matches_core(face_and_params):
    obj, p, model = face_and_params
    scene = bpy.context.scene
    W, H = p.image_size.width, p.image_size.height
    core = {lm.name: lm.point for lm in MoMoRenderer(model).render_landmarks(p)}
    pts = faces.read_points(obj.data)
    worst = 0.0
    for name, lm in model.landmarks.items():
        co = world_to_camera_view(scene, scene.camera, obj.matrix_world @ Vector(pts[lm.vertex].tolist()))
        x, y = co.x * W - 0.5, (1.0 - co.y) * H - 0.5      # Blender frame → reference window pixels
        worst = max(worst, abs(x - core[name][0]), abs(y - core[name][1]))
    assert worst < 0.5, worst
    assert worst < 1e-3   # in fact the same to rounding


def _render_mask(path, engine="BLENDER_WORKBENCH"):
    scene = bpy.context.scene
    scene.render.engine = engine
    scene.render.film_transparent = True
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    if engine == "BLENDER_WORKBENCH":
        scene.display.render_aa = "OFF"
        scene.display.shading.light = "FLAT"
        scene.display.shading.color_type = "SINGLE"
    else:
        scene.cycles.samples = 1
        scene.cycles.pixel_filter_type = "BOX"
        scene.cycles.filter_width = 0.01
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return read_image(path)[..., 3] > 0.5


@pytest.mark.parametrize("engine", ["BLENDER_WORKBENCH", "CYCLES"])
def test_render_covers_the_core_mask(face_and_params, tmp_path, engine):
    obj, p, model = face_and_params
    mask = _render_mask(tmp_path / "mask.png", engine)
    core = MoMoRenderer(model).render_mask(p)
    iou = (mask & core).sum() / (mask | core).sum()
    assert mask.shape == core.shape
    assert iou >= 0.97, iou


def test_environment_image_is_the_sh_radiance():
    L = np.random.default_rng(3).normal(0, 1, (9, 3))
    img = view.environment_pixels(L, 64, 32)
    # pixel (row j from the bottom, column i) ↔ Blender direction ↔ reference direction Rxᵀ d
    j, i = 5, 40
    u, v = (i + 0.5) / 64, (j + 0.5) / 32
    phi, lat = (0.5 - u) * 2 * np.pi, (v - 0.5) * np.pi
    d_b = np.array([np.cos(lat) * np.cos(phi), np.cos(lat) * np.sin(phi), np.sin(lat)])
    d_ref = np.array([d_b[0], d_b[2], -d_b[1]])       # Blender +z up = reference +y; Blender −y = reference +z
    np.testing.assert_allclose(img[j, i, :3], np.pi * sh.basis(d_ref, 9) @ L, rtol=1e-5, atol=1e-5)


def test_setup_view_operator_from_rps(synthetic_low, tmp_path):
    from momo_prt.core.files.params_io import write_rps
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    obj = bpy.context.active_object
    p = _params()
    write_rps(tmp_path / "p.rps", p)
    assert bpy.ops.momo_prt.setup_view(filepath=str(tmp_path / "p.rps")) == {"FINISHED"}
    scene = bpy.context.scene
    assert scene.camera.name == view.CAMERA_NAME
    assert (scene.render.resolution_x, scene.render.resolution_y) == (160, 120)
    assert scene.camera.data.lens == pytest.approx(9.0)
    assert scene.world.name == view.WORLD_NAME
    assert obj.momo_prt.shape[0].value == pytest.approx(1.0)
    np.testing.assert_allclose(np.array(obj.matrix_world), view.face_matrix(p.pose), atol=1e-6)
    # the parameters of a fit of another model (its manifest's fingerprint): refused, nothing changes
    import json
    fit = tmp_path / "other_fit"
    fit.mkdir()
    write_rps(fit / "fit.rps", p.with_momo(p.momo.copy_with(shape=(3.0,))))
    (fit / "manifest.json").write_text(json.dumps({"complete": True, "model_fingerprint": "0" * 64,
                                                   "inputs": {"model": "/elsewhere/other.h5"}, "files": {}}))
    with pytest.raises(RuntimeError, match=r"fit.rps: this fit is of /elsewhere/other.h5, not of .*face.h5"):
        bpy.ops.momo_prt.setup_view(filepath=str(fit / "fit.rps"))
    assert obj.momo_prt.shape[0].value == pytest.approx(1.0)


class _Settings:
    """Records every attribute write (Blender sends a notifier, i.e. redraws, for each)."""

    def __init__(self, **values):
        object.__setattr__(self, "writes", [])
        for k, v in values.items():
            object.__setattr__(self, k, v)

    def __setattr__(self, name, value):
        self.writes.append(name)
        object.__setattr__(self, name, value)


def test_set_if_changed_writes_only_changes_at_blenders_precision():
    s = _Settings(lens=float(np.float32(50.123456789)), kind="PERSP", size=160)
    view.set_if_changed(s, "lens", 50.123456789)       # the same single-precision value
    view.set_if_changed(s, "kind", "PERSP")
    view.set_if_changed(s, "size", 160)
    assert s.writes == []
    view.set_if_changed(s, "lens", 50.2)
    view.set_if_changed(s, "kind", "ORTHO")
    view.set_if_changed(s, "size", 161)
    assert s.writes == ["lens", "kind", "size"] and (s.kind, s.size) == ("ORTHO", 161)


def test_setup_camera_again_changes_only_what_differs(face_and_params):
    obj, p, _ = face_and_params
    scene = bpy.context.scene
    cam = view.setup_camera(scene, p)
    before = (cam.data.lens, cam.data.shift_x, scene.render.resolution_x, tuple(map(tuple, cam.matrix_world)))
    view.setup_camera(scene, p)
    assert (cam.data.lens, cam.data.shift_x, scene.render.resolution_x, tuple(map(tuple, cam.matrix_world))) == before
    view.setup_camera(scene, p.with_camera(dataclasses.replace(p.camera, focal_length=p.camera.focal_length * 1.1,
                                                             principal_point=(0.0, 0.0))))
    assert cam.data.lens == pytest.approx(p.camera.focal_length * 1.1, rel=1e-6)
    assert cam.data.shift_x != before[1]
    view.setup_camera(scene, p)
    assert (cam.data.lens, cam.data.shift_x, scene.render.resolution_x, tuple(map(tuple, cam.matrix_world))) == before
