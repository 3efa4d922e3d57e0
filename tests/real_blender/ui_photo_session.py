"""Run inside a real Blender UI (Xvfb), from a photo to a relit asset: the photo's landmarks —
detect, drag one with the real mouse, undo/redo with real keys, write the TLMS —, a modal fit
from the scene's landmarks, then Bake Photo Texture and the face relit by another light (a sun
from the side instead of the fitted SH world) in the viewport (Material Preview) and in Cycles
and EEVEE renders.

    blender --factory-startup FILE.blend -P ui_photo_session.py -- MODEL.h5 PHOTO.png OUT_DIR

Driven by ``bpy.app.timers``; mouse and keys are real X events (xdotool). Writes screenshots,
the renders ``texture_cycles.png`` / ``texture_eevee.png`` and ``OUT_DIR/photo_result.json``;
an exception prints a traceback and exits with 1.
"""
import json
import math
import os
import sys

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ui_common import cheap_viewport_aa, import_face_for_photo, run_steps, screen_xy, view3d, xdotool  # noqa: E402

args = sys.argv[sys.argv.index("--") + 1:]
MODEL, PHOTO, OUT = args[0], args[1], args[2]
os.makedirs(OUT, exist_ok=True)
bpy.context.preferences.view.show_splash = False
result = {"version": list(bpy.app.version), "screenshots": []}
cheap_viewport_aa()
NAME = "center.nose.tip"


def override():
    win, area, region = view3d()
    return bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region)


def face():
    return bpy.data.objects["face"]


def landmark(name=NAME):
    from momo_prt.blender import photo_landmarks
    return next(o for o in photo_landmarks.landmark_objects() if o.momo_prt.landmark == name)


def on_screen(obj):
    """The object's position in X screen coordinates (through the 3D view's own projection)."""
    from bpy_extras.view3d_utils import location_3d_to_region_2d
    win, area, region = view3d()
    bpy.context.view_layer.update()
    p = location_3d_to_region_2d(region, area.spaces.active.region_3d, obj.matrix_world.translation)
    return screen_xy(win, region.x + p.x, region.y + p.y)


def step_setup():
    import_face_for_photo(MODEL, PHOTO)


def step_detect():
    with override():
        result["detect"] = sorted(bpy.ops.momo_prt.detect_landmarks("EXEC_DEFAULT", True))
        bpy.ops.view3d.view_center_camera()
    from momo_prt.blender import photo_landmarks
    result["detected"] = {l.name: list(l.point) for l in photo_landmarks.read()}


def step_tab():
    """Ctrl+wheel (real X events) over the sidebar's tab strip until the Landmarks panel draws."""
    from momo_prt.panels import fit_panel
    cls = fit_panel.MOMO_PRT_PT_landmarks
    if not getattr(cls, "_counting", False):
        original = cls.draw

        def counting(self, context):
            result["landmark_panel_draws"] = result.get("landmark_panel_draws", 0) + 1
            original(self, context)
        cls.draw, cls._counting = counting, True
    win, area, _ = view3d()
    ui = next(r for r in area.regions if r.type == "UI")
    if not result.get("landmark_panel_draws"):
        x, y = screen_xy(win, ui.x + ui.width - 10, ui.y + ui.height // 2)
        xdotool("mousemove", x, y, "keydown", "ctrl", "click", 5, "keyup", "ctrl")
    area.tag_redraw()
    return not result.get("landmark_panel_draws")


def step_scroll_sidebar():
    """Scroll the sidebar (real wheel events) down to the Fit panel's Landmarks sub-panel."""
    win, area, _ = view3d()
    ui = next(r for r in area.regions if r.type == "UI")
    x, y = screen_xy(win, ui.x + ui.width // 2, ui.y + ui.height // 2)
    xdotool("mousemove", x, y, "click", "--repeat", 25, "--delay", 20, 5)


def step_select():
    """A real click on the nose tip selects it (nothing else selected; Blender's Tweak tool)."""
    with override():
        bpy.ops.object.select_all(action="DESELECT")
        bpy.ops.wm.tool_set_by_id(name="builtin.select")
    x, y = on_screen(landmark())
    xdotool("mousemove", x, y, "click", 1)


def step_move_tool():
    """The Move tool: its gizmo sits on the selected point; dragging the gizmo's centre moves the
    point in the view plane (pressing on a point with the Tweak tool would cycle the selection
    through the points nearby)."""
    result["selected_before_drag"] = sorted(o.name for o in bpy.context.selected_objects)
    with override():
        bpy.ops.wm.tool_set_by_id(name="builtin.move")


def step_drag():
    from momo_prt.blender import photo_landmarks
    obj = landmark()
    x, y = on_screen(obj)
    # the named points (the face-mesh points are hidden until Mesh Points shows them)
    result["screen_positions"] = {o.momo_prt.landmark: on_screen(o) for o in photo_landmarks.landmark_objects()
                                  if not o.hide_viewport}
    result["hidden_mesh_points"] = sum(o.hide_viewport for o in photo_landmarks.landmark_objects())
    win = view3d()[0]
    result["window"] = [win.x, win.y, win.width, win.height]
    result["drag_from"] = [x, y]
    xdotool("mousemove", x, y, "mousedown", 1)
    for i in range(1, 9):          # a real drag: the pointer moves in steps with the button held
        xdotool("mousemove", x + 5 * i, y + 3 * i)
    xdotool("mouseup", 1)
    result["drag_to"] = [x + 40, y + 24]


def step_after_drag():
    from momo_prt.blender import photo_landmarks
    result["selected_after_drag"] = sorted(o.name for o in bpy.context.selected_objects)
    result["after_drag"] = {l.name: list(l.point) for l in photo_landmarks.read()}


def step_undo():
    xdotool("key", "ctrl+z")


def step_after_undo():
    from momo_prt.blender import photo_landmarks
    result["after_undo"] = {l.name: list(l.point) for l in photo_landmarks.read()}
    xdotool("key", "ctrl+shift+z")


def step_after_redo():
    from momo_prt.blender import photo_landmarks
    result["after_redo"] = {l.name: list(l.point) for l in photo_landmarks.read()}
    path = os.path.join(OUT, "dragged.tlms")
    with override():
        result["write"] = sorted(bpy.ops.momo_prt.write_landmarks("EXEC_DEFAULT", filepath=path))
    result["tlms"] = path


def select_only_the_face():
    """The face selected and active, nothing else selected (call inside override())."""
    bpy.ops.object.select_all(action="DESELECT")
    face().select_set(True)
    bpy.context.view_layer.objects.active = face()


def step_fit_start():
    bpy.context.scene.momo_prt.fit_segmentation = True        # Fit › Options › Occlusion segmentation
    with override():
        select_only_the_face()
        result["fit_invoke"] = sorted(bpy.ops.momo_prt.fit("INVOKE_DEFAULT", iterations=300, mode_finder_iterations=8))


def step_fit_wait():
    if bpy.context.window_manager.momo_prt.is_running:
        return True
    face = bpy.data.objects["face"]
    result["fit_inputs"] = json.loads(face.momo_prt.fit_inputs)
    result["fit_iterations"] = face.momo_prt.fit_iterations
    result["fit_landmark_error"] = face.momo_prt.fit_landmark_error
    keys = face.data.shape_keys
    result["shape_keys"] = [k.name for k in keys.key_blocks] if keys else []
    result["expression_sliders"] = [c.value for c in face.momo_prt.expression]
    return False


def step_show_segmentation():
    """Inspect › Segmentation: the photo behind the camera with what the fit left out tinted."""
    result["fit_occluded"] = face().momo_prt.fit_occluded
    with override():
        select_only_the_face()
        result["show_segmentation"] = sorted(bpy.ops.momo_prt.show_segmentation("EXEC_DEFAULT", True, show=True))
    cam = bpy.context.scene.camera
    result["background_shown"] = cam.data.background_images[0].image.name if cam else None


def step_hide_segmentation():
    with override():
        result["hide_segmentation"] = sorted(bpy.ops.momo_prt.show_segmentation("EXEC_DEFAULT", True, show=False))


def step_show_keys():
    """The face active, the Properties editor on Object Data: its shape keys in view."""
    with override():
        select_only_the_face()
    win = bpy.context.window_manager.windows[0]
    for area in win.screen.areas:
        if area.type == "PROPERTIES":
            area.spaces.active.context = "DATA"
            area.tag_redraw()


def step_bake():
    with override():
        select_only_the_face()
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
    with open(os.path.join(OUT, "photo_result.json"), "w") as f:
        json.dump(result, f)
    bpy.ops.wm.quit_blender()


# (name, step, repeat while it returns True — at most this many ticks)
STEPS = [("setup", step_setup, 0), ("detect", step_detect, 0), ("tab", step_tab, 12),
         ("scroll", step_scroll_sidebar, 0), ("shot_detected", None, 0),
         ("select", step_select, 0), ("move_tool", step_move_tool, 0), ("drag", step_drag, 0),
         ("after_drag", step_after_drag, 0), ("shot_dragged", None, 0), ("undo", step_undo, 0),
         ("after_undo", step_after_undo, 0), ("after_redo", step_after_redo, 0), ("fit_start", step_fit_start, 0),
         ("fit_wait", step_fit_wait, 1200), ("shot_fit", None, 0), ("show_segmentation", step_show_segmentation, 0),
         ("shot_segmentation", None, 0), ("hide_segmentation", step_hide_segmentation, 0),
         ("show_keys", step_show_keys, 0),
         ("shot_shape_keys", None, 0), ("bake", step_bake, 0), ("shot_baked", None, 0), ("relight", step_relight, 0),
         ("shot_relit", None, 0), ("render_cycles", step_render_cycles, 0), ("render_eevee", step_render_eevee, 0),
         ("show_photo", step_show_photo_texture, 0), ("shot_photo", None, 0), ("quit", step_quit, 0)]


# one tick after the steps that send no X event and are not followed by a screenshot or a drag
QUICK = ("setup", "after_redo", "fit_start", "shot_detected", "shot_dragged", "shot_fit", "shot_segmentation",
         "hide_segmentation", "shot_shape_keys",
         "shot_baked", "shot_relit", "shot_photo", "render_cycles", "render_eevee")
run_steps(STEPS, OUT, "ui_photo", result["screenshots"], wait_ticks=5, quick=QUICK)
