"""Run inside a real Blender UI (Xvfb): the photo's landmarks — detect, drag one with the real
mouse, undo/redo with real keys, write the TLMS, fit from the scene's landmarks.

    blender --factory-startup FILE.blend -P ui_landmarks_session.py -- MODEL.h5 PHOTO.png OUT_DIR

Driven by ``bpy.app.timers``; mouse and keys are real X events (xdotool). Writes screenshots
and ``OUT_DIR/landmarks_result.json``; an exception prints a traceback and exits with 1.
"""
import json
import os
import sys

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ui_common import import_face_for_photo, run_steps, screen_xy, view3d, xdotool  # noqa: E402

args = sys.argv[sys.argv.index("--") + 1:]
MODEL, PHOTO, OUT = args[0], args[1], args[2]
os.makedirs(OUT, exist_ok=True)
bpy.context.preferences.view.show_splash = False
result = {"version": list(bpy.app.version), "screenshots": []}
NAME = "center.nose.tip"


def override():
    win, area, region = view3d()
    return bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region)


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
    result["screen_positions"] = {o.momo_prt.landmark: on_screen(o) for o in photo_landmarks.landmark_objects()}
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


def step_fit_start():
    face = bpy.data.objects["face"]
    with override():
        bpy.ops.object.select_all(action="DESELECT")
        face.select_set(True)
        bpy.context.view_layer.objects.active = face
        result["fit_invoke"] = sorted(bpy.ops.momo_prt.fit("INVOKE_DEFAULT", iterations=300))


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


def step_show_keys():
    """The face active, the Properties editor on Object Data: its shape keys in view."""
    face = bpy.data.objects["face"]
    with override():
        bpy.ops.object.select_all(action="DESELECT")
    face.select_set(True)
    bpy.context.view_layer.objects.active = face
    win = bpy.context.window_manager.windows[0]
    for area in win.screen.areas:
        if area.type == "PROPERTIES":
            area.spaces.active.context = "DATA"
            area.tag_redraw()


def step_quit():
    result["completed"] = True
    with open(os.path.join(OUT, "landmarks_result.json"), "w") as f:
        json.dump(result, f)
    bpy.ops.wm.quit_blender()


# (name, step, repeat while it returns True — at most this many ticks)
STEPS = [("setup", step_setup, 0), ("detect", step_detect, 0), ("tab", step_tab, 12),
         ("scroll", step_scroll_sidebar, 0), ("shot_detected", None, 0),
         ("select", step_select, 0), ("move_tool", step_move_tool, 0), ("drag", step_drag, 0),
         ("after_drag", step_after_drag, 0), ("shot_dragged", None, 0), ("undo", step_undo, 0),
         ("after_undo", step_after_undo, 0), ("after_redo", step_after_redo, 0), ("fit_start", step_fit_start, 0),
         ("fit_wait", step_fit_wait, 1200), ("shot_fit", None, 0), ("show_keys", step_show_keys, 0),
         ("shot_shape_keys", None, 0), ("quit", step_quit, 0)]


run_steps(STEPS, OUT, "ui_landmarks", result["screenshots"], wait_ticks=5)
