"""Run inside a real Blender: enable the legacy add-on 'momo_prt' and import a model.

    blender -b --factory-startup -P enable_and_import.py -- MODEL.h5 [BAD.h5]
"""
import json
import sys

import addon_utils
import bpy

args = sys.argv[sys.argv.index("--") + 1:]
out = {"version": list(bpy.app.version)}
addon_utils.enable("momo_prt", default_set=True)
out["enabled"] = "momo_prt" in bpy.context.preferences.addons
out["in_import_menu"] = any(getattr(f, "__name__", "") == "menu_import"
                            for f in bpy.types.TOPBAR_MT_file_import._dyn_ui_initialize())
for ob in list(bpy.data.objects):
    bpy.data.objects.remove(ob)
res = bpy.ops.momo_prt.import_model(filepath=args[0])
obj = bpy.context.active_object
out["import"] = sorted(res)
out["vertices"] = len(obj.data.vertices)
out["landmark_groups"] = sum(vg.name.startswith("lm:") for vg in obj.vertex_groups)
obj.momo_prt.shape[0].value = 1.5
import numpy as np  # noqa: E402
buf = np.empty(len(obj.data.vertices) * 3, np.float32)
obj.data.vertices.foreach_get("co", buf)
out["moved_vertex0"] = buf[:3].tolist()
if len(args) > 1:
    n = len(bpy.data.objects)
    try:
        bpy.ops.momo_prt.import_model(filepath=args[1])
        out["bad"] = "no error"
    except RuntimeError as e:
        out["bad"] = str(e).strip().splitlines()[-1]
    out["objects_unchanged"] = len(bpy.data.objects) == n
print("RESULT " + json.dumps(out))
sys.stdout.flush()
