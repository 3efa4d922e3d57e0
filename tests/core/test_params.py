"""Render parameters: defaults, image-size semantics, .rps V1–V4 reading, V4 writing."""
import json

import numpy as np
import pytest

from momo_prt.core.render.params import Camera, ColorTransform, DirectionalLight, ImageSize, MoMoInstance, ParameterError, Pose, RenderParameter, SphericalHarmonicsLight, ViewParameter
from momo_prt.core.files.params_io import RenderParameterFileError, dumps, from_json, read_rps, to_json, write_rps

TARGET = RenderParameter(
    pose=Pose(1.0, (0, 0, -1000), roll=0.125, yaw=-0.125, pitch=0.25),
    view=ViewParameter((10, 20, 2000), pitch=0.75, yaw=1.5, roll=-0.125),
    camera=Camera(50, (2 / 360, -4 / 240), (36, 24), 1, 1e5, False),
    environment_map=SphericalHarmonicsLight([[.5, .25, .125], [.125, .25, .5], [.25, .5, .125], [.5, .125, .25]]),
    directional_light=DirectionalLight((0, 0, 0), (0, 0, 0), (0, 0, 1), (0, 0, 0), 10),
    momo=MoMoInstance((-1, .5, -.25), (1, 0, .5), (), "modelPath1"),
    image_size=ImageSize(720, 480),
    color_transform=ColorTransform((1, .5, .25), 1.0, (.25, .125, .75)))


def _close(a: RenderParameter, b: RenderParameter):
    ja, jb = to_json(a), to_json(b)
    flat = lambda d: np.concatenate([np.ravel(np.asarray(v, float)) for k, v in sorted(_leaves(d))])  # noqa: E731
    assert sorted(k for k, _ in _leaves(ja)) == sorted(k for k, _ in _leaves(jb))
    assert ja["momo"]["modelURI"] == jb["momo"]["modelURI"]
    np.testing.assert_allclose(flat(ja), flat(jb), rtol=1e-12, atol=1e-15)


def _leaves(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _leaves(v, prefix + k + ".")
        elif k not in ("version", "modelURI"):
            yield prefix + k, v


@pytest.mark.parametrize("version", [1, 2, 3, 4])
def test_reference_files_decode_to_the_target(scalismo_data, version):
    _close(read_rps(scalismo_data / f"renderParametersV{version}.rps"), TARGET)


def test_write_is_v4_and_round_trips(tmp_path):
    path = tmp_path / "p.rps"
    write_rps(path, TARGET)
    text = path.read_text()
    assert text.endswith("\n") and text.count("\n") == 1
    assert json.loads(text)["version"] == "V4.0"
    assert read_rps(path) == TARGET
    assert from_json(json.loads(dumps(TARGET, pretty=True))) == TARGET


def test_defaults():
    sq = RenderParameter.default_square()
    assert len(sq.environment_map.coefficients) == 9
    np.testing.assert_allclose(sq.environment_map.array[[0, 2], 0], [0.9027032, 0.1954410], atol=1e-7)
    assert not sq.environment_map.array[[1, 3, 4, 5, 6, 7, 8]].any()
    assert sq.camera.focal_length / sq.camera.sensor_size[0] * 512 == 1920
    assert sq.pose.translation == (0, 0, -1000) and sq.image_size == ImageSize(512, 512)
    assert len(RenderParameter.default().environment_map.coefficients) == 9


def test_image_size_semantics():
    sq = RenderParameter.default_square()
    assert sq.with_image_size(ImageSize(100, 50)).camera == sq.camera
    f = sq.fit_to_image_size(640, 480)
    assert f.image_size == ImageSize(640, 480) and f.camera.sensor_size == pytest.approx((2.6666667, 2.0))
    g = sq.fit_to_image_size(300, 400)
    assert g.camera.sensor_size == pytest.approx((2.0, 2.6666667))
    assert sq.for_image_size(1024, 512).camera.sensor_size == pytest.approx((4.0, 2.0))


def test_immutable_with_updates():
    sq = RenderParameter.default_square()
    moved = sq.with_pose(sq.pose.with_translation((1, 2, -900)))
    assert sq.pose.translation == (0, 0, -1000) and moved.pose.translation == (1, 2, -900)
    with pytest.raises(Exception):
        sq.pose.yaw = 1.0
    m = MoMoInstance((1, 2, 3), (4,)).with_number_of_coefficients(2, 3, 1)
    assert m.shape == (1, 2) and m.color == (4, 0, 0) and m.expression == (0,)


@pytest.mark.parametrize("mutate,field", [
    (lambda d: d["pose"].pop("yaw"), "pose.yaw: missing field"),
    (lambda d: d.__setitem__("version", "V9.0"), "version: unknown render parameter version 'V9.0'"),
    (lambda d: d["camera"].__setitem__("sensorSize", [36]), "camera.sensorSize: expected 2 numbers"),
    (lambda d: d["environmentMap"].__setitem__("coefficients", [[1, 2, 3], [1, 2, 3]]), "not a square number"),
    (lambda d: d["imageSize"].__setitem__("width", 0), "imageSize.width: must be in 1…16384"),
    (lambda d: d["imageSize"].__setitem__("height", 20000), "imageSize.height: must be in 1…16384"),
    (lambda d: d["momo"].__setitem__("shape", [1, "x"]), "momo.shape: expected a list of numbers"),
    (lambda d: d["camera"].__setitem__("focalLength", -1), "camera.focalLength: must be > 0"),
    (lambda d: d["camera"].__setitem__("near", 1e9), "camera.near/far"),
])
def test_bad_rps_names_the_field(tmp_path, mutate, field):
    d = to_json(TARGET)
    mutate(d)
    p = tmp_path / "bad.rps"
    p.write_text(json.dumps(d))
    with pytest.raises(RenderParameterFileError) as e:
        read_rps(p)
    assert str(e.value).startswith(str(p)) and field in str(e.value), str(e.value)


def test_nan_parameters_are_rejected():
    with pytest.raises(ParameterError, match="pose.translation: contains NaN"):
        Pose(translation=(0, float("nan"), 0))
    with pytest.raises(ParameterError, match="environmentMap.coefficients: contains NaN"):
        SphericalHarmonicsLight([[float("inf"), 0, 0]])
    text = '{"version": "V4.0", "pose": {"scaling": NaN}}'
    with pytest.raises(RenderParameterFileError):
        from_json(json.loads(text))


def test_not_json(tmp_path):
    p = tmp_path / "x.rps"
    p.write_text("{nope")
    with pytest.raises(RenderParameterFileError, match="not valid JSON"):
        read_rps(p)
