"""Landmarks on the photo in Blender (bpy wheel): Detect, Load/Write TLMS, Add, Toggle Visible,
points that stay over their pixels when the camera changes, fits from the scene's landmarks,
a 4000×3000 photo fitted on its crop, and ``cli.py landmarks detect`` on image files of every kind."""
from __future__ import annotations

import json
import os

import bpy
import numpy as np
import pytest

from momo_prt.blender import photo_landmarks, view
from momo_prt.core.files import landmarks as lmio
from momo_prt.core.detection import detector, models
from momo_prt.core.render.params import RenderParameter
from momo_prt.core.files.params_io import from_json


@pytest.fixture(scope="module")
def photo(repo, require):
    require(models.unavailable_reason() is None, str(models.unavailable_reason()))
    import fetch_astronaut
    fetch_astronaut.fetch(os.path.join(repo, ".cache", "data"))
    return os.path.join(repo, ".cache", "data", "astronaut.png")


def _project(obj, scene):
    """Blender's own projection of an empty into the camera frame, as TLMS pixels."""
    from bpy_extras.object_utils import world_to_camera_view
    bpy.context.view_layer.update()          # parents' matrices into the children's
    W, H = scene.render.resolution_x, scene.render.resolution_y
    co = world_to_camera_view(scene, scene.camera, obj.matrix_world.translation)
    return np.array([co.x * W - 0.5, (1 - co.y) * H - 0.5])


def test_detect_places_named_points_over_their_pixels(photo):
    scene = bpy.context.scene
    scene.momo_prt.fit_image = photo
    assert bpy.ops.momo_prt.detect_landmarks() == {"FINISHED"}
    placed = photo_landmarks.read(scene)
    from momo_prt.blender.images import read_image
    want = [l for l in detector.detect(read_image(photo)).tlms() if not l.name.startswith("mediapipe.")]
    assert [l.name for l in placed] == sorted(l.name for l in want)     # no face: the named points only
    got = {l.name: np.array(l.point) for l in placed}
    for lm in want:
        np.testing.assert_allclose(got[lm.name], lm.point, atol=1e-4)
    assert scene.camera.data.background_images[0].image is not None
    assert (scene.render.resolution_x, scene.render.resolution_y) == (512, 512)
    for obj in photo_landmarks.landmark_objects(scene):      # Blender's projection puts each on its pixel
        np.testing.assert_allclose(_project(obj, scene), got[obj.momo_prt.landmark], atol=1e-3)
    # another camera (focal length, principal point): the points follow, their pixels stay
    p = RenderParameter.default_square().fit_to_image_size(512, 512)
    p = p.with_camera(p.camera.copy_with(focal_length=35.0, principal_point=(0.1, -0.05)))
    view.setup_camera(scene, p)
    for obj in photo_landmarks.landmark_objects(scene):
        np.testing.assert_allclose(_project(obj, scene), got[obj.momo_prt.landmark], atol=1e-3)
    # (float32 object locations: pixels survive to ~1e-5 px)
    now = {l.name: l.point for l in photo_landmarks.read(scene)}
    for l in placed:
        np.testing.assert_allclose(now[l.name], l.point, atol=1e-3)


def test_write_load_add_and_toggle(photo, tmp_path):
    scene = bpy.context.scene
    scene.momo_prt.fit_image = photo
    bpy.ops.momo_prt.detect_landmarks()
    nose = next(o for o in photo_landmarks.landmark_objects(scene) if o.momo_prt.landmark == "center.nose.tip")
    before = {l.name: l.point for l in photo_landmarks.read(scene)}["center.nose.tip"]
    frame = photo_landmarks.frame(scene)
    nose.location += frame.matrix_world.col[0].xyz * 7.25          # what dragging it 7.25 px to the right does
    out = tmp_path / "moved.tlms"
    assert bpy.ops.momo_prt.write_landmarks(filepath=str(out)) == {"FINISHED"}
    written = {l.name: l for l in lmio.read_tlms(out, 2)}
    assert written["center.nose.tip"].point == pytest.approx((before[0] + 7.25, before[1]), abs=1e-4)
    # toggle: not visible in the file and drawn differently
    for o in bpy.context.selected_objects:
        o.select_set(False)
    nose.select_set(True)
    assert bpy.ops.momo_prt.toggle_landmark_visibility() == {"FINISHED"}
    assert nose.empty_display_type == photo_landmarks.HIDDEN_DISPLAY
    bpy.ops.momo_prt.write_landmarks(filepath=str(out))
    assert not {l.name: l for l in lmio.read_tlms(out, 2)}["center.nose.tip"].visible
    # load replaces the points with the file's
    small = tmp_path / "two.tlms"
    small.write_text("center.nose.tip 1 200.5 120.25\ncenter.chin.tip 0 210 170\n")
    assert bpy.ops.momo_prt.load_landmarks(filepath=str(small)) == {"FINISHED"}
    lms = {l.name: l for l in photo_landmarks.read(scene)}
    assert set(lms) == {"center.nose.tip", "center.chin.tip"} and not lms["center.chin.tip"].visible
    assert lms["center.nose.tip"].point == pytest.approx((200.5, 120.25))
    # add: under the 3D cursor
    frame = photo_landmarks.frame(scene)
    from mathutils import Vector
    scene.cursor.location = frame.matrix_world @ Vector((300.0, 140.0, 0.0))
    assert bpy.ops.momo_prt.add_landmark(name="left.eye.corner_outer") == {"FINISHED"}
    added = {l.name: l for l in photo_landmarks.read(scene)}["left.eye.corner_outer"]
    assert added.point == pytest.approx((300.0, 140.0), abs=1e-3)


def test_bad_inputs_are_one_line_errors(photo, tmp_path):
    scene = bpy.context.scene
    with pytest.raises(RuntimeError, match="choose the photo first"):
        bpy.ops.momo_prt.detect_landmarks()
    noise = tmp_path / "noise.png"
    from momo_prt.blender.images import write_png
    write_png(noise, np.random.default_rng(0).uniform(0, 1, (200, 200, 3)))
    with pytest.raises(RuntimeError, match="noise.png: no face found"):
        bpy.ops.momo_prt.detect_landmarks(filepath=str(noise))
    assert photo_landmarks.read(scene) == []
    with pytest.raises(RuntimeError, match="no landmarks on the photo"):
        bpy.ops.momo_prt.write_landmarks(filepath=str(tmp_path / "x.tlms"))
    assert not (tmp_path / "x.tlms").exists()


def test_fit_uses_the_scene_landmarks_and_lists_unknown_names(photo, synthetic_low):
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    face = bpy.context.active_object
    scene = bpy.context.scene
    scene.momo_prt.fit_image = photo
    scene.momo_prt.fit_shape_components, scene.momo_prt.fit_color_components = 8, 8
    bpy.ops.momo_prt.detect_landmarks()
    extra = photo_landmarks.new_landmark(scene, "not.a.model.landmark", (10.0, 10.0))
    bpy.context.view_layer.objects.active = extra       # editing a point: Fit still fits the scene's face
    assert bpy.ops.momo_prt.fit(iterations=100) == {"FINISHED"}
    inputs = json.loads(face.momo_prt.fit_inputs)
    assert isinstance(inputs["landmarks"], list) and len(inputs["landmarks"]) == 34
    assert face.momo_prt.fit_landmark_error < 6.0
    assert "not.a.model.landmark" in {n for n, _, _ in inputs["landmarks"]}
    from momo_prt.operators.landmark_ops import not_in_model
    assert not_in_model(bpy.context, [n for n, _, _ in inputs["landmarks"]]) == ["not.a.model.landmark"]


@pytest.mark.slow
def test_a_4000x3000_photo_is_fitted_on_a_crop_and_overlays_the_whole_photo(photo, synthetic_low, tmp_path, cli):
    """The astronaut up-scaled into a 4000×3000 photo: the fit runs at 256², fit.rps is for the
    whole photo, and the fitted landmarks land on the photo's (error × 1/scale)."""
    from PIL import Image
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.files.params_io import read_rps
    from momo_prt.core.render.renderer import MoMoRenderer
    big = Image.new("RGB", (4000, 3000), (40, 40, 40))
    big.paste(Image.open(photo).convert("RGB").resize((2900, 2900), Image.BICUBIC), (800, 40))
    path = tmp_path / "big.png"
    big.save(path)
    lms = tmp_path / "big.tlms"
    r = cli("landmarks", "detect", path, "--out", lms, "--model", synthetic_low["face"])
    assert r.returncode == 0, r.stderr
    out = tmp_path / "fit"
    r = cli("fit", synthetic_low["face"], "--image", path, "--landmarks", lms, "--out", out, "--iterations", "200",
            "--landmark-iterations", "500", "--shape-components", "8", "--color-components", "8",
            "--mode-finder-iterations", "5")
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    crop = summary["crop"]
    assert (crop["width"], crop["height"], crop["photo_width"], crop["photo_height"]) == (256, 256, 4000, 3000)
    fitted = read_rps(out / "fit.rps")
    assert (fitted.image_size.width, fitted.image_size.height) == (4000, 3000)
    model = read_model(synthetic_low["face"]).truncate(8, 8)
    renderer = MoMoRenderer(model)
    target = {l.name: np.array(l.point) for l in lmio.read_tlms(lms, 2)}
    projected = {l.name: np.array(l.point) for l in renderer.render_landmarks(fitted)}
    err = np.mean([np.linalg.norm(projected[n] - target[n]) for n in target if n in projected])
    assert err == pytest.approx(summary["landmark_error_px"] / crop["scale"], rel=1e-3)
    assert err < 25.0                         # photo pixels (≈ 2 px in the 256² crop)
    # rendered at full size, the face covers the photo's face: its landmarks' box
    img = renderer.render(fitted)
    mask = img[..., 3] > 0.5
    pts = np.array(list(target.values()))
    inside = mask[pts[:, 1].astype(int), pts[:, 0].astype(int)]
    assert inside.mean() > 0.9
    ys, xs = np.nonzero(mask)
    assert pts[:, 0].min() > xs.min() and pts[:, 0].max() < xs.max()


def test_in_blender_the_fit_of_a_large_photo_sets_the_full_size_camera(photo, synthetic_low, tmp_path):
    from PIL import Image
    big = Image.new("RGB", (2000, 1500), (40, 40, 40))
    big.paste(Image.open(photo).convert("RGB").resize((1400, 1400), Image.BICUBIC), (300, 50))
    path = tmp_path / "big.jpg"
    big.save(path, quality=92)
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    face = bpy.context.active_object
    scene = bpy.context.scene
    scene.momo_prt.fit_image = str(path)
    scene.momo_prt.fit_shape_components, scene.momo_prt.fit_color_components = 8, 8
    bpy.ops.momo_prt.detect_landmarks()
    detected = {l.name: l.point for l in photo_landmarks.read(scene)}
    bpy.context.view_layer.objects.active = face
    assert bpy.ops.momo_prt.fit(iterations=100, mode_finder_iterations=5) == {"FINISHED"}
    fitted = from_json(json.loads(face.momo_prt.fit_rps))
    assert (fitted.image_size.width, fitted.image_size.height) == (2000, 1500)
    assert (scene.render.resolution_x, scene.render.resolution_y) == (2000, 1500)
    pixels = {l.name: l.point for l in photo_landmarks.read(scene)}
    for n, p in detected.items():              # the fit moved the camera, not the points
        np.testing.assert_allclose(pixels[n], p, atol=1e-3)
    for obj in photo_landmarks.landmark_objects(scene):      # still over their pixels with the fitted camera
        np.testing.assert_allclose(_project(obj, scene), pixels[obj.momo_prt.landmark], atol=1e-2)


# ---------------------------------------------------------------- cli.py landmarks detect

def test_cli_detect_reads_every_kind_of_image(photo, tmp_path, cli, synthetic_low):
    from PIL import Image
    im = Image.open(photo)
    ref = None
    kinds = {"rgb.png": im.convert("RGB"), "grey.png": im.convert("L"), "rgba.png": im.convert("RGBA"),
             "photo.jpg": im.convert("RGB")}
    for name, img in kinds.items():
        img.save(tmp_path / name, quality=95) if name.endswith(".jpg") else img.save(tmp_path / name)
    a = np.asarray(im.convert("RGB")).astype(np.uint16) * 257
    import zlib, struct                                             # a 16-bit RGB PNG by hand
    raw = b"".join(b"\x00" + row.astype(">u2").tobytes() for row in a)
    chunk = lambda k, d: struct.pack(">I", len(d)) + k + d + struct.pack(">I", zlib.crc32(k + d) & 0xFFFFFFFF)
    (tmp_path / "deep.png").write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 512, 512, 16, 2, 0, 0, 0))
                                        + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))
    for name in ["rgb.png", "grey.png", "rgba.png", "photo.jpg", "deep.png"]:
        out = tmp_path / (name + ".tlms")
        r = cli("landmarks", "detect", tmp_path / name, "--out", out, "--model", synthetic_low["face"])
        assert r.returncode == 0, (name, r.stderr)
        info = json.loads(r.stdout.strip().splitlines()[-1])     # (bpy 5.3 may log a line before it)
        assert info["faces"] == 1 and info["landmarks"] >= 25
        got = {l.name: np.array(l.point) for l in lmio.read_tlms(out, 2)}
        if ref is None:
            ref = got
        err = max(np.linalg.norm(got[n] - ref[n]) for n in ref)
        assert err <= (3.0 if name in ("grey.png", "photo.jpg") else 0.05), (name, err)


def test_cli_detect_without_a_face_exits_1_with_one_line(tmp_path, cli):
    from PIL import Image
    Image.fromarray(np.random.default_rng(0).integers(0, 256, (240, 320, 3), dtype=np.uint8)).save(tmp_path / "n.png")
    r = cli("landmarks", "detect", tmp_path / "n.png", "--out", tmp_path / "n.tlms")
    assert r.returncode == 1
    assert r.stderr.strip().splitlines()[-1] == f"error: {tmp_path / 'n.png'}: no face found"
    assert not (tmp_path / "n.tlms").exists()


def test_the_points_are_saved_with_the_blend(photo, tmp_path):
    scene = bpy.context.scene
    scene.momo_prt.fit_image = photo
    bpy.ops.momo_prt.detect_landmarks()
    nose = next(o for o in photo_landmarks.landmark_objects(scene) if o.momo_prt.landmark == "center.nose.tip")
    nose.momo_prt.landmark_visible = False
    before = [(l.name, l.point, l.visible) for l in photo_landmarks.read(scene)]
    path = tmp_path / "photo.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert photo_landmarks.read(bpy.context.scene) == []
    bpy.ops.wm.open_mainfile(filepath=str(path))
    after = [(l.name, l.point, l.visible) for l in photo_landmarks.read(bpy.context.scene)]
    assert [(n, v) for n, _, v in after] == [(n, v) for n, _, v in before]
    for (_, p, _), (_, q, _) in zip(before, after):
        np.testing.assert_allclose(p, q, atol=1e-6)


def test_names_can_be_hidden(photo):
    scene = bpy.context.scene
    scene.momo_prt.fit_image = photo
    bpy.ops.momo_prt.detect_landmarks()
    assert all(o.show_name for o in photo_landmarks.landmark_objects(scene))
    scene.momo_prt.landmark_names = False
    assert not any(o.show_name for o in photo_landmarks.landmark_objects(scene))
    photo_landmarks.new_landmark(scene, "center.front.trichion", (220.0, 40.0))
    assert not any(o.show_name for o in photo_landmarks.landmark_objects(scene))


def test_loading_points_keeps_one_image_of_the_photo(photo, tmp_path):
    bpy.context.scene.momo_prt.fit_image = photo
    f = tmp_path / "one.tlms"
    f.write_text("center.nose.tip 1 200 120\n")
    bpy.ops.momo_prt.load_landmarks(filepath=str(f))
    bpy.ops.momo_prt.load_landmarks(filepath=str(f))
    bpy.ops.momo_prt.detect_landmarks()
    same = [i for i in bpy.data.images if bpy.path.abspath(i.filepath) == photo]
    assert len(same) == 1, [i.name for i in same]


@pytest.mark.slow
def test_fit_detects_the_landmarks_of_photos_given_without(photo, synthetic_low, cli, tmp_path):
    """--detect-landmarks: each photo without --landmarks gets the detector's; one photo (the
    single fit) and two (the astronaut and her mirror image, jointly); without the flag one line."""
    from PIL import Image
    Image.open(photo).convert("RGB").transpose(Image.FLIP_LEFT_RIGHT).save(tmp_path / "mirror.png")
    common = ["--iterations", "5", "--landmark-iterations", "10", "--shape-components", "5", "--color-components",
              "5", "--no-mode-finder"]
    r = cli("fit", synthetic_low["face"], "--image", photo, "--detect-landmarks", "--out", tmp_path / "one", *common)
    assert r.returncode == 0 and "photo 1 (" in r.stderr and "landmarks detected" in r.stderr, r.stderr
    r = cli("fit", synthetic_low["face"], "--image", photo, "--image", tmp_path / "mirror.png", "--detect-landmarks",
            "--out", tmp_path / "two", *common)
    assert r.returncode == 0 and r.stderr.count("landmarks detected") == 2, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1])["photos"] == 2
    r = cli("fit", synthetic_low["face"], "--image", photo, "--out", tmp_path / "none", *common)
    assert r.returncode == 1 and r.stderr.strip().splitlines()[-1].endswith(
        "no --landmarks (give its TLMS file, or --detect-landmarks)"), r.stderr


def test_the_face_mesh_points_are_placed_small_and_hidden_shown_on_demand_and_fitted(photo, synthetic_low, tmp_path):
    """A model with its dense correspondence: Detect places the named points as before and the
    face-mesh points as small, nameless empties hidden until *Mesh Points* shows them; the fit takes
    both (as ``cli.py fit --detect-landmarks`` does); the face object gets no vertex group per
    mesh point."""
    from momo_prt.core.detection import correspondence
    from momo_prt.core.model.mesh_names import is_dense
    from momo_prt.core.files.model_io import read_model, write_model
    model = read_model(synthetic_low["face"])
    path = tmp_path / "dense.h5"
    write_model(correspondence.with_dense_landmarks(model, correspondence.build(model, detector.mesh_and_facing)), path)
    bpy.ops.momo_prt.import_model(filepath=str(path))
    face = bpy.context.active_object
    assert not [g for g in face.vertex_groups if "mediapipe." in g.name] and len(face.vertex_groups) >= 30
    scene = bpy.context.scene
    scene.momo_prt.fit_image = photo
    scene.momo_prt.fit_shape_components, scene.momo_prt.fit_color_components = 8, 8
    assert bpy.ops.momo_prt.detect_landmarks() == {"FINISHED"}
    objs = photo_landmarks.landmark_objects(scene)
    dense = [o for o in objs if is_dense(o.momo_prt.landmark)]
    named = [o for o in objs if not is_dense(o.momo_prt.landmark)]
    assert len(dense) > 350 and len(named) >= 30
    assert all(o.hide_viewport and not o.show_name for o in dense)
    assert not any(o.hide_viewport for o in named) and all(o.show_name for o in named)
    assert max(o.empty_display_size for o in dense) < min(o.empty_display_size for o in named)
    scene.momo_prt.show_mesh_points = True
    assert not any(o.hide_viewport for o in dense)
    scene.momo_prt.landmark_names = False
    scene.momo_prt.landmark_names = True
    assert not any(o.show_name for o in dense)
    assert bpy.ops.momo_prt.fit(iterations=50, landmark_iterations=50) == {"FINISHED"}
    inputs = json.loads(face.momo_prt.fit_inputs)
    assert sum(is_dense(n) for n, _, _ in inputs["landmarks"]) == len(dense)
