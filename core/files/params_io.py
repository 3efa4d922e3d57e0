"""Render parameter files (``.rps``): scalismo-faces JSON V1–V4 in, V4 out.

Dispatch on the top-level ``"version"``: "V4.0", "V3.0", "V2.0"; missing, "",
"legacy" or "1.0" → V1; anything else is an error. Conversions:

* V2: ``camera`` merges view and camera and its principal point is in pixels
  (offset from the image centre): pp_ndc = (2·pp_x/W, 2·pp_y/H), no y flip.
* V1 ("jz" format): ``principlePoint`` in pixels as V2; ``sensorSize`` stored
  multiplied by ``near``; ``image`` = [height, width]; ``color.gamma`` is the
  contrast; SH coefficients in jz order, new[i] = old[p[i]], p = (0,2,3,1,7,5,4,6,8);
  a non-empty SH list switches the directional light off.
* V3/V2: one ``illumination`` tagged ``@type`` (SH light → directional light off;
  directional light → empty environment map) and a tagged ``renderObject``.

Errors name the file and the field; writes are atomic (compact JSON + newline).
"""
from __future__ import annotations

import json
import math

from .atomic import atomic_write_text
from .limits import MAX_MAGNITUDE
from ..errors import MomoError
from ..render.params import Camera, ColorTransform, DirectionalLight, ImageSize, MoMoInstance, ParameterError, Pose, RenderParameter, SphericalHarmonicsLight, ViewParameter

V1_SH_READ = (0, 2, 3, 1, 7, 5, 4, 6, 8)
V1_SH_WRITE = (0, 3, 1, 2, 6, 5, 7, 4, 8)


class RenderParameterFileError(MomoError):
    pass


class _Doc:
    """Field access that reports the dotted path of a missing or malformed field."""

    def __init__(self, data, path=""):
        self.data, self.path = data, path

    def _name(self, key):
        return f"{self.path}.{key}" if self.path else key

    def has(self, key):
        return isinstance(self.data, dict) and key in self.data

    def get(self, key):
        if not isinstance(self.data, dict):
            raise ParameterError(f"{self.path or 'document'}: expected a JSON object")
        if key not in self.data:
            raise ParameterError(f"{self._name(key)}: missing field")
        return self.data[key]

    def obj(self, key):
        v = self.get(key)
        if not isinstance(v, dict):
            raise ParameterError(f"{self._name(key)}: expected a JSON object")
        return _Doc(v, self._name(key))

    def num(self, key):
        v = self.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ParameterError(f"{self._name(key)}: expected a number, got {json.dumps(v)[:40]}")
        if not math.isfinite(v):
            raise ParameterError(f"{self._name(key)}: expected a finite number, got {v}")
        if abs(v) > MAX_MAGNITUDE:
            raise ParameterError(f"{self._name(key)}: {v:.3g} is beyond any render parameter (at most "
                                 f"{MAX_MAGNITUDE:.0e} in size)")
        return float(v)

    def vec(self, key, n=None):
        v = self.get(key)
        if not isinstance(v, list) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            raise ParameterError(f"{self._name(key)}: expected a list of numbers")
        if n is not None and len(v) != n:
            raise ParameterError(f"{self._name(key)}: expected {n} numbers, got {len(v)}")
        if not all(math.isfinite(x) for x in v):
            raise ParameterError(f"{self._name(key)}: contains NaN or Infinity")
        if any(abs(x) > MAX_MAGNITUDE for x in v):
            raise ParameterError(f"{self._name(key)}: holds a number beyond any render parameter (at most "
                                 f"{MAX_MAGNITUDE:.0e} in size)")
        return [float(x) for x in v]

    def rgb(self, key):
        v = self.vec(key)
        if len(v) not in (3, 4):
            raise ParameterError(f"{self._name(key)}: expected an RGB (or RGBA) colour, got {len(v)} numbers")
        return v[:3]

    def boolean(self, key):
        v = self.get(key)
        if not isinstance(v, bool):
            raise ParameterError(f"{self._name(key)}: expected true or false")
        return v

    def string(self, key):
        v = self.get(key)
        if not isinstance(v, str):
            raise ParameterError(f"{self._name(key)}: expected a string")
        return v

    def sh(self, key):
        v = self.get(key)
        if not isinstance(v, list) or not all(
                isinstance(c, list) and len(c) == 3 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                           for x in c) for c in v):
            raise ParameterError(f"{self._name(key)}: expected a list of [r, g, b] coefficients")
        for i, c in enumerate(v):
            if not all(math.isfinite(x) and abs(x) <= MAX_MAGNITUDE for x in c):
                raise ParameterError(f"{self._name(key)}[{i}]: expected finite numbers (at most "
                                     f"{MAX_MAGNITUDE:.0e} in size), got {c}")
        return [[float(x) for x in c] for c in v]


def _pose(d: _Doc):
    return Pose(d.num("scaling"), d.vec("translation", 3), d.num("roll"), d.num("yaw"), d.num("pitch"))


def _view(d: _Doc):
    return ViewParameter(d.vec("translation", 3), d.num("pitch"), d.num("yaw"), d.num("roll"))


def _dir_light(d: _Doc, shininess=None):
    return DirectionalLight(d.rgb("ambient"), d.rgb("diffuse"), d.vec("direction", 3), d.rgb("specular"),
                            d.num("shininess") if shininess is None else shininess)


def _color_transform(d: _Doc, contrast_key="colorContrast"):
    return ColorTransform(d.rgb("gain"), d.num(contrast_key), d.rgb("offset"))


def _image(d: _Doc):
    return ImageSize(d.num("width"), d.num("height"))


def _from_v4(d: _Doc):
    cam = d.obj("camera")
    momo = d.obj("momo")
    return RenderParameter(
        pose=_pose(d.obj("pose")), view=_view(d.obj("view")),
        camera=Camera(cam.num("focalLength"), cam.vec("principalPoint", 2), cam.vec("sensorSize", 2),
                      cam.num("near"), cam.num("far"), cam.boolean("orthographic")),
        environment_map=SphericalHarmonicsLight(d.obj("environmentMap").sh("coefficients")),
        directional_light=_dir_light(d.obj("directionalLight")),
        momo=MoMoInstance(momo.vec("shape"), momo.vec("color"), momo.vec("expression"), momo.string("modelURI")),
        image_size=_image(d.obj("imageSize")), color_transform=_color_transform(d.obj("colorTransform")))


def _illumination(d: _Doc):
    ill = d.obj("illumination")
    kind = ill.string("@type")
    if kind == "SphericalHarmonicsLight":
        return SphericalHarmonicsLight(ill.sh("coefficients")), DirectionalLight.off()
    if kind == "DirectionalLight":
        return SphericalHarmonicsLight.empty(), _dir_light(ill)
    raise ParameterError(f"illumination.@type: unknown illumination '{kind}'")


def _render_object(d: _Doc):
    ro = d.obj("renderObject")
    kind = ro.string("@type")
    if kind == "MoMoInstance":
        return MoMoInstance(ro.vec("shape"), ro.vec("color"), (), ro.string("modelURI"))
    if kind == "MoMoExpressInstance":
        return MoMoInstance(ro.vec("shape"), ro.vec("color"), ro.vec("expression"), ro.string("modelURI"))
    raise ParameterError(f"renderObject.@type: '{kind}' cannot be converted to render parameters")


def _from_v3(d: _Doc):
    cam = d.obj("camera")
    env, light = _illumination(d)
    return RenderParameter(
        pose=_pose(d.obj("pose")), view=_view(d.obj("view")),
        camera=Camera(cam.num("focalLength"), cam.vec("principalPoint", 2), cam.vec("sensorSize", 2),
                      cam.num("near"), cam.num("far"), cam.boolean("orthographic")),
        environment_map=env, directional_light=light, momo=_render_object(d),
        image_size=_image(d.obj("imageSize")), color_transform=_color_transform(d.obj("colorTransform")))


def _from_v2(d: _Doc):
    cam = d.obj("camera")
    size = _image(d.obj("image"))
    px, py = cam.vec("principalPoint", 2)
    env, light = _illumination(d)
    return RenderParameter(
        pose=_pose(d.obj("pose")), view=_view(cam),
        camera=Camera(cam.num("focalLength"), (2 * px / size.width, 2 * py / size.height), cam.vec("sensorSize", 2),
                      cam.num("near"), cam.num("far"), cam.boolean("orthographic")),
        environment_map=env, directional_light=light, momo=_render_object(d),
        image_size=size, color_transform=_color_transform(d.obj("color")))


def _from_v1(d: _Doc):
    cam = d.obj("camera")
    image = d.vec("image", 2)
    size = ImageSize(image[1], image[0])
    near = cam.num("near")
    sx, sy = cam.vec("sensorSize", 2)
    px, py = cam.vec("principlePoint", 2)
    mm = d.obj("morphableModel")
    old = d.sh("sphericalHarmonicsLight")
    if len(old) > 9:
        raise ParameterError(f"sphericalHarmonicsLight: V1 supports at most 9 coefficients, got {len(old)}")
    n = len(old)
    env = SphericalHarmonicsLight([old[V1_SH_READ[i]] for i in range(n)] if n else [])
    light = _dir_light(d.obj("directionalLight"), shininess=mm.num("shininess"))
    if n:
        light = DirectionalLight.off()
    return RenderParameter(
        pose=_pose(d.obj("pose")), view=_view(cam),
        camera=Camera(cam.num("focalLength"), (2 * px / size.width, 2 * py / size.height), (sx / near, sy / near),
                      near, cam.num("far"), cam.boolean("orthographic")),
        environment_map=env, directional_light=light,
        momo=MoMoInstance(mm.vec("shapeCoefficients"), mm.vec("colorCoefficients"), (), mm.string("modelURI")),
        image_size=size, color_transform=_color_transform(d.obj("color"), "gamma"))


_READERS = {"V4.0": _from_v4, "V3.0": _from_v3, "V2.0": _from_v2}


def from_json(data, source="<json>") -> RenderParameter:
    try:
        if not isinstance(data, dict):
            raise ParameterError("document: expected a JSON object")
        version = data.get("version", "")
        if version in ("", "legacy", "1.0", None):
            reader = _from_v1
        elif version in _READERS:
            reader = _READERS[version]
        else:
            raise ParameterError(f"version: unknown render parameter version '{version}' (V1–V4.0 supported)")
        p = reader(_Doc(data))
        p.camera.check_field_of_view()
        return p
    except ParameterError as e:
        raise RenderParameterFileError(f"{source}: {e}") from None


def read_rps(path) -> RenderParameter:
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except OSError as e:
        raise RenderParameterFileError(f"{path}: cannot read ({e.strerror})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise RenderParameterFileError(f"{path}: not valid JSON ({e})") from None
    except ValueError as e:             # e.g. an integer of thousands of digits (Python's limit)
        raise RenderParameterFileError(f"{path}: a number cannot be read ({str(e).split(';')[0]})") from None
    except RecursionError:
        raise RenderParameterFileError(f"{path}: JSON nested too deeply to be render parameters") from None
    return from_json(data, str(path))


def to_json(p: RenderParameter) -> dict:
    """The V4 document (field order as scalismo's writer; version last)."""
    def rgb(c):
        return [float(v) for v in c]
    return {
        "pose": {"scaling": p.pose.scaling, "translation": list(p.pose.translation), "roll": p.pose.roll,
                 "yaw": p.pose.yaw, "pitch": p.pose.pitch},
        "view": {"translation": list(p.view.translation), "pitch": p.view.pitch, "yaw": p.view.yaw,
                 "roll": p.view.roll},
        "camera": {"focalLength": p.camera.focal_length, "principalPoint": list(p.camera.principal_point),
                   "sensorSize": list(p.camera.sensor_size), "near": p.camera.near, "far": p.camera.far,
                   "orthographic": p.camera.orthographic},
        "environmentMap": {"coefficients": [list(c) for c in p.environment_map.coefficients]},
        "directionalLight": {"ambient": rgb(p.directional_light.ambient), "diffuse": rgb(p.directional_light.diffuse),
                             "specular": rgb(p.directional_light.specular),
                             "direction": list(p.directional_light.direction),
                             "shininess": p.directional_light.shininess},
        "momo": {"shape": list(p.momo.shape), "color": list(p.momo.color), "expression": list(p.momo.expression),
                 "modelURI": p.momo.model_uri},
        "imageSize": {"height": p.image_size.height, "width": p.image_size.width},
        "colorTransform": {"gain": rgb(p.color_transform.gain), "colorContrast": p.color_transform.color_contrast,
                           "offset": rgb(p.color_transform.offset)},
        "version": "V4.0",
    }


def dumps(p: RenderParameter, pretty=False) -> str:
    if pretty:
        return json.dumps(to_json(p), indent=2) + "\n"
    return json.dumps(to_json(p), separators=(",", ":")) + "\n"


def write_rps(path, p: RenderParameter) -> None:
    atomic_write_text(path, dumps(p))
