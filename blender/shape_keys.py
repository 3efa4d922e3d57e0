"""Shape keys of face objects: the fitted expression (one key per expression component, the
identity in the mesh), the parts' keys driven by the face's, and posterior samples' identities.

Keys hold model coordinates (mm), as the mesh (``blender/faces.py``). A part's keys follow the
face's through SUM drivers: no Python expression runs in the scene.
"""
from __future__ import annotations

import numpy as np

from ..core.render.params import Pose
from ..core.uncertainty.posterior import placed_points
from . import faces


def _drive_from(kb, face_keys, name):
    """``kb.value`` driven by the face's key ``name`` (a SUM driver: no Python expression runs)."""
    path = f'key_blocks["{kb.name}"].value'
    anim = kb.id_data.animation_data
    if anim is not None and any(d.data_path == path for d in anim.drivers):
        return
    drv = kb.driver_add("value").driver
    drv.type = "SUM"
    var = drv.variables.new()
    var.type = "SINGLE_PROP"
    var.targets[0].id_type = "KEY"
    var.targets[0].id = face_keys
    var.targets[0].data_path = f'key_blocks["{name}"].value'


def write_part_keys(obj, model, shape, fitted):
    """The parts' shape keys, as the face's (``write_expression_keys``): Basis = the part at the
    fitted identity, one key per expression coefficient with the same name, the fitted mix and the
    neutral identity — each key's value driven by the face's key of that name, so the teeth open
    with ``jawOpen`` and the eyes turn with ``eyeLookOut_L`` whoever drives the face's keys."""
    face_keys = obj.data.shape_keys
    if face_keys is None or model.expression is None:
        return
    parts = {p.name: p for p in model.parts}
    e = model.expression
    shape = shape if np.size(shape) else None
    for po in faces.part_objects(obj):
        part = parts.get(po[faces.PART_PROPERTY])
        if part is None:
            continue
        identity = part.instance(shape, None)
        mix = None
        if po.data.shape_keys is not None and fitted is None and EXPRESSION_MIX_KEY in po.data.shape_keys.key_blocks:
            kbs = po.data.shape_keys.key_blocks          # keep the fitted mix over a new identity
            mix = identity + (_key_points(kbs[EXPRESSION_MIX_KEY]) - _key_points(kbs[0]))
        faces.write_points(po.data, identity)
        if po.data.shape_keys is None:
            po.shape_key_add(name="Basis", from_mix=False)
        blocks = po.data.shape_keys.key_blocks
        blocks[0].data.foreach_set("co", np.asarray(identity, np.float32).ravel())
        targets = [(expression_key_name(k, model), identity + part.expression[:, k].reshape(-1, 3))
                   for k in range(min(part.expression.shape[1], e.rank))]
        f = np.asarray(fitted if fitted is not None else np.zeros(e.rank), np.float64).ravel()
        targets.append((EXPRESSION_MIX_KEY, mix if mix is not None else part.instance(shape, f)))
        targets.append((NEUTRAL_IDENTITY_KEY, part.instance(None, None)))
        for name, points in targets:
            if name not in face_keys.key_blocks:
                continue
            kb = blocks.get(name) or po.shape_key_add(name=name, from_mix=False)
            face_kb = face_keys.key_blocks[name]
            kb.slider_min, kb.slider_max = face_kb.slider_min, face_kb.slider_max
            kb.data.foreach_set("co", np.asarray(points, np.float32).ravel())
            _drive_from(kb, face_keys, name)
        po.data.update()


def _key_points(kb) -> np.ndarray:
    a = np.empty(len(kb.data) * 3, np.float32)
    kb.data.foreach_get("co", a)
    return a.astype(np.float64).reshape(-1, 3)


EXPRESSION_MIX_KEY = "expression (fitted)"


NEUTRAL_IDENTITY_KEY = "neutral identity (model mean)"


def expression_key_name(k: int, model=None) -> str:
    """The shape key of expression coefficient ``k``: the blendshape's own name where the model
    names them (ICT's ARKit names: ``jawOpen``, ``mouthSmile_L`` …), else ``expression 01`` …"""
    e = model.expression if model is not None else None
    if e is not None and k < len(e.names):
        return e.names[k]
    return f"expression {k + 1:02d}"


def has_expression_keys(obj) -> bool:
    keys = obj.data.shape_keys
    return keys is not None and EXPRESSION_MIX_KEY in keys.key_blocks


def write_expression_keys(obj, model, shape, expression, fitted=None):
    """The expression as shape keys on the face: *Basis* = the identity (``shape``, no
    expression); one relative key per expression coefficient, ``expression 01`` …, at +1σ of
    its mode, whose value is the coefficient (slider −5…5: animate or mix them — the face is
    Basis + Σ value·(key − Basis) = the model's instance exactly); for a blendshape model the
    keys carry the blendshapes' names (ICT: the ARKit names, so ARKit / Live Link-style face
    capture drives them directly), hold the full-strength shape and their value is the fitted
    weight (slider 0…1); ``expression (fitted)`` = the fitted expression ``fitted`` (value 0: a
    handle to bring the fit back); ``neutral identity (model mean)`` = the model's average face
    without expression (value 0; at 1 the keys sit on the average head, e.g. to compare or to
    retarget). The mesh's vertices hold the identity. Called after a fit and whenever the
    coefficients change while the keys exist (the expression sliders drive the key values)."""
    me = obj.data
    e = model.expression
    identity = model.shape_points(shape if np.size(shape) else None, np.zeros(e.rank))
    n = len(me.vertices) * 3
    mix_delta = None
    if me.shape_keys is not None and fitted is None and EXPRESSION_MIX_KEY in me.shape_keys.key_blocks:
        old_basis, old_mix = np.empty(n, np.float32), np.empty(n, np.float32)
        me.shape_keys.key_blocks[0].data.foreach_get("co", old_basis)
        me.shape_keys.key_blocks[EXPRESSION_MIX_KEY].data.foreach_get("co", old_mix)
        mix_delta = (old_mix - old_basis).astype(np.float64).reshape(-1, 3)     # kept over a new identity
    faces.write_points(me, identity)
    if me.shape_keys is None:
        obj.shape_key_add(name="Basis", from_mix=False)
    blocks = me.shape_keys.key_blocks
    blocks[0].data.foreach_set("co", np.asarray(identity, np.float32).ravel())

    def key(name, points, value, lo=-5.0, hi=5.0):
        kb = blocks.get(name) or obj.shape_key_add(name=name, from_mix=False)
        kb.slider_min, kb.slider_max = lo, hi
        kb.data.foreach_set("co", np.asarray(points, np.float32).ravel())
        kb.value = value
    basis = np.asarray(e.basis, np.float64) * e.std
    coefficients = np.asarray(expression, np.float64).ravel()
    lo, hi = (0.0, 1.0) if e.is_blendshapes else (-5.0, 5.0)
    for k in range(min(len(coefficients), basis.shape[1])):
        key(expression_key_name(k, model), identity + basis[:, k].reshape(-1, 3), float(coefficients[k]), lo, hi)
    mix = blocks.get(EXPRESSION_MIX_KEY)
    value = mix.value if mix is not None else 0.0
    if mix_delta is not None:
        key(EXPRESSION_MIX_KEY, identity + mix_delta, value, 0.0, 1.0)
    else:
        f = np.asarray(coefficients if fitted is None else fitted, np.float64).ravel()
        key(EXPRESSION_MIX_KEY, model.shape_points(shape if np.size(shape) else None, f if f.size else None),
            value, 0.0, 1.0)
    neutral = blocks.get(NEUTRAL_IDENTITY_KEY)
    key(NEUTRAL_IDENTITY_KEY, model.shape_points(None, np.zeros(e.rank)), neutral.value if neutral else 0.0, 0.0, 1.0)
    if model.parts:
        write_part_keys(obj, model, shape, fitted)


SAMPLE_KEY_PREFIX = "sample "


def write_sample_keys(obj, model, samples, best) -> list:
    """Shape keys ``sample 01`` … of posterior samples' identities (their shape coefficients, no
    expression: relative to *Basis*, so with expression keys on, key value 1 = that sample's
    identity with the fitted expression), each in the placed frame of the fit ``best``
    (``core.uncertainty.posterior.placed_points``: turned by the sample's pose relative to the best's,
    so the object's transform shows it as it lies over the photo). ``samples``:
    ``{"shape": […], "pose": [yaw, pitch, roll, scaling]}`` (a bare coefficient list: the
    best's pose). Replaces earlier sample keys. Returns their names."""
    if obj.data.shape_keys is None:
        obj.shape_key_add(name="Basis", from_mix=False)
    blocks = obj.data.shape_keys.key_blocks
    for kb in [kb for kb in blocks if kb.name.startswith(SAMPLE_KEY_PREFIX)]:
        obj.shape_key_remove(kb)
    names = []
    zeros = np.zeros(model.expression.rank) if model.has_expression else None

    def identity(shape):
        return model.shape_points(shape if np.size(shape) else None, zeros)
    best_points = identity(best.momo.shape)
    for i, sample in enumerate(samples):
        shape, pose = (sample["shape"], sample["pose"]) if isinstance(sample, dict) else (sample, None)
        pose = best.pose if pose is None else Pose(pose[3], best.pose.translation, yaw=pose[0], pitch=pose[1],
                                                   roll=pose[2])
        name = f"{SAMPLE_KEY_PREFIX}{i + 1:02d}"
        kb = obj.shape_key_add(name=name, from_mix=False)
        kb.data.foreach_set("co", np.asarray(placed_points(identity(shape), pose, best.pose, best_points),
                                             np.float32).ravel())
        kb.slider_min, kb.slider_max, kb.value = 0.0, 1.0, 0.0
        names.append(name)
    return names
