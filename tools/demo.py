"""./run demo — the main job (for now): build the synthetic face, import it into Blender, render it.

    .venv/bin/python tools/demo.py [--out out/demo] [--level medium] [--seed 0] [--samples 32]

Writes into --out: face.h5 and face_deluminated.h5 (the built-in model pair),
demo.blend (the mean face and a random face, camera, light), face_workbench.png
(Solid shading with the albedo attribute) and face_cycles.png (Cycles, sun light),
then prints where everything is.
"""
from __future__ import annotations

import argparse
import importlib.util
import math
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def load_addon():
    spec = importlib.util.spec_from_file_location("momo_prt", os.path.join(ROOT, "__init__.py"),
                                                  submodule_search_locations=[ROOT])
    mod = importlib.util.module_from_spec(spec)
    sys.modules["momo_prt"] = mod
    spec.loader.exec_module(mod)
    return mod


def log(msg):
    print(f"[demo] {msg}", file=sys.stderr, flush=True)


def setup_scene(bpy, width, height):
    sc = bpy.context.scene
    cam_data = bpy.data.cameras.new("Camera")
    cam_data.lens, cam_data.sensor_width = 85.0, 36.0
    cam = bpy.data.objects.new("Camera", cam_data)
    cam.location = (0.1, -1.05, 0.0)
    cam.rotation_euler = (math.pi / 2, 0.0, 0.0)   # looks along +y, up +z
    sc.collection.objects.link(cam)
    sc.camera = cam
    sun_data = bpy.data.lights.new("Sun", "SUN")
    sun_data.energy = 4.0
    sun = bpy.data.objects.new("Sun", sun_data)
    sun.rotation_euler = (math.radians(60), math.radians(-25), math.radians(-20))
    sc.collection.objects.link(sun)
    world = bpy.data.worlds.new("World")
    world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
    bg.inputs["Color"].default_value = (0.25, 0.25, 0.25, 1.0)
    sc.world = world
    sc.render.resolution_x, sc.render.resolution_y = width, height
    sc.render.resolution_percentage = 100
    sc.render.image_settings.file_format = "PNG"
    sc.view_settings.view_transform = "Standard"   # show linear albedo without a filmic curve


def render(bpy, engine, path, samples):
    sc = bpy.context.scene
    sc.render.engine = engine
    if engine == "BLENDER_WORKBENCH":
        sh = sc.display.shading
        sh.light = "STUDIO"
        sh.color_type = "VERTEX"        # the albedo colour attribute
    else:
        sc.cycles.device = "CPU"
        sc.cycles.samples = samples
        sc.cycles.use_adaptive_sampling = False
        sc.cycles.use_denoising = False
    sc.render.filepath = path
    t = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    return time.perf_counter() - t


def main(argv=None):
    ap = argparse.ArgumentParser(description="momo_prt demo: synthetic face → Blender → renders")
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "demo"))
    ap.add_argument("--level", default="medium", choices=("low", "medium", "high"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--samples", type=int, default=32, help="Cycles samples per pixel")
    args = ap.parse_args(argv)
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)

    import bpy
    addon = load_addon()
    from momo_prt.blender.raycast import ambient_occlusion
    from momo_prt.core.model_io import read_model
    from momo_prt.core.synthetic import write_synthetic

    t0 = time.perf_counter()
    log(f"building the synthetic face (level {args.level}, seed {args.seed}) with ray-cast ambient occlusion …")
    paths = write_synthetic(out, args.level, args.seed, ambient_occlusion)
    model = read_model(paths["face"])
    log(f"  {model.n_vertices} vertices, {model.shape.rank} shape / {model.color.rank} colour modes, "
        f"{len(model.landmarks)} landmarks in {time.perf_counter() - t0:.1f} s")

    addon.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.momo_prt.import_model(filepath=paths["face"])
    mean_face = bpy.context.active_object
    mean_face.name = "mean face"
    bpy.ops.momo_prt.import_model(filepath=paths["face"])
    random_face = bpy.context.active_object
    random_face.name = "random face"
    random_face.location.x = 0.2
    bpy.ops.momo_prt.random_face(seed=args.seed + 1)
    setup_scene(bpy, 960, 600)
    blend = os.path.join(out, "demo.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)

    log("rendering with Workbench …")
    t_wb = render(bpy, "BLENDER_WORKBENCH", os.path.join(out, "face_workbench.png"), args.samples)
    log(f"rendering with Cycles ({args.samples} samples, CPU) …")
    t_cy = render(bpy, "CYCLES", os.path.join(out, "face_cycles.png"), args.samples)
    addon.unregister()
    print(f"""
momo_prt demo finished in {time.perf_counter() - t0:.1f} s
  model (with baked-in occlusion): {paths['face']}
  deluminated model (albedo):      {paths['deluminated']}
  Blender scene:                   {blend}
  Workbench render ({t_wb:.1f} s):      {os.path.join(out, 'face_workbench.png')}
  Cycles render ({t_cy:.1f} s):         {os.path.join(out, 'face_cycles.png')}
Open the scene with:  blender {blend}""")


if __name__ == "__main__":
    main()
