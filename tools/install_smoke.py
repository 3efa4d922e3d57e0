"""Install an extension zip into a throwaway Blender user folder and import a model with it.

    BLENDER_USER_RESOURCES=$(mktemp -d) python tools/install_smoke.py ZIP MODEL.h5

Run with a Python that has ``bpy`` but not h5py, scipy or embreex, so that the bundled
wheels are what gets imported. Prints one JSON line with what it found.
"""
import json
import sys

import bpy

zip_path, model_path = sys.argv[1], sys.argv[2]
result = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
modules = [a.module for a in bpy.context.preferences.addons]
out = {"operator_result": sorted(result), "enabled": "bl_ext.user_default.momo_prt" in modules}
if out["enabled"]:
    import embreex
    import h5py
    import scipy
    out["h5py"] = h5py.__file__
    out["scipy"] = scipy.__file__
    out["embreex"] = embreex.__file__
    import importlib
    raycast = importlib.import_module("bl_ext.user_default.momo_prt.blender.raycast")
    out["ray_method"] = raycast.resolve_method("auto")
    caster = raycast._caster(out["ray_method"], [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    out["ray_hits"] = caster.hits([[0.2, 0.2, 1], [0.2, 0.2, 1]], [[0, 0, -1], [0, 0, 1]]).tolist()
    # (no factory reset here: it would also reset the preferences and disable the add-on)
    out["import_result"] = sorted(bpy.ops.momo_prt.import_model(filepath=model_path))
    obj = bpy.context.active_object
    out["object"] = obj.name if obj else None
    out["vertices"] = len(obj.data.vertices) if obj else 0
    out["face_module"] = type(obj.momo_prt).__module__ if obj else None
print("SMOKE " + json.dumps(out))
