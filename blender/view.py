"""Camera, face transform and SH world in Blender from render parameters.

Frames and the camera shift: :mod:`.frames`.

World: an equirectangular float image (Non-Color) of the radiance E(ω) = π·Σ Lᵢ Yᵢ(ω)
(so that a Cycles/EEVEE diffuse BSDF, which integrates E·max(0, n·ω)/π, gives the
reference's albedo · Σ kₗ Yᵢ(n) Lᵢ), in Blender's lat-long layout: u = 0.5 −
atan2(y, x)/2π, v = 0.5 + asin(z)/π, pixel row 0 at the bottom (z = −1).
"""
from __future__ import annotations

import math

import bpy
from mathutils import Matrix
import numpy as np

from ..core.files.image_header import check_image_file
from ..core.render import sh
from ..core.render.params import RenderParameter
from . import coefficients, faces, photo_landmarks
from .compat import node_tree
from .frames import WORLD_ROTATION, camera_matrix, camera_shift, face_matrix

CAMERA_NAME = "MoMo camera"
WORLD_NAME = "MoMo SH light"
ENV_IMAGE_NAME = "MoMo SH environment"


def environment_pixels(coefficients, width=256, height=128) -> np.ndarray:
    """RGBA float32 (height, width, 4), row 0 = bottom: E = π Σ Lᵢ Yᵢ(direction)."""
    L = np.asarray(coefficients, np.float64).reshape(-1, 3)
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    phi = (0.5 - u) * 2 * math.pi                    # atan2(y, x)
    lat = (v - 0.5) * math.pi                        # asin(z)
    LAT, PHI = np.meshgrid(lat, phi, indexing="ij")
    d_blender = np.stack([np.cos(LAT) * np.cos(PHI), np.cos(LAT) * np.sin(PHI), np.sin(LAT)], -1)
    d_ref = d_blender @ WORLD_ROTATION                          # Rxᵀ d: Blender → reference world
    n = min(len(L), sh.n_coefficients(sh.MAX_BANDS))
    E = math.pi * (sh.basis(d_ref.reshape(-1, 3), n) @ L[:n]) if n else np.zeros((width * height, 3))
    out = np.ones((height, width, 4), np.float32)
    out[..., :3] = E.reshape(height, width, 3)
    return out


def _environment_image(coefficients, width=256, height=128, pack=True):
    img = bpy.data.images.get(ENV_IMAGE_NAME)
    if img is not None and (img.size[0] != width or img.size[1] != height or not img.is_float):
        bpy.data.images.remove(img)
        img = None
    if img is None:
        img = bpy.data.images.new(ENV_IMAGE_NAME, width, height, alpha=False, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"      # first: changing it later regenerates the pixels
    img.pixels.foreach_set(environment_pixels(coefficients, width, height).ravel())
    if pack:                                        # generated pixels are only saved when packed
        img.pack()
    else:
        img.update()
    return img


def setup_world(scene, environment_map, pack=True):
    """World emitting the SH light (the estimated environment) for Cycles/EEVEE.
    ``pack=False`` for live updates (cheaper; pack once at the end)."""
    world = bpy.data.worlds.get(WORLD_NAME) or bpy.data.worlds.new(WORLD_NAME)
    nodes, links = node_tree(world, clear=True)
    out = nodes.new("ShaderNodeOutputWorld")
    bg = nodes.new("ShaderNodeBackground")
    env = nodes.new("ShaderNodeTexEnvironment")
    env.image = _environment_image(environment_map.array if not environment_map.is_empty else np.zeros((1, 3)),
                                   pack=pack)
    env.interpolation = "Linear"
    env.location, bg.location, out.location = (-400, 0), (-150, 0), (100, 0)
    links.new(env.outputs["Color"], bg.inputs["Color"])
    links.new(bg.outputs["Background"], out.inputs["Surface"])
    try:   # negative lobes need the world sampled through the BSDF only (Blender 3.4 needs it)
        world.cycles.sampling_method = "NONE"
    except AttributeError:
        pass
    scene.world = world
    return world


def setup_camera(scene, params: RenderParameter, name=CAMERA_NAME):
    """The camera (and the scene's render size) for ``params``. Writes only what changed: each
    write to a camera or render setting makes Blender redraw the editors that show it (properties,
    outliner, timeline, headers), which during a live fit costs more than the 3D view itself."""
    cam_obj = bpy.data.objects.get(name)
    if cam_obj is None or cam_obj.type != "CAMERA":
        cam_obj = bpy.data.objects.new(name, bpy.data.cameras.new(name))
        scene.collection.objects.link(cam_obj)
    cam, render = cam_obj.data, scene.render
    W, H = params.image_size.width, params.image_size.height
    c = params.camera
    # non-square pixels when the sensor aspect differs from the image aspect
    pixel_aspect = (c.sensor_size[1] / H) / (c.sensor_size[0] / W)
    aspect = (1.0, 1.0)
    if abs(pixel_aspect - 1.0) > 1e-9:
        aspect = (1.0, pixel_aspect) if pixel_aspect > 1 else (1.0 / pixel_aspect, 1.0)
    settings = _lens_settings(cam, params) + [
        (render, "pixel_aspect_x", aspect[0]), (render, "pixel_aspect_y", aspect[1]),
        (render, "resolution_x", W), (render, "resolution_y", H), (render, "resolution_percentage", 100)]
    for owner, attr, value in settings:
        set_if_changed(owner, attr, value)
    M = _matrix(camera_matrix(params.view))
    if cam_obj.matrix_world != M:
        cam_obj.matrix_world = M
    if scene.camera != cam_obj:
        scene.camera = cam_obj
    photo_landmarks.update_frame(scene, params)      # the photo's landmarks keep their pixels
    return cam_obj


def _lens_settings(cam, params: RenderParameter):
    """(owner, attribute, value) of a camera's lens, sensor, shift and clipping for ``params``."""
    c = params.camera
    settings = [(cam, "sensor_fit", "HORIZONTAL"), (cam, "sensor_width", c.sensor_size[0]),
                (cam, "sensor_height", c.sensor_size[1])]
    if c.orthographic:
        settings += [(cam, "type", "ORTHO"),
                     (cam, "ortho_scale", faces.MM_TO_BLENDER_UNITS * c.near * c.sensor_size[0] / c.focal_length)]
    else:
        settings += [(cam, "type", "PERSP"), (cam, "lens_unit", "MILLIMETERS"), (cam, "lens", c.focal_length)]
    shift_x, shift_y = camera_shift(params)
    return settings + [(cam, "shift_x", shift_x), (cam, "shift_y", shift_y),
                       (cam, "clip_start", faces.MM_TO_BLENDER_UNITS * c.near),
                       (cam, "clip_end", faces.MM_TO_BLENDER_UNITS * c.far)]


def photo_camera(scene, params: RenderParameter, face_params: RenderParameter, image_path, name):
    """A camera (created if missing) that sees the face — placed by ``face_params``' pose — as
    the photo of ``params`` does, with that photo behind it; the scene's camera and render size
    stay as they are (a joint fit: one face, a camera per photo). Its world matrix is
    F_face · F_photo⁻¹ · C_photo (F: the face's placement for a pose, C: the camera's for a view)."""
    cam_obj = bpy.data.objects.get(name)
    if cam_obj is None or cam_obj.type != "CAMERA":
        cam_obj = bpy.data.objects.new(name, bpy.data.cameras.new(name))
        scene.collection.objects.link(cam_obj)
    for owner, attr, value in _lens_settings(cam_obj.data, params):
        set_if_changed(owner, attr, value)
    M = face_matrix(face_params.pose) @ np.linalg.inv(face_matrix(params.pose)) @ camera_matrix(params.view)
    cam_obj.matrix_world = _matrix(M)
    check_image_file(image_path)
    img = bpy.data.images.get(name)
    if img is None or bpy.path.abspath(img.filepath) != image_path:
        if img is not None:
            bpy.data.images.remove(img)
        img = bpy.data.images.load(image_path, check_existing=False)
        img.name = name
    cam = cam_obj.data
    cam.show_background_images = True
    bg = cam.background_images[0] if len(cam.background_images) else cam.background_images.new()
    bg.image, bg.alpha, bg.display_depth = img, 1.0, "BACK"
    return cam_obj


def set_if_changed(owner, attr, value):
    """``owner.attr = value`` unless it already holds that value (floats compared as Blender
    stores them, in single precision)."""
    current = getattr(owner, attr)
    if isinstance(current, float):
        if current == float(np.float32(value)):
            return
    elif current == value:
        return
    setattr(owner, attr, value)


def place_face(obj, params: RenderParameter):
    obj.matrix_world = _matrix(face_matrix(params.pose))


def setup_view(context, params: RenderParameter, face=None):
    """Camera, render size, SH world and (if given) the face's pose and coefficients."""
    scene = context.scene
    cam = setup_camera(scene, params)
    setup_world(scene, params.environment_map)
    if face is not None:
        place_face(face, params)
        p = face.momo_prt
        coefficients.set_coefficients(face, _fit(params.momo.shape, len(p.shape)), _fit(params.momo.color, len(p.color)),
                               _fit(params.momo.expression, len(p.expression)))
    return cam


def _fit(values, n):
    v = list(values)[:n]
    return np.array(v + [0.0] * (n - len(v)))


def _matrix(m):
    return Matrix([list(map(float, row)) for row in m])


def suspend_viewport_antialiasing(context):
    """Turn the viewport's anti-aliasing (a user preference) off; returns the function that
    puts it back. The preferences' unsaved-changes flag is kept as it was both times, so an
    auto-save of the preferences never stores the temporary value."""
    prefs = context.preferences
    old = prefs.system.viewport_aa
    if old == "OFF":
        return lambda: None
    dirty = prefs.is_dirty
    prefs.system.viewport_aa = "OFF"
    prefs.is_dirty = dirty

    def restore():
        was = prefs.is_dirty
        prefs.system.viewport_aa = old
        prefs.is_dirty = was
    return restore


# 3D-view overlays a live fit does not need (what each costs per redraw: docs/results.md)
LIVE_VIEW_OVERLAYS = ("show_outline_selected",    # the selected face's outline: a full-view pass
                      "show_text")                # the text info in the view's corner


def suspend_live_view_overlays(context):
    """Turn :data:`LIVE_VIEW_OVERLAYS` off in the 3D views of every open window; returns the
    function that turns back on those it turned off (a view closed meanwhile is skipped, one the
    user switched on again by hand is left as it is). The photo behind the camera, the landmarks
    and the navigation gizmos stay."""
    changed = {}
    for win in context.window_manager.windows:
        for area in win.screen.areas:
            for space in area.spaces:
                if space.type != "VIEW_3D":
                    continue
                on = [name for name in LIVE_VIEW_OVERLAYS if getattr(space.overlay, name)]
                for name in on:
                    setattr(space.overlay, name, False)
                if on:
                    changed[space.as_pointer()] = on

    def restore():
        wm = bpy.context.window_manager
        for win in (wm.windows if wm is not None else ()):
            for area in win.screen.areas:
                for space in area.spaces:      # only views that still exist: matched by address
                    for name in changed.pop(space.as_pointer(), ()) if space.type == "VIEW_3D" else ():
                        setattr(space.overlay, name, True)
    return restore


def suspend_for_live_view(context):
    """Fast Live View: the viewport's anti-aliasing and the overlays a live fit does not need off
    (see :func:`suspend_viewport_antialiasing`, :func:`suspend_live_view_overlays`); returns the
    function that puts both back."""
    restores = [suspend_viewport_antialiasing(context), suspend_live_view_overlays(context)]

    def restore():
        for r in restores:
            r()
    return restore


def show_background_image(context, img, over: bool = False) -> None:
    """``img`` (an image datablock) as the camera "MoMo camera"'s background image instead of the
    photo; ``over``: drawn in front of the scene, half transparent (e.g. the fit's segmentation,
    seen over the face it fitted), else behind it, opaque, as the photo is."""
    cam = bpy.data.objects.get(CAMERA_NAME)
    if cam is None or cam.type != "CAMERA":
        return
    cam.data.show_background_images = True
    bg = cam.data.background_images[0] if len(cam.data.background_images) else cam.data.background_images.new()
    bg.image = img
    bg.display_depth = "FRONT" if over else "BACK"
    bg.alpha = 0.6 if over else 1.0


def set_camera_background(context, image_path, image_name):
    """The photo behind the camera "MoMo camera" (created if missing; the scene's camera); returns
    the image."""
    img = bpy.data.images.get(image_name)
    if img is None or bpy.path.abspath(img.filepath) != image_path:
        if img is not None:
            bpy.data.images.remove(img)
        check_image_file(image_path)
        img = bpy.data.images.load(image_path, check_existing=False)
        img.name = image_name
    cam = bpy.data.objects.get(CAMERA_NAME)
    if cam is None:
        cam = bpy.data.objects.new(CAMERA_NAME, bpy.data.cameras.new(CAMERA_NAME))
        context.scene.collection.objects.link(cam)
    cam.data.show_background_images = True
    bg = cam.data.background_images[0] if len(cam.data.background_images) else cam.data.background_images.new()
    bg.image = img
    bg.alpha = 1.0
    bg.display_depth = "BACK"
    context.scene.camera = cam
    return img
