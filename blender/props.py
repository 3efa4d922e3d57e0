"""Property groups: scene settings (saved), per-face data (saved), transient run state."""
from __future__ import annotations

import bpy
import numpy as np
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty,
                       PointerProperty, StringProperty)

from . import coefficients, photo_landmarks, textures
from ..core.fitting.problem.options import CLI_NAMES, OPTION_SPECS, FitOptions, from_values
from ..core.render.shading_modes import INSPECT_MODES


def _get_weight(self):
    return min(max(self.value, 0.0), 1.0)


def _set_weight(self, v):
    self.value = v


class MOMO_PRT_PG_coefficient(bpy.types.PropertyGroup):
    value: FloatProperty(
        name="Coefficient", description="Standardised model coefficient (standard deviations; prior N(0, 1))",
        default=0.0, soft_min=-3.0, soft_max=3.0, min=-10.0, max=10.0, step=10, precision=2,
        update=coefficients.on_coefficient_changed)
    # the same number as a blendshape weight (0 … 1), for the named sliders of a blendshape model
    weight: FloatProperty(
        name="Weight", description="Blendshape weight: 0 neutral, 1 the full shape (prior: half-normal, σ 0.5)",
        min=0.0, max=1.0, step=5, precision=2, get=_get_weight, set=_set_weight)


class MOMO_PRT_PG_object(bpy.types.PropertyGroup):
    is_face: BoolProperty(name="Is MoMo face", default=False,
                          description="This mesh is an instance of a Morphable Model")
    model_path: StringProperty(name="Model", subtype="FILE_PATH",
                               description="Morphable Model file (HDF5) this face is an instance of")
    n_vertices: IntProperty(name="Vertices", description="Vertex count of the model when imported")
    shape: CollectionProperty(type=MOMO_PRT_PG_coefficient, name="Shape coefficients")
    color: CollectionProperty(type=MOMO_PRT_PG_coefficient, name="Colour coefficients")
    expression: CollectionProperty(type=MOMO_PRT_PG_coefficient, name="Expression coefficients")
    status: StringProperty(name="Status", description="Last problem updating this face, if any")
    fit_rps: StringProperty(name="Fitted parameters", description="Render parameters (.rps JSON) of the last fit")
    fit_photos: StringProperty(name="Fitted photos", description="A joint fit's photos: JSON list of {image, rps} "
                                                                 "(each photo's render parameters, whole photo)")
    fit_inputs: StringProperty(name="Fit inputs", description="Model, image, landmarks, transfer model (paths) and "
                                                              "options of the last fit (JSON)")
    fit_iterations: IntProperty(name="Iterations", description="Image-chain iterations of the last fit")
    fit_log_likelihood: FloatProperty(name="Log-likelihood", description="Best image log-likelihood of the last fit")
    fit_image_error: FloatProperty(name="Image error", description="Mean RGB distance over the face pixels")
    fit_image_temperature: FloatProperty(name="Image temperature", default=0.0,
                                         description="How much the last fit tempered the photo's pixels for the "
                                                     "geometry (1: every pixel counted, the model explains the "
                                                     "photo; thousands on a real photo); 0: not known (cancelled)")
    fit_occluded: FloatProperty(name="Occluded", default=-1.0,
                                description="Share of the fitted face's pixels the last fit's occlusion segmentation "
                                            "called non-face (hair, glasses, a hand); −1: fitted without it")
    fit_landmark_error: FloatProperty(name="Landmark error", subtype="PIXEL",
                                      description="Mean distance of fitted to target landmarks (pixels)")
    fit_samples: StringProperty(name="Posterior samples", description="Shape coefficients and pose rotations of the "
                                                                      "last fit's posterior samples (JSON list), for "
                                                                      "Sample Faces")
    # an empty that is a landmark on the photo (blender/photo_landmarks.py)
    landmark: StringProperty(name="Landmark", description="Landmark name (Basel naming, the subject's left/right) "
                                                          "of this point on the photo")
    landmark_visible: BoolProperty(name="Visible", default=True, update=photo_landmarks.on_visibility_changed,
                                   description="The point is visible in the photo (off: hidden, e.g. by the turned "
                                               "head or hair; the fit ignores it)")


def _landmarks_file_chosen(photo, context):
    if photo.landmarks:         # a file chosen replaces the points last placed on the photo
        photo.points = ""


class MOMO_PRT_PG_photo(bpy.types.PropertyGroup):
    """Another photo of the same person, fitted jointly with the Fit panel's photo."""
    image: StringProperty(name="Photo", subtype="FILE_PATH", description="Another photo of the same person (PNG/JPEG)")
    landmarks: StringProperty(name="Landmarks", subtype="FILE_PATH", update=_landmarks_file_chosen,
                              description="Its landmarks (TLMS 2D, pixels; Detect Landmarks writes them)")
    points: StringProperty(name="Placed landmarks", default="", options={"HIDDEN"},
                           description="Its landmarks as last placed on the photo with Edit on Photo (JSON "
                                       "[name, [x, y], visible], pixels); used instead of a TLMS file")


class MOMO_PRT_PG_scene(bpy.types.PropertyGroup):
    n_sliders: IntProperty(name="Sliders", default=8, min=1, max=50,
                           description="How many of the first shape and colour coefficients get sliders")
    seed: IntProperty(name="Seed", default=0, min=0,
                      description="Seed of the next random face; it advances after each use")
    model_path: StringProperty(name="Default model", subtype="FILE_PATH",
                               description="Morphable Model file that imports default to")
    # self-shadowing (PRT)
    prt_backend: EnumProperty(
        name="Backend", default="BVH",
        items=[("BVH", "CPU ray caster", "Occlusion rays from every vertex in shared directions (occlusion only; "
                                         "fast on CPUs)"),
               ("CYCLES", "Cycles", "Cycles DIFFUSE bakes of SH environments (uses the Cycles device; "
                                    "needed for light bounces)")],
        description="How the SH occlusion transfer is computed")
    prt_ray_method: EnumProperty(
        name="Rays", default="AUTO",
        items=[("AUTO", "Automatic", "Embree where its wheel is installed (Linux x64, Windows x64), else Blender's BVH"),
               ("EMBREE", "Embree", "Intel Embree occlusion queries on all cores (the embreex wheel)"),
               ("BATCH", "Blender BVH", "Blender's BVH ray casts, batched through a Geometry Nodes Raycast "
                                        "(all cores)"),
               ("LOOP", "BVH per ray", "mathutils BVHTree.ray_cast once per ray (one core; for cross-checks)")],
        description="Ray-cast kernel of the CPU ray caster (all give the same visibility)")
    prt_samples: IntProperty(name="Ray samples", default=900, min=1, soft_max=4096,
                             description="Ray directions per vertex (CPU) or Cycles samples per bake")
    prt_bands: IntProperty(name="SH bands", default=3, min=1, max=5,
                           description="Spherical-harmonics bands of the transfer (3 bands = 9 coefficients)")
    prt_bounces: IntProperty(name="Bounces", default=0, min=0, max=8,
                             description="Light bounces (interreflections; Cycles only). 0 = occlusion only")
    prt_device: EnumProperty(name="Device", default="CPU",
                             items=[("CPU", "CPU", "Cycles on the CPU"),
                                    ("GPU", "GPU", "Cycles on the GPU set up in Preferences > System")],
                             description="Cycles device for the bakes")
    prt_components: IntProperty(name="Shape components", default=50, min=1, max=500,
                                description="K: shape components the linear transfer model depends on")
    prt_expression_components: IntProperty(name="Expression components", default=-1, min=-1, max=100,
                                           description="J: expression components the transfer model depends on "
                                                       "(at most the model's; none without an expression model); "
                                                       "-1: 5 of a PCA expression model, every blendshape of a "
                                                       "blendshape model")
    prt_shapes: IntProperty(name="Shape samples", default=0, min=0, max=5000,
                            description="M: baked faces for the fit (0 = 2(K+J))")
    prt_cache: StringProperty(name="Cache folder", subtype="DIR_PATH", default="",
                              description="Per-shape bakes are kept here so an interrupted build resumes "
                                          "(empty: next to the transfer model file)")
    transfer_model_path: StringProperty(name="Transfer model", subtype="FILE_PATH",
                                        description="Linear transfer model (HDF5) used for PRT rendering and fitting")
    # fitting
    fit_image: StringProperty(name="Target image", subtype="FILE_PATH", description="Photo to fit (PNG/JPEG)")
    fit_landmarks: StringProperty(name="Landmarks", subtype="FILE_PATH",
                                  description="Target landmarks of the photo (TLMS 2D, pixels)")
    fit_photos: CollectionProperty(type=MOMO_PRT_PG_photo, name="More photos",
                                   description="More photos of the same person: with them the fit is joint (one "
                                               "face, each photo its own camera, light and expression)")
    fit_photo_index: IntProperty(name="Photo", default=0, min=0)
    fit_show_photo: IntProperty(name="Show photo", default=1, min=1,
                                description="Which photo's camera and light the view shows during and after a joint "
                                            "fit (1 = the Fit panel's photo)")
    fit_use_prt: BoolProperty(name="Self-shadowing (PRT)", default=False,
                              description="Fit the deluminated model with the transfer model instead of the "
                                          "face's standard model with local illumination")
    deluminated_model_path: StringProperty(name="Deluminated model", subtype="FILE_PATH",
                                           description="Shadow-free colour model used by PRT fits")
    experiment_targets: IntProperty(name="Targets", default=4, min=1, max=200,
                                    description="Synthetic targets of the quantitative experiment")
    experiment_candidates: IntProperty(name="Candidates", default=200, min=1, max=10000,
                                       description="Candidate faces and lights per target (the most shadowed win)")
    experiment_iterations: IntProperty(name="Iterations", default=100, min=0, max=100000,
                                       description="Fit iterations per method and target")
    experiment_expression_components: IntProperty(
        name="Expression components", default=0, min=0, max=100,
        description="Quantitative experiment: targets with expressions of this many components, fitted with them "
                    "(the report adds the expression error); 0: neutral targets, as the tutorial")
    experiment_folder: StringProperty(name="Folder", subtype="DIR_PATH", default="",
                                      description="Where reports go (empty: 'experiments' next to the model)")
    experiment_scheduler: StringProperty(name="Dask scheduler", default="",
                                         description="Quantitative experiment on a Dask cluster: the address of a "
                                                     "running 'dask scheduler' (e.g. tcp://host:8786; needs dask and "
                                                     "distributed in Blender's Python); empty: this machine")
    experiment_report: StringProperty(name="Report", subtype="FILE_PATH", description="The last report")
    inspect_mode: EnumProperty(name="Inspect", default="ALBEDO",
                               items=INSPECT_MODES,
                               description="What the fitted face's colours show")
    texture_mode: EnumProperty(name="Texture", default="ALBEDO", items=textures.TEXTURE_ITEMS,
                               description="Which baked texture the face shows")
    texture_size: IntProperty(name="Size", default=1024, min=64, max=8192, subtype="PIXEL",
                              description="Texture size of Bake Photo Texture (texels per side)")
    fit_display: EnumProperty(name="Show", default="SHADED",
                              items=[("SHADED", "Shading", "Vertex colours with the fitted light"),
                                     ("ALBEDO", "Albedo", "The fitted albedo")],
                              description="What the face's colours show while fitting")
    landmark_names: BoolProperty(name="Names", default=True, update=photo_landmarks.on_names_changed,
                                 description="Show the landmarks' names next to the points on the photo")
    show_segmentation: BoolProperty(name="Segmentation", default=False,
                                    description="The last fit's occlusion segmentation is shown behind the camera "
                                                "instead of the photo")
    show_mesh_points: BoolProperty(name="Mesh Points", default=False, update=photo_landmarks.on_mesh_points_changed,
                                   description="Show the detector's face-mesh points (mediapipe.NNN: hundreds of "
                                               "small points the fit uses beside the named landmarks, for models "
                                               "that have their correspondence)")
    fit_fast_view: BoolProperty(name="Fast Live View", default=True,
                                description="While a fit runs in the UI, turn the viewport's anti-aliasing off "
                                            "(Preferences > Viewport: each sample is a viewport redraw, 8 per live "
                                            "update by default) and the selection outline and text info overlays "
                                            "of the 3D views; all restored when the fit ends. Software OpenGL "
                                            "draws about 1.5× faster then")


def fit_option_properties(prefix: str = "", skip_save: bool = False) -> dict:
    """Blender properties for the fit options, derived from ``core.fitting.problem.options`` (defaults,
    ranges, units and tooltips): ``{prefix + CLI name: property}``, e.g. ``fit_pose_init``.
    An optional option (robust light, fitting size, iterations) is one whose ``none_value`` (0,
    or −1 for the iterations, whose 0 is a count) means none."""
    props = {}
    for spec in OPTION_SPECS:
        kw = {"name": spec.label, "description": spec.help[0].upper() + spec.help[1:]}
        if skip_save:
            kw["options"] = {"SKIP_SAVE"}
        if spec.type is bool and spec.optional:      # auto, on or off
            props[prefix + option_key(spec)] = EnumProperty(items=SWITCH_ITEMS, default=switch_value(spec.default),
                                                            **kw)
            continue
        if spec.type is bool:
            props[prefix + option_key(spec)] = BoolProperty(default=spec.default, **kw)
            continue
        for key, value in (("min", spec.minimum), ("max", spec.maximum), ("soft_max", spec.soft_max)):
            if value is not None:
                kw[key] = spec.type(value)
        if spec.unit == "px":
            kw["subtype"] = "PIXEL"
        if spec.type is int:
            if spec.optional:          # none: 0 below the option's own minimum, or −1
                kw["min"] = spec.none_value
                kw["description"] += f" ({spec.none_value}: none)"
            props[prefix + option_key(spec)] = IntProperty(
                default=spec.none_value if spec.default is None else spec.default, **kw)
        else:
            kw["description"] += " (0: none)" if spec.optional else ""
            props[prefix + option_key(spec)] = FloatProperty(default=spec.default or 0.0, precision=3, **kw)
    return props


SWITCH_ITEMS = [("AUTO", "Auto", "As the fit decides from the other options and the number of photos"), ("ON", "On", ""), ("OFF", "Off", "")]


def switch_value(v) -> str:
    """An optional switch's value (None, True, False) as its Blender enum item."""
    return "AUTO" if v is None else "ON" if v else "OFF"


def option_key(spec) -> str:
    """The property / CLI name of a fit option (``n_shape`` → ``shape_components``)."""
    return CLI_NAMES.get(spec.name, spec.name)


def fit_options_of(owner, prefix: str = "", override=None) -> FitOptions:
    """FitOptions from ``owner``'s fit-option properties (a scene's ``fit_*``); options set on
    ``override`` (an operator's properties, ``is_property_set``) take precedence."""
    values = {}
    for spec in OPTION_SPECS:
        key = option_key(spec)
        if override is not None and override.is_property_set(key):
            v = getattr(override, key)
        else:
            v = getattr(owner, prefix + key)
        if spec.type is bool and spec.optional:
            v = {"AUTO": None, "ON": True, "OFF": False}[v] if isinstance(v, str) else v
        if spec.type is float:
            # FloatProperty holds float32: 0.043 reads back as 0.0430000014…; the shortest decimal
            # of that float32 is what the user typed, and what the CLI gets
            v = float(str(np.float32(v)))
        values[spec.name] = v
    return from_values(values)


MOMO_PRT_PG_scene.__annotations__.update(fit_option_properties("fit_"))


class MOMO_PRT_PG_window(bpy.types.PropertyGroup):
    """Transient state (never saved): progress of long jobs."""
    is_running: BoolProperty(default=False)
    progress: FloatProperty(default=0.0, min=0.0, max=1.0, subtype="FACTOR")
    status_text: StringProperty(default="")
    cancel_requested: BoolProperty(default=False)


classes = (MOMO_PRT_PG_coefficient, MOMO_PRT_PG_object, MOMO_PRT_PG_photo, MOMO_PRT_PG_scene, MOMO_PRT_PG_window)


def attach():
    bpy.types.Object.momo_prt = PointerProperty(type=MOMO_PRT_PG_object)
    bpy.types.Scene.momo_prt = PointerProperty(type=MOMO_PRT_PG_scene)
    bpy.types.WindowManager.momo_prt = PointerProperty(type=MOMO_PRT_PG_window)


def detach():
    del bpy.types.WindowManager.momo_prt
    del bpy.types.Scene.momo_prt
    del bpy.types.Object.momo_prt
