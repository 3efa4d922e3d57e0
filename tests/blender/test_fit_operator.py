"""bpy.ops.momo_prt.fit on the active face (execute path)."""
import json

import bpy
import numpy as np
import pytest

from momo_prt.blender import faces
from momo_prt.blender.images import write_png
from momo_prt.core.files.landmarks import write_tlms
from momo_prt.core.files.model_io import read_model
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.files.params_io import from_json
from momo_prt.core.render.renderer import MoMoRenderer


@pytest.fixture()
def target(synthetic_low, tmp_path):
    model = read_model(synthetic_low["face"])
    L = np.zeros((9, 3))
    L[0], L[1] = [1.0, 0.9, 0.8], [0.3, 0.25, 0.2]
    truth = RenderParameter.default_square().with_image_size(ImageSize(128, 128)).with_pose(
        Pose(1.0, (15, -10, -1000), yaw=0.3)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance(tuple(np.random.default_rng(0).normal(0, 1, 8))))
    r = MoMoRenderer(model.truncate(8, 8))
    img = r.render(truth)
    img[..., 3] = 1.0
    write_png(tmp_path / "t.png", img)
    write_tlms(tmp_path / "t.tlms", r.render_landmarks(truth))
    return tmp_path / "t.png", tmp_path / "t.tlms", truth


def test_fit_operator_updates_face_camera_world_and_stores_the_result(synthetic_low, target):
    img, lms, truth = target
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    obj = bpy.context.active_object
    s = bpy.context.scene.momo_prt
    s.fit_shape_components, s.fit_color_components = 8, 8
    assert bpy.ops.momo_prt.fit(image=str(img), landmarks=str(lms), iterations=300) == {"FINISHED"}
    p = obj.momo_prt
    fitted = from_json(json.loads(p.fit_rps))
    assert p.fit_iterations == 300 and p.fit_landmark_error < 3.0 and p.fit_image_error < 0.1
    assert p.fit_image_temperature >= 1.0          # the fit's own (FitResult.image_temperature); 0 only when cancelled
    assert abs(fitted.pose.yaw - truth.pose.yaw) < 0.15
    assert [c.value for c in p.shape][:8] == pytest.approx(list(fitted.momo.shape), abs=1e-6)
    model = read_model(synthetic_low["face"])
    np.testing.assert_allclose(faces.read_points(obj.data), model.shape_points(fitted.momo.shape), atol=1e-3)
    scene = bpy.context.scene
    assert scene.camera is not None and scene.camera.data.show_background_images
    assert scene.camera.data.background_images[0].image.name.startswith("MoMo fit target")
    assert scene.world.name == "MoMo SH light"
    assert not bpy.context.window_manager.momo_prt.is_running


def test_fit_operator_errors(synthetic_low, target, tmp_path):
    img, lms, _ = target
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    with pytest.raises(RuntimeError, match="target image"):
        bpy.ops.momo_prt.fit()
    with pytest.raises(RuntimeError, match="transfer model"):
        bpy.ops.momo_prt.fit(image=str(img), landmarks=str(lms), use_prt=True, iterations=5)
    (tmp_path / "few.tlms").write_text("center.nose.tip 1 3 3\n")
    with pytest.raises(RuntimeError, match="at least 4"):
        bpy.ops.momo_prt.fit(image=str(img), landmarks=str(tmp_path / "few.tlms"), iterations=5)
    assert not bpy.context.window_manager.momo_prt.is_running


def test_inspect_modes_landmarks_exports_and_reopen(synthetic_low, target, tmp_path):
    from momo_prt.blender.images import read_image
    from momo_prt.core.files.params_io import read_rps
    img, lms, truth = target
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    obj = bpy.context.active_object
    s = bpy.context.scene.momo_prt
    s.fit_shape_components, s.fit_color_components = 8, 8
    s.fit_landmarks = str(lms)
    bpy.ops.momo_prt.fit(image=str(img), landmarks=str(lms), iterations=200)
    vals = {}
    for mode in ("SHADING", "FULL", "DIFFERENCE", "ALBEDO"):
        assert bpy.ops.momo_prt.inspect(mode=mode) == {"FINISHED"}
        me = obj.data
        attr = me.color_attributes.active_color
        buf = np.empty(len(attr.data) * 4, np.float32)
        attr.data.foreach_get("color", buf)
        vals[mode] = buf.reshape(-1, 4)[:, :3].copy()
    np.testing.assert_allclose(vals["ALBEDO"], faces.read_colors(obj.data))
    alb = vals["ALBEDO"]
    np.testing.assert_allclose(vals["FULL"], alb * vals["SHADING"], atol=1e-5)
    assert obj.active_material.name == faces.MATERIAL_NAME
    with pytest.raises(RuntimeError, match="transfer model"):
        bpy.ops.momo_prt.inspect(mode="SHADOWING")
    assert bpy.ops.momo_prt.show_landmarks() == {"FINISHED"}
    coll = bpy.data.collections["MoMo landmarks"]
    n = len(coll.objects) // 2
    assert n >= 20
    # each target/fitted pair nearly coincides after a good fit (metres; 1 px ≈ 0.5 mm here)
    d = [ (coll.objects[f"fitted: {o.name[8:]}"].location - o.location).length for o in coll.objects
          if o.name.startswith("target: ")]
    assert np.median(d) < 0.003
    bpy.ops.momo_prt.export_rps(filepath=str(tmp_path / "fit.rps"))
    assert read_rps(tmp_path / "fit.rps").momo.shape == from_json(json.loads(obj.momo_prt.fit_rps)).momo.shape
    bpy.ops.momo_prt.export_albedo(filepath=str(tmp_path / "albedo.png"))
    assert read_image(tmp_path / "albedo.png")[..., 3].sum() > 1000
    blend = tmp_path / "fitted.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    obj = bpy.data.objects["face"]
    bpy.context.view_layer.objects.active = obj
    assert obj.momo_prt.fit_rps and bpy.context.scene.camera.name == "MoMo camera"
    assert bpy.ops.momo_prt.inspect(mode="FULL") == {"FINISHED"}


def test_a_joint_fit_of_three_photos_gives_one_face_and_a_camera_per_photo(synthetic_low, tmp_path):
    """The Fit panel's photo and two More Photos (other yaws and sizes): one face (the shared
    identity), a camera per photo with its photo behind it that sees the face as the photo does,
    and Show Photo switching the scene's camera, pose and light to another photo."""
    from momo_prt.blender import frames
    model = read_model(synthetic_low["face"])
    r = MoMoRenderer(model.truncate(8, 8))
    truth = RenderParameter.default_square().with_momo(MoMoInstance(tuple(np.random.default_rng(3).normal(0, 1, 8))))
    paths = []
    for k, (yaw, size) in enumerate(((0.0, (128, 128)), (-0.5, (144, 112)), (0.5, (112, 144)))):
        p = truth.fit_to_image_size(*size).with_pose(Pose(1.0, (0, 0, -1000), yaw=yaw))
        img = r.render(p)
        img[..., 3] = 1.0
        write_png(tmp_path / f"p{k}.png", img)
        write_tlms(tmp_path / f"p{k}.tlms", [lm for lm in r.render_landmarks(p, occlusion=True) if lm.visible])
        paths.append((str(tmp_path / f"p{k}.png"), str(tmp_path / f"p{k}.tlms")))
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    obj = bpy.context.active_object
    s = bpy.context.scene.momo_prt
    s.fit_shape_components, s.fit_color_components = 8, 8
    assert s.fit_mode_finder == "AUTO"          # on with the image evidence and for several photos (FitOptions.resolved)
    s.fit_mode_finder_iterations = 3
    s.fit_samples, s.fit_sample_every, s.fit_sample_burn_in = 4, 2, 10
    for image, lms in paths[1:]:
        assert bpy.ops.momo_prt.photo_add() == {"FINISHED"}
        s.fit_photos[-1].image, s.fit_photos[-1].landmarks = image, lms
    assert bpy.ops.momo_prt.fit(image=paths[0][0], landmarks=paths[0][1], iterations=20,
                                landmark_iterations=50) == {"FINISHED"}
    photos = json.loads(obj.momo_prt.fit_photos)
    fits = [from_json(json.loads(ph["rps"])) for ph in photos]
    assert [ph["image"] for ph in photos] == [im for im, _ in paths]
    assert len({f.momo.shape for f in fits}) == 1 and fits[1].pose.yaw < 0 < fits[2].pose.yaw
    assert [(f.image_size.width, f.image_size.height) for f in fits] == [(128, 128), (144, 112), (112, 144)]
    np.testing.assert_allclose(faces.read_points(obj.data), model.shape_points(fits[0].momo.shape), atol=1e-3)
    assert len(json.loads(obj.momo_prt.fit_samples)) == 4 and "shape_std" in obj.data.attributes   # joint posterior
    # each photo's camera sees the face (placed by photo 1) as its photo does: camera⁻¹ · face the same
    face_world = np.array(obj.matrix_world)
    for k, f in enumerate(fits):
        cam = bpy.data.objects[f"MoMo camera · photo {k + 1}"]
        assert cam.data.background_images[0].image.filepath.endswith(f"p{k}.png")
        seen = np.linalg.inv(np.array(cam.matrix_world)) @ face_world
        want = np.linalg.inv(frames.camera_matrix(f.view)) @ frames.face_matrix(f.pose)
        np.testing.assert_allclose(seen, want, atol=1e-5)
    assert bpy.ops.momo_prt.show_photo(photo=3) == {"FINISHED"}
    scene = bpy.context.scene
    assert (scene.render.resolution_x, scene.render.resolution_y) == (112, 144) and s.fit_show_photo == 3
    np.testing.assert_allclose(np.array(obj.matrix_world), frames.face_matrix(fits[2].pose), atol=1e-6)
    assert scene.camera.data.background_images[0].image.filepath.endswith("p2.png")
    assert bpy.ops.momo_prt.photo_remove(index=0) == {"FINISHED"} and len(s.fit_photos) == 1


def test_edit_on_photo_swaps_a_listed_photo_with_the_panels_and_keeps_both_landmark_sets(synthetic_low, tmp_path):
    """Edit on Photo: the listed photo becomes the panel's photo with its TLMS landmarks placed on it;
    the panel's photo and its placed landmarks take its place in the list (kept as placed, used by
    the joint fit); a point moved there survives the swap back."""
    from momo_prt.blender import photo_landmarks
    from momo_prt.core.fitting.problem.inputs import FitInputs
    from momo_prt.operators import fit_ops
    model = read_model(synthetic_low["face"])
    r = MoMoRenderer(model.truncate(8, 8))
    paths, truths = [], []
    for k, (yaw, size) in enumerate(((0.0, (128, 128)), (-0.5, (144, 112)))):
        p = RenderParameter.default_square().fit_to_image_size(*size).with_pose(Pose(1.0, (0, 0, -1000), yaw=yaw))
        img = r.render(p)
        img[..., 3] = 1.0
        write_png(tmp_path / f"p{k}.png", img)
        lms = [lm for lm in r.render_landmarks(p, occlusion=True) if lm.visible]
        write_tlms(tmp_path / f"p{k}.tlms", lms)
        paths.append((str(tmp_path / f"p{k}.png"), str(tmp_path / f"p{k}.tlms")))
        truths.append({lm.name: lm.point[:2] for lm in lms})
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    s = bpy.context.scene.momo_prt
    s.fit_image = paths[0][0]
    assert bpy.ops.momo_prt.load_landmarks(filepath=paths[0][1]) == {"FINISHED"}
    assert bpy.ops.momo_prt.photo_add() == {"FINISHED"}
    s.fit_photos[0].image, s.fit_photos[0].landmarks = paths[1]

    def placed():
        return {lm.name: lm.point for lm in photo_landmarks.read(bpy.context.scene)}

    def near(a, b):
        return a.keys() == b.keys() and all(np.allclose(a[n], b[n], atol=1e-3) for n in a)
    assert near(placed(), truths[0])
    assert bpy.ops.momo_prt.photo_edit(index=0) == {"FINISHED"}
    ph = s.fit_photos[0]
    assert s.fit_image == paths[1][0] and s.fit_landmarks == "" and near(placed(), truths[1])
    assert ph.image == paths[0][0] and ph.landmarks == ""
    assert near({n: tuple(p) for n, p, _ in json.loads(ph.points)}, truths[0])
    # the joint fit takes the listed photo's placed points
    inputs = FitInputs(synthetic_low["face"], paths[1][0], paths[1][1], fit_ops.fit_options_of(s, "fit_"))
    setup = fit_ops.fit_setup(inputs)
    (other, other_setup), = fit_ops._other_photos(s, inputs, setup)
    assert other.image == paths[0][0] and near({lm.name: lm.point[:2] for lm in other.read_landmarks()}, truths[0])
    # a point moved on this photo survives the swap back
    moved = [lm if lm.name != "center.nose.tip" else type(lm)(lm.name, (lm.point[0] + 3.0, lm.point[1]), lm.visible)
             for lm in photo_landmarks.read(bpy.context.scene)]
    photo_landmarks.replace_all(bpy.context.scene, moved, *_shown(paths[1][0]))
    assert bpy.ops.momo_prt.photo_edit(index=0) == {"FINISHED"}
    assert s.fit_image == paths[0][0] and near(placed(), truths[0]) and ph.image == paths[1][0]
    back = {n: tuple(p) for n, p, _ in json.loads(ph.points)}
    assert np.isclose(back["center.nose.tip"][0], truths[1]["center.nose.tip"][0] + 3.0, atol=1e-3)
    ph.landmarks = paths[1][1]          # choosing a TLMS file replaces the placed points
    assert ph.points == ""
    s.fit_photos.add()
    with pytest.raises(RuntimeError, match="photo 3: choose its image first"):          # nothing changes
        bpy.ops.momo_prt.photo_edit(index=1)
    assert s.fit_image == paths[0][0] and near(placed(), truths[0])


def _shown(path):
    """(parameters, size) of the photo at ``path`` as the panel shows it."""
    from momo_prt.operators.landmark_ops import show_photo
    return show_photo(bpy.context, path)


@pytest.mark.slow
def test_a_fit_with_the_segmentation_shows_it_behind_the_camera(synthetic_low, target, tmp_path):
    """Dark glasses on the photo, the fit with Occlusion Segmentation: the face records the share
    called non-face, the segmentation image (the photo tinted where not face, the photo's size)
    is packed, and Show Segmentation swaps it with the photo behind the camera and back."""
    from momo_prt.blender.images import read_image
    from momo_prt.core.experiments.occluders import dark_glasses
    from momo_prt.core.files.landmarks import read_tlms
    img, lms, truth = target
    photo = read_image(img)
    painted = dark_glasses(photo, {lm.name: lm.point[:2] for lm in read_tlms(lms, 2)})
    write_png(tmp_path / "glasses.png", painted)
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    obj = bpy.context.active_object
    s = bpy.context.scene.momo_prt
    s.fit_shape_components, s.fit_color_components = 8, 8
    assert obj.momo_prt.fit_occluded == -1.0
    s.fit_segmentation = True
    assert bpy.ops.momo_prt.fit(image=str(tmp_path / "glasses.png"), landmarks=str(lms), iterations=200) == {"FINISHED"}
    assert 0.0 < obj.momo_prt.fit_occluded < 0.5
    seg = bpy.data.images["MoMo segmentation"]
    assert tuple(seg.size) == (128, 128) and seg.packed_file is not None
    bg = bpy.context.scene.camera.data.background_images[0]
    assert bpy.ops.momo_prt.show_segmentation(show=True) == {"FINISHED"}
    assert bg.image.name == "MoMo segmentation" and s.show_segmentation and bg.display_depth == "FRONT"
    assert bpy.ops.momo_prt.show_segmentation(show=False) == {"FINISHED"}
    assert bg.image.name.startswith("MoMo fit target") and not s.show_segmentation
    assert bg.display_depth == "BACK" and bg.alpha == 1.0
    from momo_prt.operators.texture_ops import bake_textures
    _, _, _, baked = bake_textures(obj, 128)          # Bake Photo Texture leaves the glasses out
    assert baked.stats["occluded_fraction"] > 0.0
    s.fit_segmentation = False
    assert bpy.ops.momo_prt.fit(image=str(img), landmarks=str(lms), iterations=20) == {"FINISHED"}
    assert obj.momo_prt.fit_occluded == -1.0
