"""Run inside a real Blender UI (Xvfb): photo → landmarks → modal fit → Bake Photo Texture →
the face relit by another light (a sun from the side instead of the fitted SH world) in the
viewport (Material Preview) and in Cycles and EEVEE renders.

    blender --factory-startup FILE.blend -P ui_texture_session.py -- MODEL.h5 PHOTO.png OUT_DIR

Writes screenshots, the renders ``texture_cycles.png`` / ``texture_eevee.png`` and
``OUT_DIR/texture_result.json``; an exception prints a traceback and exits with 1.
"""
import json
import math
import os
import sys

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ui_common import import_face_for_photo, run_steps, view3d  # noqa: E402

args = sys.argv[sys.argv.index("--") + 1:]
MODEL, PHOTO, OUT = args[0], args[1], args[2]
os.makedirs(OUT, exist_ok=True)
bpy.context.preferences.view.show_splash = False
result = {"version": list(bpy.app.version), "screenshots": []}


def override():
    win, area, region = view3d()
    return bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region)


def face():
    return bpy.data.objects["face"]


def step_setup():
    import_face_for_photo(MODEL, PHOTO)
    with override():
        result["detect"] = sorted(bpy.ops.momo_prt.detect_landmarks("EXEC_DEFAULT", True))


def step_fit_start():
    with override():
        bpy.ops.object.select_all(action="DESELECT")
        face().select_set(True)
        bpy.context.view_layer.objects.active = face()
        result["fit_invoke"] = sorted(bpy.ops.momo_prt.fit("INVOKE_DEFAULT", iterations=300))


def step_fit_wait():
    if bpy.context.window_manager.momo_prt.is_running:
        return True
    result["fit_iterations"] = face().momo_prt.fit_iterations
    return False


def step_bake():
    with override():
        bpy.ops.object.select_all(action="DESELECT")
        face().select_set(True)
        bpy.context.view_layer.objects.active = face()
        result["bake"] = sorted(bpy.ops.momo_prt.bake_photo_texture("EXEC_DEFAULT", True, size=512))
        # hide the landmark points and the photo: the face alone, through the fitted camera
        for ob in bpy.context.scene.objects:
            if ob.type == "EMPTY":
                ob.hide_set(True)
        space = view3d()[1].spaces.active
        space.shading.type = "SOLID"
        space.shading.color_type = "TEXTURE"
        space.region_3d.view_perspective = "PERSP"
        bpy.ops.view3d.view_axis(type="FRONT")        # the face looks along −y: the front view
        bpy.ops.view3d.view_selected()
    result["material"] = face().data.materials[0].name
    result["uv_maps"] = [uv.name for uv in face().data.uv_layers]


def step_relight():
    """Another light than the fitted one: a sun from the subject's right, a dim grey world."""
    scene = bpy.context.scene
    sun_data = bpy.data.lights.new("side sun", "SUN")
    sun_data.energy = 4.0
    sun = bpy.data.objects.new("side sun", sun_data)
    scene.collection.objects.link(sun)
    sun.rotation_euler = (math.radians(80), 0.0, math.radians(-70))     # from −x (image left), low
    world = bpy.data.worlds.new("dim grey")
    world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (0.05, 0.05, 0.05, 1.0)
    scene.world = world
    space = view3d()[1].spaces.active
    space.shading.type = "MATERIAL"
    space.shading.use_scene_lights = True
    space.shading.use_scene_world = True


def _render(engine, name):
    scene = bpy.context.scene
    scene.render.engine = engine
    scene.render.resolution_x = scene.render.resolution_y = 768
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    # only the face: a render border around its projection (the camera sees the whole photo)
    from bpy_extras.object_utils import world_to_camera_view
    obj = face()
    mw = obj.matrix_world
    pts = [world_to_camera_view(scene, scene.camera, mw @ v.co) for v in list(obj.data.vertices)[::7]]
    xs, ys = [p.x for p in pts], [p.y for p in pts]
    m = 0.1 * max(max(xs) - min(xs), max(ys) - min(ys))
    scene.render.use_border = scene.render.use_crop_to_border = True
    scene.render.border_min_x, scene.render.border_max_x = max(0.0, min(xs) - m), min(1.0, max(xs) + m)
    scene.render.border_min_y, scene.render.border_max_y = max(0.0, min(ys) - m), min(1.0, max(ys) + m)
    if engine == "CYCLES":
        scene.cycles.samples = 32
        scene.cycles.device = "CPU"
        scene.cycles.use_denoising = False       # Debian builds Cycles without OpenImageDenoise
    path = os.path.join(OUT, name)
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    result.setdefault("renders", {})[engine] = path


def step_render_cycles():
    _render("CYCLES", "texture_cycles.png")


def step_render_eevee():
    from momo_prt.blender.compat import eevee_engine
    _render(eevee_engine(), "texture_eevee.png")


def step_show_photo_texture():
    with override():
        result["show_photo"] = sorted(bpy.ops.momo_prt.show_texture("EXEC_DEFAULT", True, kind="PHOTO"))


def step_quit():
    result["completed"] = True
    with open(os.path.join(OUT, "texture_result.json"), "w") as f:
        json.dump(result, f)
    bpy.ops.wm.quit_blender()


# (name, step, repeat while it returns True — at most this many ticks)
STEPS = [("setup", step_setup, 0), ("fit_start", step_fit_start, 0), ("fit_wait", step_fit_wait, 1200),
         ("bake", step_bake, 0), ("shot_baked", None, 0), ("relight", step_relight, 0), ("shot_relit", None, 0),
         ("render_cycles", step_render_cycles, 0), ("render_eevee", step_render_eevee, 0),
         ("show_photo", step_show_photo_texture, 0), ("shot_photo", None, 0), ("quit", step_quit, 0)]


run_steps(STEPS, OUT, "ui_texture", result["screenshots"], wait_ticks=8)
