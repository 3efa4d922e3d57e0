"""Run inside a real Blender: Cycles PRT bake of a model vs the BVH ray caster, and the batched
(Geometry Nodes) BVH casts vs per-ray BVHTree casts (prints RESULT json)."""
import sys, numpy as np, addon_utils, json
addon_utils.enable("momo_prt", default_set=True)
from momo_prt.blender import cycles_bake, raycast
from momo_prt.core.files.model_io import read_model
from momo_prt.core.model.mesh import vertex_normals
m = read_model(sys.argv[sys.argv.index("--")+1])
n = vertex_normals(m.points, m.triangles)
cyc = cycles_bake.bake_transfer(m.points, m.triangles, samples=64, bands=3)
import bpy
before = (len(bpy.data.objects), len(bpy.data.meshes), len(bpy.data.node_groups), len(bpy.data.collections))
bvh = raycast.bake_transfer(m.points, m.triangles, n, samples=256, bands=3)
after = (len(bpy.data.objects), len(bpy.data.meshes), len(bpy.data.node_groups), len(bpy.data.collections))
# ray for ray (the transfer sums may differ in the last bit between two BLAS calls)
dirs = raycast.sphere_directions(256)
batch_vis = raycast.visibility(m.points, m.triangles, n, dirs, method="batch")
loop_vis = raycast.visibility(m.points, m.triangles, n, dirs, method="loop")
print("RESULT", json.dumps({"rms": float(np.sqrt(((cyc-bvh)**2).mean())), "t0": [float(cyc[:,0].mean()), float(bvh[:,0].mean())],
                            "batch_equals_loop": bool(np.array_equal(batch_vis, loop_vis)), "clean": before == after,
                            "version": list(bpy.app.version)}))
