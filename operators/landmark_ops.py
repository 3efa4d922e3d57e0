"""The photo's landmarks: detect them, load and write TLMS files, add points and mark them
(not) visible. The points are empties over the photo in the camera view
(``blender/photo_landmarks.py``); moving and deleting them are Blender's own G and X."""
from __future__ import annotations

import json
import os

import bpy
from bpy.props import EnumProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..blender import faces, photo_landmarks, view
from ..blender.images import read_image
from ..core.detection import detector, models
from ..core.detection.bfm_names import MESH_TO_BFM
from ..core.model.mesh_names import is_dense
from ..core.errors import MomoError
from ..core.files.landmarks import TLMSLandmark, read_tlms, write_tlms
from ..core.files.params_io import from_json
from ..core.render.params import RenderParameter
from .common import BACKGROUND_IMAGE, active_face


def _photo_path(context, path=""):
    p = bpy.path.abspath(path or context.scene.momo_prt.fit_image)
    if not p:
        raise MomoError("choose the photo first (MoMo-PRT > Fit > Image)")
    if not os.path.isfile(p):
        raise MomoError(f"{p}: image file not found")
    return p


def photo_params(context, size) -> RenderParameter:
    """The camera the points are shown with: the active face's fit when it was of this photo's
    size, else the default camera fitted to the photo."""
    obj = active_face(context)
    if obj is not None and obj.momo_prt.fit_rps:
        p = from_json(json.loads(obj.momo_prt.fit_rps))
        if (p.image_size.width, p.image_size.height) == tuple(size):
            return p
    return RenderParameter.default_square().fit_to_image_size(*size)


def show_photo(context, path, size=None):
    """The photo behind the fit camera, the camera set up for it; returns (parameters, size);
    ``size`` None: the photo's, from the background image."""
    img = view.set_camera_background(context, path, BACKGROUND_IMAGE)
    if size is None:
        size = tuple(int(v) for v in img.size)
        if 0 in size:
            raise MomoError(f"{path}: cannot read image (unsupported or corrupt file)")
    params = photo_params(context, size)
    view.setup_camera(context.scene, params)
    for area in (context.screen.areas if context.screen else ()):
        if area.type == "VIEW_3D":
            area.spaces.active.region_3d.view_perspective = "CAMERA"
    return params, size


def model_names(context):
    """The active face's model's landmark names (None: no face, or its model file is missing)."""
    obj = active_face(context)
    if obj is None:
        return None
    try:
        return set(faces.load_model(obj.momo_prt.model_path).landmarks)
    except MomoError:
        return None


def not_in_model(context, names):
    known = model_names(context)
    return [] if known is None else sorted(set(names) - known)


class _LandmarkOp:
    @classmethod
    def poll(cls, context):
        return not context.window_manager.momo_prt.is_running


class MOMO_PRT_OT_detect_landmarks(_LandmarkOp, bpy.types.Operator):
    """Find the face in the photo and place its landmarks on it (offline: MediaPipe's face
    detector and face mesh, run by the add-on itself)"""

    bl_idname = "momo_prt.detect_landmarks"
    bl_label = "Detect Landmarks"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(name="Photo", subtype="FILE_PATH", description="The photo (default: the Fit panel's)")
    face: IntProperty(name="Face", default=0, min=0, description="Which face when there are several (0 = the largest)")

    def execute(self, context):
        try:
            reason = models.unavailable_reason()
            if reason:
                raise MomoError(reason)
            path = _photo_path(context, self.filepath)
            image = read_image(path)
            known = model_names(context)
            faces_found = detector.detect_all(image, names=known, source=path)
            if not faces_found:
                raise MomoError(f"{path}: no face found")
            if self.face >= len(faces_found):
                raise MomoError(f"{path}: face {self.face} asked for, but {len(faces_found)} found (0 = the largest)")
            found = faces_found[self.face]
            lms = [lm for lm in found.tlms() if known is None or lm.name in known]
            params, size = show_photo(context, path, (image.shape[1], image.shape[0]))
            photo_landmarks.replace_all(context.scene, lms, params, size)
        except MomoError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        context.scene.momo_prt.fit_image = path
        hidden = sum(not lm.visible for lm in lms if not is_dense(lm.name))
        dense = sum(is_dense(lm.name) for lm in lms)
        more = f" ({len(faces_found)} faces: #{self.face} of size {found.size:.0f} px)" if len(faces_found) > 1 else ""
        self.report({"INFO"}, f"{len(lms) - dense} landmarks detected{more}" + (f", {hidden} not visible" if hidden else "")
                    + (f", and {dense} face-mesh points (Mesh Points shows them)" if dense else ""))
        return {"FINISHED"}


class MOMO_PRT_OT_load_landmarks(_LandmarkOp, bpy.types.Operator, ImportHelper):
    """Place the landmarks of a TLMS 2D file on the photo (they replace the current ones)"""

    bl_idname = "momo_prt.load_landmarks"
    bl_label = "Load TLMS"
    bl_options = {"REGISTER", "UNDO"}
    filename_ext = ".tlms"
    filter_glob: StringProperty(default="*.tlms;*.txt", options={"HIDDEN"})

    def execute(self, context):
        try:
            lms = read_tlms(bpy.path.abspath(self.filepath), 2)
            params, size = show_photo(context, _photo_path(context))
            photo_landmarks.replace_all(context.scene, lms, params, size)
        except MomoError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        missing = not_in_model(context, [lm.name for lm in lms])
        self.report({"WARNING"} if missing else {"INFO"}, f"{len(lms)} landmarks loaded"
                    + (f"; not in the model (the fit ignores them): {', '.join(missing)}" if missing else ""))
        return {"FINISHED"}


class MOMO_PRT_OT_write_landmarks(_LandmarkOp, bpy.types.Operator, ExportHelper):
    """Write the photo's landmarks as a TLMS 2D file (pixels: x right, y down)"""

    bl_idname = "momo_prt.write_landmarks"
    bl_label = "Write TLMS"
    filename_ext = ".tlms"
    filter_glob: StringProperty(default="*.tlms", options={"HIDDEN"})

    def execute(self, context):
        lms = photo_landmarks.read(context.scene)
        if not lms:
            self.report({"ERROR"}, "no landmarks on the photo (Detect Landmarks or Load TLMS first)")
            return {"CANCELLED"}
        path = bpy.path.abspath(self.filepath)
        try:
            write_tlms(path, lms)
        except OSError as e:
            self.report({"ERROR"}, f"{path}: cannot write: {e.strerror or e}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"{len(lms)} landmarks written to {path}")
        return {"FINISHED"}


def _addable(self, context):
    have = {lm.name for lm in photo_landmarks.read(context.scene)}
    names = {n for n in (model_names(context) or set(MESH_TO_BFM)) if not is_dense(n)}
    items = [(n, n, f"Place '{n}' on the photo") for n in sorted(names - have)]
    _addable.keep = items             # Blender needs the strings kept alive
    return items or [("", "(all placed)", "")]


class MOMO_PRT_OT_add_landmark(_LandmarkOp, bpy.types.Operator):
    """Place a landmark of the model on the photo, under the 3D cursor (move it with G)"""

    bl_idname = "momo_prt.add_landmark"
    bl_label = "Add Landmark"
    bl_options = {"REGISTER", "UNDO"}
    bl_property = "name"

    name: EnumProperty(name="Landmark", items=_addable, description="The model's landmark to place")

    @classmethod
    def poll(cls, context):
        return photo_landmarks.frame(context.scene) is not None and not context.window_manager.momo_prt.is_running

    def invoke(self, context, event):
        context.window_manager.invoke_search_popup(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        if not self.name:
            return {"CANCELLED"}
        xy = photo_landmarks.pixel_of_world(context.scene, context.scene.cursor.location)
        obj = photo_landmarks.new_landmark(context.scene, self.name, xy)
        for o in context.selected_objects:
            o.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        self.report({"INFO"}, f"'{self.name}' placed at ({xy[0]:.1f}, {xy[1]:.1f}) px")
        return {"FINISHED"}


class MOMO_PRT_OT_toggle_landmark_visibility(_LandmarkOp, bpy.types.Operator):
    """Mark the selected landmarks not visible in the photo (or visible again): the fit ignores
    points marked not visible"""

    bl_idname = "momo_prt.toggle_landmark_visibility"
    bl_label = "Toggle Visible"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        chosen = [o for o in context.selected_objects if o.type == "EMPTY" and o.momo_prt.landmark]
        if not chosen:
            self.report({"ERROR"}, "select landmark points on the photo first")
            return {"CANCELLED"}
        for o in chosen:
            o.momo_prt.landmark_visible = not o.momo_prt.landmark_visible
        self.report({"INFO"}, f"{len(chosen)} landmarks toggled")
        return {"FINISHED"}


def listed_photo_landmarks(photo) -> list:
    """A More Photos entry's landmarks (TLMS 2D): those last placed on it, else its TLMS file's,
    else none."""
    if photo.points:
        return [TLMSLandmark(str(n), (float(p[0]), float(p[1])), bool(v)) for n, p, v in json.loads(photo.points)]
    if photo.landmarks:
        return read_tlms(bpy.path.abspath(photo.landmarks), 2)
    return []


class MOMO_PRT_OT_photo_edit(bpy.types.Operator):
    """Edit this photo's landmarks on the photo: it becomes the Fit panel's photo with its landmarks
    placed on it (to detect, drag or load), and the panel's photo with its landmarks takes its place
    in the list"""

    bl_idname = "momo_prt.photo_edit"
    bl_label = "Edit on Photo"
    bl_options = {"REGISTER", "UNDO"}

    index: IntProperty(default=0, min=0, description="The entry in More Photos (0 = photo 2)")

    def execute(self, context):
        from .fit_ops import fit_landmarks
        s = context.scene.momo_prt
        if self.index >= len(s.fit_photos):
            return {"CANCELLED"}
        photo = s.fit_photos[self.index]
        number = self.index + 2
        try:
            if not photo.image:
                raise MomoError(f"photo {number}: choose its image first")
            incoming = listed_photo_landmarks(photo)
            current = fit_landmarks(context) if s.fit_image else ""
            params, size = show_photo(context, _photo_path(context, photo.image))
        except MomoError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        image = photo.image
        photo.image = s.fit_image
        if isinstance(current, list):       # placed on the photo: kept as placed
            photo.landmarks = ""
            photo.points = json.dumps(current)
        else:
            photo.points = ""
            photo.landmarks = s.fit_landmarks
        s.fit_image, s.fit_landmarks = image, ""
        photo_landmarks.replace_all(context.scene, incoming, params, size)
        self.report({"INFO"}, f"{bpy.path.basename(image)}: {len(incoming)} landmarks on the photo; the previous "
                              f"photo is photo {number} now")
        return {"FINISHED"}


classes = (MOMO_PRT_OT_photo_edit, MOMO_PRT_OT_detect_landmarks, MOMO_PRT_OT_load_landmarks, MOMO_PRT_OT_write_landmarks,
           MOMO_PRT_OT_add_landmark, MOMO_PRT_OT_toggle_landmark_visibility)
