"""The offline landmark detector: the numpy TFLite runner against LiteRT and brute force, and
the detected landmarks against hand-placed ones, mirrored and rotated photos, renders of the
built-in face (with known landmarks) and a photo without a face.

Needs the model files in face_models/ (``./run test`` fetches them; outside it the tests skip
with that reason) and the astronaut photo (taken from the scikit-image wheel at run time).
"""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from momo_prt.core.files import landmarks as lmio
from momo_prt.core.detection import bfm_names, crops, detector, models, tflite

KEY_NAMES = ["right.eye.corner_outer", "left.eye.corner_outer", "right.lips.corner", "left.lips.corner",
             "center.nose.tip", "center.chin.tip"]


@pytest.fixture(scope="module")
def face_models(require):
    require(models.unavailable_reason() is None, str(models.unavailable_reason()))
    return models.load()


@pytest.fixture(scope="module")
def astronaut(repo):
    from PIL import Image
    import fetch_astronaut
    fetch_astronaut.fetch(os.path.join(repo, ".cache", "data"))
    img = np.asarray(Image.open(os.path.join(repo, ".cache", "data", "astronaut.png")).convert("RGB"))
    ref = {l.name: np.array(l.point) for l in lmio.read_tlms(os.path.join(repo, "data", "astronaut.tlms"), 2)}
    return img, ref


def _points(face):
    return {l.name: np.array([l.x, l.y]) for l in face.landmarks}


# ---------------------------------------------------------------- the numpy TFLite runner

def _conv_brute(x, f, b, stride, same):
    n, h, w, cin = x.shape
    cout, kh, kw, _ = f.shape
    if same:
        ho, wo = -(-h // stride), -(-w // stride)
        ph = max((ho - 1) * stride + kh - h, 0)
        pw = max((wo - 1) * stride + kw - w, 0)
        x = np.pad(x, ((0, 0), (ph // 2, ph - ph // 2), (pw // 2, pw - pw // 2), (0, 0)))
    else:
        ho, wo = (h - kh) // stride + 1, (w - kw) // stride + 1
    out = np.zeros((n, ho, wo, cout))
    for i in range(ho):
        for j in range(wo):
            patch = x[:, i * stride:i * stride + kh, j * stride:j * stride + kw, :]
            out[:, i, j, :] = np.einsum("nabc,oabc->no", patch, f) + b
    return out


@pytest.mark.parametrize("k,stride,same", [(3, 1, True), (3, 2, True), (5, 2, True), (1, 2, True), (3, 1, False)])
def test_convolutions_match_a_brute_force_loop(k, stride, same):
    rng = np.random.default_rng(k * 10 + stride)
    x = rng.normal(size=(1, 9, 11, 4)).astype(np.float32)
    f = rng.normal(size=(6, k, k, 4)).astype(np.float32)
    b = rng.normal(size=6).astype(np.float32)
    mode = tflite.SAME if same else tflite.VALID
    np.testing.assert_allclose(tflite.conv2d(x, f, b, stride, stride, mode), _conv_brute(x, f, b, stride, same),
                               rtol=1e-4, atol=1e-4)
    # depthwise = a convolution whose filter is diagonal in the channels
    fd = rng.normal(size=(1, k, k, 4)).astype(np.float32)
    full = np.zeros((4, k, k, 4), np.float32)
    for c in range(4):
        full[c, :, :, c] = fd[0, :, :, c]
    np.testing.assert_allclose(tflite.depthwise_conv2d(x, fd, b[:4], stride, stride, mode, 1),
                               _conv_brute(x, full, b[:4], stride, same), rtol=1e-4, atol=1e-4)


def test_max_pool_matches_a_brute_force_loop():
    x = np.random.default_rng(1).normal(size=(1, 7, 8, 3)).astype(np.float32)
    got = tflite.max_pool2d(x, 2, 2, 2, 2, tflite.SAME)
    assert got.shape == (1, 4, 4, 3)
    for i in range(4):
        for j in range(4):
            np.testing.assert_array_equal(got[0, i, j], x[0, 2 * i:2 * i + 2, 2 * j:2 * j + 2].max(axis=(0, 1)))


def test_a_file_that_is_no_model_gets_a_one_line_error(tmp_path):
    bad = tmp_path / "m.tflite"
    bad.write_bytes(b"\x00" * 64)
    with pytest.raises(tflite.TFLiteModelError, match=r"m\.tflite: not a TFLite model"):
        tflite.TFLiteModel.from_file(bad)


def test_numpy_runner_matches_litert_on_all_three_models(face_models, astronaut, require):
    try:
        from ai_edge_litert.interpreter import Interpreter
    except ImportError:
        Interpreter = None
    require(Interpreter is not None, "ai-edge-litert (the reference TFLite runtime) is not installed")
    folder = models.models_dir()
    rgb = crops.as_rgb(astronaut[0])
    for model, name in zip(face_models[:3], (models.DETECTOR, models.MESH, models.IRIS)):
        shape = model.input_shape()
        rect = crops.Rect(225, 127, 140, 140, 0.2)       # a real face crop, and noise
        real = crops.warp(rgb, rect.crop_to_image(shape[2], shape[1]), shape[2], shape[1])[None]
        noise = np.random.default_rng(0).uniform(-1, 1, shape).astype(np.float32)
        ref = Interpreter(model_path=os.path.join(folder, name))
        ref.allocate_tensors()
        for x in (real, noise):
            ours = model.run(x)
            ref.set_tensor(ref.get_input_details()[0]["index"], x)
            ref.invoke()
            for d in ref.get_output_details():
                want = ref.get_tensor(d["index"])
                scale = max(1.0, float(np.abs(want).max()))
                assert np.abs(ours[d["name"]] - want).max() <= 2e-5 * scale, (name, d["name"])


# ---------------------------------------------------------------- detection on photos

def test_astronaut_landmarks_within_3_px_of_the_hand_placed_ones(face_models, astronaut):
    img, ref = astronaut
    face = detector.detect(img)
    got = _points(face)
    errors = {n: float(np.linalg.norm(got[n] - ref[n])) for n in KEY_NAMES}
    assert max(errors.values()) <= 3.0, errors
    assert face.presence > 0.9 and face.score > 0.5
    assert all(l.visible for l in face.landmarks)        # a frontal face: everything is visible
    assert len(face.landmarks) == len(bfm_names.MESH_TO_BFM)


def test_a_mirrored_photo_gives_swapped_names_at_mirrored_positions(face_models, astronaut):
    img, _ = astronaut
    w = img.shape[1]
    a = _points(detector.detect(img))
    b = _points(detector.detect(img[:, ::-1]))
    errors = {}
    for name, p in b.items():
        q = a[bfm_names.mirrored(name)]
        errors[name] = float(np.linalg.norm(p - (w - 1 - q[0], q[1])))   # pixel i ↔ pixel W-1-i
    assert max(errors[n] for n in KEY_NAMES) <= 3.0, errors
    assert np.median(list(errors.values())) <= 2.0, errors
    # the subject's left stays on the image's right: the names follow the face, not the pixels
    assert b["left.eye.corner_outer"][0] > b["right.eye.corner_outer"][0]


def test_a_rotated_photo_gives_rotated_points(face_models, astronaut):
    from PIL import Image
    img, _ = astronaut
    a = _points(detector.detect(img))
    h, w = img.shape[:2]
    for degrees in (20, -20):
        rotated = np.asarray(Image.fromarray(img).rotate(degrees, resample=Image.BICUBIC))   # counter-clockwise
        b = _points(detector.detect(rotated))
        t = np.radians(degrees)
        errors = {}
        for name in KEY_NAMES:
            x, y = a[name] + 0.5 - (w / 2, h / 2)           # continuous coordinates about the centre
            want = np.array([x * np.cos(t) + y * np.sin(t), -x * np.sin(t) + y * np.cos(t)]) + (w / 2, h / 2) - 0.5
            errors[name] = float(np.linalg.norm(b[name] - want))
        assert max(errors.values()) <= 3.0, (degrees, errors)


def test_input_kinds_give_the_same_landmarks(face_models, astronaut):
    img, _ = astronaut
    ref = _points(detector.detect(img))
    grey = (img.astype(np.float64) @ [0.299, 0.587, 0.114]).astype(np.uint8)
    rgba = np.concatenate([img, np.full(img.shape[:2] + (1,), 255, np.uint8)], axis=2)
    sixteen = img.astype(np.uint16) * 257
    as_float = img / 255.0
    for kind, x, tol in (("grey", grey, 3.0), ("rgba", rgba, 1e-6), ("16-bit", sixteen, 1e-6), ("float", as_float, 1e-6)):
        got = _points(detector.detect(x))
        err = max(float(np.linalg.norm(got[n] - ref[n])) for n in KEY_NAMES)
        assert err <= tol, (kind, err)


def test_noise_has_no_face(face_models):
    noise = np.random.default_rng(0).integers(0, 256, (300, 300, 3), dtype=np.uint8)
    assert detector.detect_all(noise) == []
    with pytest.raises(detector.NoFaceFound, match=r"^noise\.png: no face found$"):
        detector.detect(noise, source="noise.png")


def test_several_faces_largest_first_and_by_index(face_models, astronaut):
    from PIL import Image
    img, _ = astronaut
    face = Image.fromarray(img).crop((130, 40, 320, 230))          # 190 px around the face
    canvas = Image.new("RGB", (640, 320), (90, 90, 90))
    canvas.paste(face, (20, 60))
    canvas.paste(face.resize((285, 285)), (330, 15))                # 1.5× larger, on the right
    faces = detector.detect_all(np.asarray(canvas))
    assert len(faces) == 2
    assert faces[0].size > faces[1].size and faces[0].box[0] > 300 > faces[1].box[2]
    assert detector.detect(np.asarray(canvas), face=1).box == faces[1].box
    with pytest.raises(detector.NoFaceFound, match="face 2 asked for, but 2 found"):
        detector.detect(np.asarray(canvas), face=2)


def test_only_the_names_asked_for(face_models, astronaut):
    face = detector.detect(astronaut[0], names={"center.nose.tip", "left.lips.corner", "center.front.trichion"})
    assert [l.name for l in face.landmarks] == ["center.nose.tip", "left.lips.corner"]


def test_a_small_face_in_a_large_photo_is_found(face_models, astronaut):
    from PIL import Image
    img, ref = astronaut
    canvas = Image.new("RGB", (2400, 1600), (120, 110, 100))
    canvas.paste(Image.fromarray(img), (1500, 900))                 # a 90-px face in 2400×1600
    face = detector.detect(np.asarray(canvas))
    got = _points(face)
    err = max(float(np.linalg.norm(got[n] - ref[n] - (1500, 900))) for n in KEY_NAMES)
    assert err <= 3.0


# ---------------------------------------------------------------- renders of the built-in face

@pytest.fixture(scope="module")
def built_in(fake_ao):
    from momo_prt.core.render.renderer import MoMoRenderer
    from momo_prt.core.synthetic import synthesize
    return MoMoRenderer(synthesize("medium", 0, fake_ao).face)


def _render(renderer, yaw, size=256):
    from momo_prt.core.render.params import ImageSize, Pose, RenderParameter, SphericalHarmonicsLight
    L = np.zeros((9, 3))
    L[0], L[1], L[3] = [1.0, 0.9, 0.8], [0.3, 0.25, 0.2], [-0.2, -0.2, -0.1]
    p = RenderParameter.default_square().with_image_size(ImageSize(size, size)).with_pose(
        Pose(1.0, (0, 0, -900), yaw=yaw, pitch=0.0)).with_environment_map(SphericalHarmonicsLight(L))
    img = renderer.render(p)
    img[img[..., 3] == 0, :3] = [0.35, 0.4, 0.45]
    truth = {l.name: l for l in renderer.render_landmarks(p, occlusion=True)}
    return img[..., :3], truth


def test_renders_of_the_built_in_face_against_its_projected_landmarks(face_models, built_in, tmp_path):
    """A detector trained on photos, on renders of the synthetic head (256², face ≈ 150 px wide).
    Per-name errors are printed (pytest -s) and kept in tmp_path/render_errors.json."""
    report = {}
    for yaw in (0.0, 0.35):
        img, truth = _render(built_in, yaw)
        face = detector.detect(img)
        errors = {l.name: float(np.hypot(l.x - truth[l.name].point[0], l.y - truth[l.name].point[1]))
                  for l in face.landmarks if l.name in truth and truth[l.name].visible and l.visible}
        report[yaw] = errors
        assert len(errors) >= 25
        assert np.median(list(errors.values())) <= 6.0, errors
        assert np.percentile(list(errors.values()), 90) <= 11.0, errors
    (tmp_path / "render_errors.json").write_text(json.dumps(report, indent=1))
    print("\ndetected vs projected landmarks of the built-in face (px at 256²):")
    for name in sorted(report[0.0]):
        print(f"  {name:40s} yaw 0: {report[0.0][name]:5.1f}   yaw 0.35: {report[0.35].get(name, float('nan')):5.1f}")


def test_the_far_side_of_a_turned_head_is_marked_not_visible(face_models, built_in):
    img, _ = _render(built_in, 0.8)                 # 46°: the subject's left side turns away
    face = detector.detect(img)
    vis = {l.name: l for l in face.landmarks}
    assert not vis["left.eye.corner_outer"].visible and not vis["left.nose.wing.outer"].visible
    near = [n for n in vis if n.startswith("right.")]
    assert all(vis[n].visible for n in near), [n for n in near if not vis[n].visible]
    assert vis["left.eye.corner_outer"].confidence < 0.2 < vis["right.eye.corner_outer"].confidence


def test_unavailable_models_say_why(monkeypatch, tmp_path):
    monkeypatch.setenv("MOMO_PRT_FACE_MODELS", str(tmp_path))
    reason = models.unavailable_reason()
    assert reason.startswith("landmark detection unavailable: ") and "face_landmark.tflite" in reason
    with pytest.raises(models.DetectorUnavailable):
        models.load()


def test_the_documented_mapping_table_is_the_code_s(repo):
    import re
    text = (repo / "docs" / "method.md").read_text()
    rows = dict(re.findall(r"^\| `([a-z_.]+)` \| (\d+|iris model[^|]*) \|$", text, re.M))
    want = {n: ("iris" if i == bfm_names.PUPIL else str(i)) for n, i in bfm_names.MESH_TO_BFM.items()}
    got = {n: ("iris" if v.startswith("iris") else v) for n, v in rows.items()}
    assert got == want
