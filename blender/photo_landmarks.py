"""Landmarks on the photo, edited in Blender's camera view as named empties.

Why the camera view: it is where the fit is looked at — the photo is the fit camera's
background and the fitted face overlays it — so the points sit on the photo exactly where the
fit will see them, and Blender's own tools edit them: click or box select, G (or drag with the
Tweak tool) to move, X to delete, Ctrl+Z to undo; the Outliner lists them by name; they are
saved with the .blend. (The Image Editor has no named, movable points of its own and the Movie
Clip Editor's tracking markers are per frame of a clip, not named landmarks of a photo.)

Layout: an empty ``FRAME`` (in collection ``COLLECTION``) whose matrix maps photo pixels in
TLMS convention (x right, y down, pixel i at coordinate i) to a plane in front of the fit
camera, between camera and face; each landmark is an empty of that collection on the plane,
with ``momo_prt.landmark`` = its name and ``momo_prt.landmark_visible``. A point's pixel is
where the camera ray through it meets the plane (so a point moved off the plane keeps what the
camera sees). The points are not parented to the frame (no relationship lines over the
photo); ``update_frame``, called by ``view.setup_camera``, moves them with the camera so they
keep their pixels when a fit changes the camera.
"""
from __future__ import annotations

import bpy
from mathutils import Matrix
import numpy as np

from ..core.render import projection
from ..core.model.mesh_names import is_dense
from ..core.files.landmarks import TLMSLandmark
from ..core.render.params import RenderParameter
from . import faces
from .frames import camera_matrix

COLLECTION = "MoMo photo landmarks"
FRAME = "MoMo photo landmarks"
VISIBLE_DISPLAY, HIDDEN_DISPLAY = "SPHERE", "CIRCLE"
DEPTH_SHARE = 0.5          # the point plane lies at half the face's distance from the camera


def frame_matrix(params: RenderParameter) -> np.ndarray:
    """World matrix of the frame: local (x, y, z) = (pixel x, pixel y, depth in pixel units)."""
    depth = -DEPTH_SHARE * max(abs(float(params.pose.translation[2])), 1.0)    # eye z (mm), in front
    p0, px, py = projection.window_to_eye(params, [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)], depth)
    ex, ey = px - p0, py - p0
    k = float(np.linalg.norm(ex))
    E = np.eye(4)
    E[:3, 0], E[:3, 1], E[:3, 2], E[:3, 3] = ex, ey, (0.0, 0.0, -k), p0        # det > 0: x right, y down, z away
    S = np.diag([faces.MM_TO_BLENDER_UNITS] * 3 + [1.0])
    return camera_matrix(params.view) @ S @ E


def frame(scene=None):
    obj = bpy.data.objects.get(FRAME)
    return obj if obj is not None and obj.type == "EMPTY" else None


def landmark_objects(scene=None) -> list:
    """The landmark empties (objects of the collection that carry a landmark name), by name."""
    coll = bpy.data.collections.get(COLLECTION)
    if coll is None or frame(scene) is None:
        return []
    return sorted((o for o in coll.objects if o.type == "EMPTY" and o.momo_prt.landmark),
                  key=lambda o: o.momo_prt.landmark)


def read(scene=None) -> list:
    """The photo's landmarks as TLMS 2D (pixels)."""
    scene = scene or bpy.context.scene
    return [TLMSLandmark(o.momo_prt.landmark, pixel_of_world(scene, o.location), o.momo_prt.landmark_visible)
            for o in landmark_objects(scene)]


def _world(f, xy):
    M = np.array(f.matrix_world)
    return M[:3, :3] @ np.array([float(xy[0]), float(xy[1]), 0.0]) + M[:3, 3]


def _collection(scene):
    coll = bpy.data.collections.get(COLLECTION)
    if coll is None:
        coll = bpy.data.collections.new(COLLECTION)
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    return coll


def _ensure_frame(scene, params, photo_size):
    f = frame(scene)
    coll = _collection(scene)
    if f is None:
        f = bpy.data.objects.new(FRAME, None)
        f.empty_display_type = "PLAIN_AXES"
        f.empty_display_size = 0.0
        f.hide_select = True
        coll.objects.link(f)
    f["photo_size"] = [int(photo_size[0]), int(photo_size[1])]
    return f


def update_frame(scene, params: RenderParameter) -> None:
    """Keep the points over their pixels after the camera changed (no frame: nothing to do)."""
    f = frame(scene)
    if f is None:
        return
    M = frame_matrix(params)
    if np.allclose(np.array(f.matrix_world), M, rtol=0, atol=1e-12):
        return
    placed = [(o, pixel_of_world(scene, o.location)) for o in landmark_objects(scene)]
    f.matrix_world = Matrix([list(r) for r in M])
    for o, xy in placed:
        o.location = _world(f, xy)


def new_landmark(scene, name, xy, visible=True):
    f = frame(scene)
    size = max(f.get("photo_size", [512, 512]))
    k = float(np.linalg.norm(np.array(f.matrix_world)[:3, 0]))     # metres per pixel on the plane
    o = bpy.data.objects.new(name, None)
    o.location = _world(f, xy)
    dense = is_dense(name)          # the detector's mesh points: small, nameless, shown on demand
    o.empty_display_size = (0.002 if dense else 0.006) * size * k
    o.show_name = not dense and bool(getattr(scene.momo_prt, "landmark_names", True))
    o.hide_viewport = dense and not bool(getattr(scene.momo_prt, "show_mesh_points", False))
    o.show_in_front = True
    o.momo_prt.landmark = name
    o.momo_prt.landmark_visible = bool(visible)
    set_display(o)
    _collection(scene).objects.link(o)
    return o


def set_display(obj) -> None:
    obj.empty_display_type = VISIBLE_DISPLAY if obj.momo_prt.landmark_visible else HIDDEN_DISPLAY


def on_visibility_changed(pg, context):
    obj = pg.id_data
    if getattr(obj, "type", None) == "EMPTY":
        set_display(obj)


def on_names_changed(settings, context):
    for o in landmark_objects(settings.id_data):
        o.show_name = settings.landmark_names and not is_dense(o.momo_prt.landmark)


def on_mesh_points_changed(settings, context):
    for o in landmark_objects(settings.id_data):
        if is_dense(o.momo_prt.landmark):
            o.hide_viewport = not settings.show_mesh_points


def replace_all(scene, landmarks, params: RenderParameter, photo_size) -> list:
    """Make ``landmarks`` (TLMS 2D) the photo's landmarks (the previous ones are removed)."""
    f = _ensure_frame(scene, params, photo_size)
    f.matrix_world = Matrix([list(r) for r in frame_matrix(params)])
    for o in landmark_objects(scene):
        bpy.data.objects.remove(o)
    return [new_landmark(scene, lm.name, lm.point[:2], lm.visible) for lm in landmarks]


def pixel_of_world(scene, point) -> tuple:
    """The photo pixel (x, y) under a world point, seen from the fit camera (the point itself when
    it lies on the frame's plane; e.g. the 3D cursor)."""
    f = frame(scene)
    M = np.array(f.matrix_world)
    Minv = np.linalg.inv(M)
    p_l = Minv[:3, :3] @ np.asarray(point, np.float64) + Minv[:3, 3]
    if abs(p_l[2]) < 1e-9:
        return float(p_l[0]), float(p_l[1])
    cam = scene.camera if scene is not None else None
    if cam is None:
        return float(p_l[0]), float(p_l[1])
    c_l = Minv[:3, :3] @ np.array(cam.matrix_world)[:3, 3] + Minv[:3, 3]
    d_l = p_l - c_l                 # along the camera ray to the plane (local z = 0)
    t = -c_l[2] / d_l[2] if abs(d_l[2]) > 1e-12 else 0.0
    q = c_l + t * d_l
    return float(q[0]), float(q[1])


__all__ = ["COLLECTION", "FRAME", "frame", "landmark_objects", "read", "replace_all", "update_frame",
           "new_landmark", "set_display", "on_visibility_changed", "pixel_of_world", "frame_matrix"]
