"""Face objects in the scene: build the mesh from a model, write instances in bulk.

Conventions: the mesh holds model coordinates (mm, +y up, looking along +z) and
the object is scaled by 0.001 and rotated +90° about x, so one model unit shows as
1 mm at real size in Blender's metres and the face stands upright, looking at the
front view (−y). Albedo
is a FLOAT_COLOR point attribute ``albedo`` (linear RGB, alpha 1). Landmarks are
vertex groups named ``lm:<landmark name>`` holding their single vertex.
"""
from __future__ import annotations

import os

import bpy
import numpy as np

from ..core.model.mesh_names import is_dense
from ..core.errors import MomoError
from ..core.files.model_io import read_model
from ..core.prt.transfer import ambient_occlusion
from .compat import node_tree

ALBEDO_ATTRIBUTE = "albedo"
TRANSFER_PREFIX = "prt_t"                   # FLOAT point attributes prt_t00 … of a baked transfer
AO_ATTRIBUTE = "ambient_occlusion"          # colour attribute: its ambient occlusion
LANDMARK_PREFIX = "lm:"
MM_TO_BLENDER_UNITS = 0.001
MATERIAL_NAME = "MoMo albedo"
# Model frame (BFM: +y up, face looking along +z) → Blender (+z up, front view looks along +y):
# a rotation of +90° about x maps model y → Blender z and model z → Blender −y.
MODEL_TO_BLENDER_ROTATION = (1.5707963267948966, 0.0, 0.0)

_models: dict = {}          # abs path -> (mtime, MorphableModel)
_updates_suspended = [0]


class suspended_updates:
    """Context manager: coefficient property updates do not touch meshes inside it."""

    def __enter__(self):
        _updates_suspended[0] += 1

    def __exit__(self, *exc):
        _updates_suspended[0] -= 1


def updates_suspended() -> bool:
    return _updates_suspended[0] > 0


def load_model(path: str):
    """The model at ``path`` from the core-side cache (re-read when the file changed)."""
    path = bpy.path.abspath(path) if path.startswith("//") else path
    path = os.path.abspath(path)
    if not os.path.isfile(path):
        raise MomoError(f"model file not found: {path} (moved? set the face's model path in the MoMo-PRT panel)")
    mtime = os.path.getmtime(path)
    hit = _models.get(path)
    if hit is not None and hit[0] == mtime:
        return hit[1]
    model = read_model(path)
    _models[path] = (mtime, model)
    return model


def forget_models():
    _models.clear()


def is_face(obj) -> bool:
    return obj is not None and obj.type == "MESH" and obj.momo_prt.is_face


def _albedo_material():
    mat = bpy.data.materials.get(MATERIAL_NAME)
    if mat is not None:
        return mat
    mat = bpy.data.materials.new(MATERIAL_NAME)
    nodes, links = node_tree(mat)
    bsdf = next((n for n in nodes if n.type == "BSDF_PRINCIPLED"), None)
    if bsdf is None:
        bsdf = nodes.new("ShaderNodeBsdfPrincipled")
        out = next(n for n in nodes if n.type == "OUTPUT_MATERIAL")
        links.new(bsdf.outputs[0], out.inputs["Surface"])
    attr = nodes.new("ShaderNodeVertexColor")
    attr.layer_name = ALBEDO_ATTRIBUTE
    attr.location = (bsdf.location[0] - 300, bsdf.location[1])
    links.new(attr.outputs["Color"], bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = 0.6
    return mat


def build_mesh(name: str, points: np.ndarray, triangles: np.ndarray, colors: np.ndarray):
    """A new mesh datablock from arrays, with bulk ``foreach_set`` only."""
    n, m = len(points), len(triangles)
    me = bpy.data.meshes.new(name)
    me.vertices.add(n)
    me.vertices.foreach_set("co", np.asarray(points, np.float32).ravel())
    me.loops.add(3 * m)
    me.loops.foreach_set("vertex_index", np.asarray(triangles, np.int32).ravel())
    me.polygons.add(m)
    me.polygons.foreach_set("loop_start", np.arange(0, 3 * m, 3, dtype=np.int32))
    if not bpy.types.MeshPolygon.bl_rna.properties["loop_total"].is_readonly:  # Blender < 4.0
        me.polygons.foreach_set("loop_total", np.full(m, 3, np.int32))
    me.update(calc_edges=True)
    me.polygons.foreach_set("use_smooth", np.ones(m, bool))
    attr = me.color_attributes.new(ALBEDO_ATTRIBUTE, "FLOAT_COLOR", "POINT")
    try:
        me.color_attributes.active_color = attr
        me.color_attributes.render_color_index = me.color_attributes.active_color_index
    except (AttributeError, TypeError):
        pass
    write_colors(me, colors)
    return me


def write_points(me, points: np.ndarray):
    me.vertices.foreach_set("co", np.asarray(points, np.float32).ravel())


def write_colors(me, colors: np.ndarray):
    c = np.asarray(colors, np.float32).reshape(-1, 3)
    rgba = np.empty((len(c), 4), np.float32)
    rgba[:, :3] = c
    rgba[:, 3] = 1.0
    me.color_attributes[ALBEDO_ATTRIBUTE].data.foreach_set("color", rgba.ravel())


def read_points(me) -> np.ndarray:
    buf = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", buf)
    return buf.reshape(-1, 3)


def read_colors(me, attribute: str = ALBEDO_ATTRIBUTE) -> np.ndarray:
    """(N, 3) linear RGB of a float colour attribute on the points (default: the albedo)."""
    data = me.color_attributes[attribute].data
    buf = np.empty(len(data) * 4, np.float32)
    data.foreach_get("color", buf)
    return buf.reshape(-1, 4)[:, :3]


def _set_collection(coll, values, names=()):
    """The collection set to ``values``; items named ``names`` (e.g. ARKit blendshape names)."""
    coll.clear()
    for i, v in enumerate(values):
        item = coll.add()
        item.value = float(v)
        if i < len(names):
            item.name = names[i]


def create_face_object(context, model, model_path: str, name: str | None = None):
    """Create, link, select and activate a face object of the model's mean."""
    name = name or os.path.splitext(os.path.basename(model_path))[0] or "face"
    inst = model.mean()
    me = build_mesh(name, inst.points, inst.triangles, inst.colors)
    me.materials.append(_albedo_material())
    obj = bpy.data.objects.new(name, me)
    obj.scale = (MM_TO_BLENDER_UNITS,) * 3
    obj.rotation_euler = MODEL_TO_BLENDER_ROTATION
    for lm in model.landmarks.values():
        if is_dense(lm.name):        # hundreds of the detector's mesh points: not one vertex group each
            continue
        vg = obj.vertex_groups.new(name=LANDMARK_PREFIX + lm.name)
        vg.add([lm.vertex], 1.0, "REPLACE")
    props = obj.momo_prt
    props.is_face = True
    props.model_path = os.path.abspath(model_path)
    props.n_vertices = model.n_vertices
    with suspended_updates():
        _set_collection(props.shape, np.zeros(model.shape.rank))
        _set_collection(props.color, np.zeros(model.color.rank))
        e = model.expression
        _set_collection(props.expression, np.zeros(e.rank if e else 0), e.names if e else ())
    context.collection.objects.link(obj)
    create_part_objects(context, obj, model)
    for o in context.view_layer.objects:
        o.select_set(False)
    obj.select_set(True)
    context.view_layer.objects.active = obj
    return obj


PART_PROPERTY = "momo_prt_part"
# display albedo of the parts (linear RGB), by the first word of their name
PART_COLOURS = {"sclera": (0.85, 0.83, 0.8), "iris": (0.12, 0.07, 0.04), "teeth": (0.85, 0.8, 0.68), "gums": (0.6, 0.25, 0.25),
                "mouth": (0.2, 0.06, 0.06), "eye": (0.25, 0.1, 0.1), "eyelashes": (0.03, 0.025, 0.02)}


def _part_colour(name):
    return PART_COLOURS.get(name.split("_")[0], (0.5, 0.5, 0.5))


def create_part_objects(context, obj, model, shape=None, expression=None):
    """One mesh object per model part (ICT's eyeballs, teeth, …), parented to the face so they
    follow its placement, at the face's coefficients; custom property ``momo_prt_part`` = the
    part's name. Existing part objects of ``obj`` are replaced."""
    for child in part_objects(obj):
        bpy.data.objects.remove(child, do_unlink=True)
    made = []
    for part in model.parts:
        pts = part.instance(shape, expression)
        me = build_mesh(f"{obj.name} {part.name}", pts, part.triangles, np.tile(_part_colour(part.name), (len(pts), 1)))
        me.materials.append(_albedo_material())
        po = bpy.data.objects.new(f"{obj.name} · {part.name}", me)
        po[PART_PROPERTY] = part.name
        po.parent = obj                      # model frame: the face's transform places it
        for coll in obj.users_collection or [context.collection]:
            coll.objects.link(po)
        made.append(po)
    return made


def part_objects(obj) -> list:
    return [c for c in obj.children if PART_PROPERTY in c.keys()]


def update_parts(obj, model, shape, expression):
    """The part objects' vertices at the face's coefficients (without expression keys)."""
    parts = {p.name: p for p in model.parts}
    for po in part_objects(obj):
        part = parts.get(po[PART_PROPERTY])
        if part is not None and len(po.data.vertices) == len(part.points):
            write_points(po.data, part.instance(shape if np.size(shape) else None,
                                                expression if np.size(expression) else None))
            po.data.update()


def coefficients_of(obj):
    p = obj.momo_prt
    get = lambda coll: np.array([c.value for c in coll], np.float64)  # noqa: E731  (≤ a few hundred)
    return get(p.shape), get(p.color), get(p.expression)


def write_transfer_attributes(me, t):
    """Transfer coefficient i → FLOAT point attribute prt_tNN; ambient occlusion → colour attribute."""
    for a in [a for a in me.attributes if a.name.startswith(TRANSFER_PREFIX)]:
        me.attributes.remove(a)
    for i in range(t.shape[1]):
        a = me.attributes.new(f"{TRANSFER_PREFIX}{i:02d}", "FLOAT", "POINT")
        a.data.foreach_set("value", np.asarray(t[:, i], np.float32))
    ao = np.clip(ambient_occlusion(t), 0.0, 1.0).astype(np.float32)
    if AO_ATTRIBUTE in me.color_attributes:
        me.color_attributes.remove(me.color_attributes[AO_ATTRIBUTE])
    ca = me.color_attributes.new(AO_ATTRIBUTE, "FLOAT_COLOR", "POINT")
    rgba = np.repeat(ao[:, None], 4, axis=1)
    rgba[:, 3] = 1.0
    ca.data.foreach_set("color", rgba.ravel())
    me.color_attributes.active_color = ca
    me.update()


def read_transfer_attributes(me) -> np.ndarray:
    """(N, n) float32 transfer of the prt_tNN attributes (n = 0 when none were baked)."""
    names = sorted(a.name for a in me.attributes if a.name.startswith(TRANSFER_PREFIX))
    out = np.empty((len(me.vertices), len(names)), np.float32)
    for i, n in enumerate(names):
        me.attributes[n].data.foreach_get("value", out[:, i])
    return out


# posterior spreads of the last fit with samples (core/uncertainty/posterior.py), per vertex
UNCERTAINTY_ATTRIBUTES = {"position_std": "shape_std", "albedo_std": "albedo_std"}


def write_float_attribute(me, name: str, values) -> None:
    """A FLOAT point attribute (replaced if it exists)."""
    if name in me.attributes:
        me.attributes.remove(me.attributes[name])
    a = me.attributes.new(name, "FLOAT", "POINT")
    a.data.foreach_set("value", np.asarray(values, np.float32))


def read_uncertainty(me) -> dict:
    """{"position_std": (N,), "albedo_std": (N,)} from the face's attributes ({} without them)."""
    out = {}
    for key, name in UNCERTAINTY_ATTRIBUTES.items():
        if name in me.attributes:
            v = np.empty(len(me.vertices), np.float32)
            me.attributes[name].data.foreach_get("value", v)
            out[key] = v.astype(np.float64)
    return out


