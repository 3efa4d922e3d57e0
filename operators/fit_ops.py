"""Fit the active face to a photo: modal in the UI (live mesh, colours, camera over the photo
and SH world), synchronous from scripts and ``blender -b``."""
from __future__ import annotations

import json
import time

import bpy
from mathutils import Matrix
import numpy as np
from bpy.props import BoolProperty, StringProperty

from ..blender import coefficients, faces, photo_landmarks, shape_keys, textures, view
from ..blender.images import read_image
from ..blender.props import fit_option_properties, fit_options_of
from ..core.errors import MomoError
from ..core.fitting.problem.metrics import avg_image_error, landmark_error
from ..core.files.params_io import dumps, from_json
from ..core.fitting.problem.inputs import FitInputs
from ..core.fitting.problem.photos import problem_of
from ..core.fitting.problem.segmentation import photo_face_probability
from ..core.fitting.running.progress import fit_progress
from ..core.fitting.problem.setup import FitSetup
from ..core.model.mesh import vertex_normals
from ..core.render import projection, sh
from ..core.uncertainty import posterior
from .common import BACKGROUND_IMAGE, FACE_MASK_IMAGE, SEGMENTATION_IMAGE, active_face, poll_active_face
from .jobs import MOMO_PRT_OT_cancel_job, JobOperator, RemoteJob



class MOMO_PRT_OT_fit(JobOperator, bpy.types.Operator):
    """Fit pose, shape, albedo and SH light of the active face to a photo and its landmarks
    (Metropolis-Hastings; ESC or Cancel stops and keeps the best result so far)"""

    bl_idname = "momo_prt.fit"
    bl_label = "Fit Face"
    bl_options = {"REGISTER", "UNDO"}

    image: StringProperty(name="Image", subtype="FILE_PATH", description="Target photo (default: the panel's)")
    landmarks: StringProperty(name="Landmarks", subtype="FILE_PATH",
                              description="Target landmarks, TLMS 2D (default: the panel's)")
    # plus one property per fit option (derived from core.fitting.problem.options, added below): those
    # given to bpy.ops.momo_prt.fit(...) override the panel's settings
    use_prt: BoolProperty(name="PRT", default=False, description="Fit with self-shadowing (PRT)")
    use_panel_prt: BoolProperty(default=True, options={"HIDDEN", "SKIP_SAVE"})

    @classmethod
    def poll(cls, context):
        return poll_active_face(cls, context)

    def invoke(self, context, event):
        if self.properties.is_property_set("use_prt"):
            self.use_panel_prt = False
        return JobOperator.invoke(self, context, event)

    def execute(self, context):
        if self.properties.is_property_set("use_prt"):
            self.use_panel_prt = False
        return JobOperator.execute(self, context)

    # -- the job --------------------------------------------------------------------------
    def job(self, context):
        s = context.scene.momo_prt
        obj = active_face(context)
        image = bpy.path.abspath(self.image or s.fit_image)
        landmarks = fit_landmarks(context, self.landmarks)
        if not image or not landmarks:
            raise MomoError("choose a target image and its landmarks: Detect Landmarks, Load TLMS, or a "
                            "TLMS file (MoMo-PRT > Fit)")
        use_prt = s.fit_use_prt if self.use_panel_prt else self.use_prt
        model, transfer_model = bpy.path.abspath(obj.momo_prt.model_path), None
        if use_prt:
            if not s.transfer_model_path or not s.deluminated_model_path:
                raise MomoError("PRT fit: set the deluminated model and the transfer model (Self-shadowing panel)")
            model, transfer_model = bpy.path.abspath(s.deluminated_model_path), bpy.path.abspath(s.transfer_model_path)
        inputs = FitInputs(model, image, landmarks, fit_options_of(s, "fit_", self.properties), transfer_model)
        setup = fit_setup(inputs)
        others = _other_photos(s, inputs, setup)
        if setup.model.n_vertices != len(obj.data.vertices):
            raise MomoError("the deluminated model has another mesh than the active face")
        for note in setup.landmark_data[2]:   # bad landmarks fail here, before anything changes
            self.report({"WARNING"}, note)
        self._snapshot = (obj.name, faces.read_points(obj.data).copy(), faces.read_colors(obj.data).copy(),
                          [list(r) for r in obj.matrix_world])
        setups = [setup] + [st for _, st in others]
        photos = [inputs] + [inp for inp, _ in others]
        problem = problem_of(setups)
        self._ctx = {"face": obj.name, "pointer": obj.as_pointer(), "problem": problem, "inputs": inputs,
                     "images": [i.image for i in photos], "shown": 0}
        view.set_camera_background(context, image, BACKGROUND_IMAGE)
        # the worker gets each fitting image (a large photo's crop) and its landmarks, not the photo
        args = {"photos": [{"inputs": i.with_landmarks(st.landmarks).as_dict(), "target": st.target}
                           for i, st in zip(photos, setups)]}
        return RemoteJob("fit", args, lambda: fit_progress(problem))

    # -- writing results ----------------------------------------------------------------
    def failed(self, context):
        snap = getattr(self, "_snapshot", None)
        obj = bpy.data.objects.get(snap[0]) if snap else None
        if obj is not None and obj.as_pointer() == self._ctx["pointer"]:   # the face as before the fit
            faces.write_points(obj.data, snap[1])
            faces.write_colors(obj.data, snap[2])
            obj.matrix_world = Matrix(snap[3])
            obj.data.update()

    def check(self, context):
        obj = bpy.data.objects.get(self._ctx["face"])
        if obj is None or obj.as_pointer() != self._ctx["pointer"]:
            raise MomoError("the face object was deleted during the fit")

    def fast_view(self, context):
        return context.scene.momo_prt.fit_fast_view

    def live(self, context, state):
        self._show(context, state, final=False)

    def cancelled(self, context, state):
        if state is None:
            return False
        self._show(context, state, final=True)
        return True

    def finish(self, context, state):
        self._show(context, state, final=True)
        obj = bpy.data.objects[self._ctx["face"]]
        p = obj.momo_prt
        self.report({"INFO"}, f"fit finished: {p.fit_iterations} iterations, image error {p.fit_image_error:.4f}, "
                              f"landmark error {p.fit_landmark_error:.2f} px")
        return {"FINISHED"}

    def _show(self, context, state, final):
        """Write a fit state (``core.fitting.running.progress.step_state``) to the scene: mesh, colours,
        face placement, camera, SH world; when ``final``, also the coefficients and fit results."""
        c = self._ctx
        obj = bpy.data.objects.get(c["face"])
        if obj is None:
            raise MomoError("the face object was deleted during the fit")
        problem = c["problem"]
        k = min(max(context.scene.momo_prt.fit_show_photo, 1), len(problem)) - 1
        setup, params = problem.setups[k], from_json(state["best"][k])   # the photo the panel asks to see
        if c["shown"] != k:                                              # (it may change during the fit)
            view.set_camera_background(context, c["images"][k], BACKGROUND_IMAGE)
            c["shown"] = k
        work, renderer = setup.work, setup.view_renderer      # never the fit's own (its caches)
        points = work.shape_points(params.momo.shape, params.momo.expression or None)
        faces.write_points(obj.data, points)
        albedo = work.colors(params.momo.color)
        if context.scene.momo_prt.fit_display == "ALBEDO" or params.environment_map.is_empty:
            colors = albedo
        elif setup.uses_prt:
            colors = renderer.vertex_radiance(params)
        else:
            n = vertex_normals(points, work.triangles) @ projection.pose_rotation(params.pose).T
            colors = sh.lambert_shading(n, albedo, params.environment_map.array)
        faces.write_colors(obj.data, np.clip(colors, 0.0, None))
        obj.data.update()
        faces.update_parts(obj, work, params.momo.shape, params.momo.expression)
        photo_params = setup.to_photo(params)          # the camera over the whole photo
        view.place_face(obj, photo_params)
        view.setup_camera(context.scene, photo_params)
        if final or (_world_visible(context) and time.perf_counter() - getattr(self, "_world_at", 0.0) > 1.0):
            self._world_at = time.perf_counter()
            view.setup_world(context.scene, params.environment_map, pack=final)
        if final:
            self._write_result(context, obj, k, setup, params, photo_params, state)
            # the face's colours keep the albedo (the material shows it; the world relights it)
            faces.write_colors(obj.data, albedo)
            obj.data.update()

    def _write_result(self, context, obj, k, setup, params, photo_params, state):
        """The fit's result on the face: its coefficients (and expression keys), fit.rps of the
        shown photo (k), the photos' cameras, the inputs, iterations, uncertainty and errors."""
        c, problem = self._ctx, self._ctx["problem"]
        p = obj.momo_prt
        with faces.suspended_updates():
            for coll, values in ((p.shape, params.momo.shape), (p.color, params.momo.color),
                                 (p.expression, params.momo.expression)):
                for i, item in enumerate(coll):
                    item.value = float(values[i]) if i < len(values) else 0.0
        if setup.n_expression:       # the fitted expression, also as shape keys (the mesh: the identity)
            shape_keys.write_expression_keys(obj, setup.model, params.momo.shape, params.momo.expression,
                                             fitted=params.momo.expression)
        p.fit_rps = dumps(photo_params.with_momo(photo_params.momo.copy_with(model_uri=setup.model.source)))
        p.fit_photos = _photo_cameras(context, problem, state, c["images"], obj) if len(problem) > 1 else ""
        p.fit_inputs = c["inputs"].to_json()
        p.fit_iterations = (state["iteration"] if state["phase"] == "image" else
                            problem.options.chain_iterations * len(problem)
                            if state["phase"] in ("polish", "sample") else 0)
        samples = state.get("samples")
        if samples:          # the posterior, seen from the shown photo
            samples = [s[k] for s in samples]
        self._write_uncertainty(obj, setup, params, samples)
        p.fit_log_likelihood = (state["best_log_image"]
                                if state["phase"] in ("mode", "sharpen", "init", "image", "polish") else 0.0)
        p.fit_occluded = self._write_segmentation(problem.photos[k], params, c["images"][k])
        renderer = setup.view_renderer
        p.fit_image_error = avg_image_error(renderer.render(params), setup.target)
        p.fit_image_temperature = float(state.get("image_temperature") or 0.0)    # none in a cancelled fit's state
        p.fit_landmark_error = landmark_error(renderer, params, setup.landmarks) or 0.0

    @staticmethod
    def _write_segmentation(photo, params, image_path) -> float:
        """With the occlusion segmentation: the shown photo's segmentation at the result (packed
        images over the photo: :data:`SEGMENTATION_IMAGE`, the photo with what the fit left out — the
        face region's non-face pixels — tinted magenta, and :data:`FACE_MASK_IMAGE`, P(face) as
        grey) and its occluded share; −1 without."""
        if not photo.options.segmentation:
            return -1.0
        seg = photo.segmented(params).segmentations[0]
        setup = photo.setup
        img = read_image(image_path)[..., :3]
        H, W = img.shape[:2]
        crop = setup.crop.as_dict() if setup.crop else None
        # what the fit left out: the image term's weights (P(face) inside the rendered face, 1 outside)
        w = photo_face_probability(seg.weights.reshape(seg.shape), crop, W, H)[..., None]
        textures.image_from_array(SEGMENTATION_IMAGE, w * img + (1 - w) * (0.35 * img + 0.65 * np.array([0.85, 0.1, 0.85])))
        P = photo_face_probability(seg.face_probability, crop, W, H)[..., None]
        textures.image_from_array(FACE_MASK_IMAGE, np.repeat(P, 3, axis=2))
        return seg.occluded_fraction

    @staticmethod
    def _write_uncertainty(obj, setup, best, samples):
        """The posterior samples' spreads as point attributes shape_std (model units, placed
        frame: core/uncertainty/posterior.py) and albedo_std, and their shape coefficients and pose
        rotations (for Sample Faces); cleared without samples."""
        me, p = obj.data, obj.momo_prt
        if not samples:
            for name in faces.UNCERTAINTY_ATTRIBUTES.values():
                if name in me.attributes:
                    me.attributes.remove(me.attributes[name])
            p.fit_samples = ""
            return
        params = [from_json(d) for d in samples]
        summary = posterior.summarise(setup.work, best, [params])
        for key, name in faces.UNCERTAINTY_ATTRIBUTES.items():
            faces.write_float_attribute(me, name, getattr(summary, key))
        p.fit_samples = json.dumps([{"shape": list(q.momo.shape), "pose": [q.pose.yaw, q.pose.pitch, q.pose.roll,
                                                                          q.pose.scaling]} for q in params])


def _other_photos(s, inputs, setup):
    """The More Photos of the Fit panel as (FitInputs, FitSetup) pairs, with the same model,
    options and transfer model as the panel's photo; one-line errors naming the photo."""
    out = []
    for k, ph in enumerate(s.fit_photos, 2):
        if not ph.image:
            continue
        if not (ph.landmarks or ph.points):
            raise MomoError(f"photo {k} ({bpy.path.basename(ph.image)}): choose its landmarks (TLMS) or place them "
                            f"(Edit on Photo)")
        landmarks = json.loads(ph.points) if ph.points else bpy.path.abspath(ph.landmarks)
        inp = FitInputs(inputs.model, bpy.path.abspath(ph.image), landmarks, inputs.options, inputs.transfer_model)
        out.append((inp, FitSetup.from_inputs(inp, read_image, read_model=faces.load_model,
                                              read_transfer_model=lambda path: setup.transfer_model)))
    return out


def _photo_cameras(context, problem, state, images, obj) -> str:
    """After a fit of several photos: a camera per photo (its photo behind it), placed so that it
    sees the face as its photo does — the face stays where the shown photo's pose puts it — and
    the photos' parameters as JSON for Show Photo."""
    k = min(max(context.scene.momo_prt.fit_show_photo, 1), len(problem)) - 1
    photos = [s.to_photo(from_json(best)) for s, best in zip(problem.setups, state["best"])]
    for j, params in enumerate(photos):
        view.photo_camera(context.scene, params, photos[k], images[j], f"{view.CAMERA_NAME} · photo {j + 1}")
    view.setup_camera(context.scene, photos[k])           # the scene's camera and render size: the shown photo's
    return json.dumps([{"image": images[j], "rps": dumps(q.with_momo(q.momo.copy_with(model_uri=obj.momo_prt.model_path)))}
                       for j, q in enumerate(photos)])


class MOMO_PRT_OT_show_photo(bpy.types.Operator):
    """Look through one photo's camera of the last joint fit: its photo, pose, camera and light"""

    bl_idname = "momo_prt.show_photo"
    bl_label = "Show Photo"
    bl_options = {"REGISTER", "UNDO"}

    photo: bpy.props.IntProperty(name="Photo", default=1, min=1, description="The photo's number (1 = the Fit "
                                                                             "panel's photo)")

    @classmethod
    def poll(cls, context):
        obj = active_face(context)
        return obj is not None and bool(obj.momo_prt.fit_photos)

    def execute(self, context):
        obj = active_face(context)
        photos = json.loads(obj.momo_prt.fit_photos)
        if not 1 <= self.photo <= len(photos):
            self.report({"ERROR"}, f"photo {self.photo}: the last fit has {len(photos)} photos")
            return {"CANCELLED"}
        ph = photos[self.photo - 1]
        params = from_json(json.loads(ph["rps"]))
        context.scene.momo_prt.fit_show_photo = self.photo
        view.set_camera_background(context, ph["image"], BACKGROUND_IMAGE)
        view.place_face(obj, params)
        coefficients.set_coefficients(obj, list(params.momo.shape), list(params.momo.color), list(params.momo.expression))
        view.setup_camera(context.scene, params)
        view.setup_world(context.scene, params.environment_map)
        obj.momo_prt.fit_rps = ph["rps"]
        self.report({"INFO"}, f"photo {self.photo}: {bpy.path.basename(ph['image'])}")
        return {"FINISHED"}


class MOMO_PRT_OT_photo_add(bpy.types.Operator):
    """Add another photo of the same person: the fit becomes joint (one face, each photo its own
    camera, light and expression)"""

    bl_idname = "momo_prt.photo_add"
    bl_label = "Add Photo"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        context.scene.momo_prt.fit_photos.add()
        context.scene.momo_prt.fit_photo_index = len(context.scene.momo_prt.fit_photos) - 1
        return {"FINISHED"}


class MOMO_PRT_OT_photo_remove(bpy.types.Operator):
    """Remove this photo from the joint fit"""

    bl_idname = "momo_prt.photo_remove"
    bl_label = "Remove Photo"
    bl_options = {"REGISTER", "UNDO"}

    index: bpy.props.IntProperty(default=0, min=0)

    def execute(self, context):
        photos = context.scene.momo_prt.fit_photos
        if self.index >= len(photos):
            return {"CANCELLED"}
        photos.remove(self.index)
        return {"FINISHED"}


def _world_visible(context):
    """Whether a 3D view shows the world light (material preview or rendered shading): only
    then is the costly world image worth updating during the fit."""
    for area in (context.screen.areas if context.screen else ()):
        if area.type == "VIEW_3D" and area.spaces.active.shading.type in ("MATERIAL", "RENDERED"):
            return True
    return False


class MOMO_PRT_OT_fit_cancel(MOMO_PRT_OT_cancel_job):
    """Stop the running fit and keep the best result so far"""

    bl_idname = "momo_prt.fit_cancel"
    bl_label = "Cancel Fit"


def fit_landmarks(context, path=""):
    """The fit's target landmarks: a TLMS path given to the operator, else the photo's landmarks
    in the scene (Detect Landmarks / Load TLMS, as edited), else the panel's TLMS file; as a
    path or a list of [name, [x, y], visible]; "" when there are none."""
    if path:
        return bpy.path.abspath(path)
    placed = photo_landmarks.read(context.scene)
    if placed:
        return [[lm.name, list(lm.point), lm.visible] for lm in placed]
    return bpy.path.abspath(context.scene.momo_prt.fit_landmarks)


def fit_setup(inputs: FitInputs) -> FitSetup:
    """The FitSetup of a fit's inputs (as stored in ``Object.momo_prt.fit_inputs``), with Blender's
    image reader and model cache."""
    return FitSetup.from_inputs(inputs, read_image, read_model=faces.load_model)


MOMO_PRT_OT_fit.__annotations__.update(fit_option_properties(skip_save=True))

classes = (MOMO_PRT_OT_fit, MOMO_PRT_OT_fit_cancel, MOMO_PRT_OT_show_photo, MOMO_PRT_OT_photo_add,
           MOMO_PRT_OT_photo_remove)
