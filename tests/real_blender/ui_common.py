"""What the real-UI session scripts share (they run inside Blender under Xvfb): the main 3D
view, real X input with xdotool, window → screen coordinates, screenshots."""
import os
import resource
import subprocess
import time

import bpy


def cheap_viewport_aa():
    """The 3D view's anti-aliasing at FXAA instead of the default 8 progressive samples: under
    software OpenGL every change of the view is then one redraw (≈ 0.4–0.7 s of CPU at 1280×800)
    instead of eight (≈ 2 s), most of a session's cost. The preference is left unmarked (not
    "unsaved"), as if the user had chosen it, so the fast live view's checks (AA off during a fit,
    this value after it, nothing marked unsaved) are unchanged."""
    prefs = bpy.context.preferences
    prefs.system.viewport_aa = "FXAA"
    prefs.is_dirty = False


def view3d():
    win = bpy.context.window_manager.windows[0]
    area = max((a for a in win.screen.areas if a.type == "VIEW_3D"), key=lambda a: a.width * a.height)
    region = next(r for r in area.regions if r.type == "WINDOW")
    return win, area, region


def _is_black(path):
    img = bpy.data.images.load(path)
    try:
        import numpy as np
        px = np.empty(len(img.pixels), np.float32)
        img.pixels.foreach_get(px)
        return float(px.reshape(-1, 4)[:, :3].max()) == 0.0
    finally:
        bpy.data.images.remove(img)


def _x_capture(path):
    """The X display's pixels (xwd -root), as a PNG written through Blender's image API."""
    import shutil
    import struct
    import subprocess
    import numpy as np
    if shutil.which("xwd") is None:
        return False
    data = subprocess.run(["xwd", "-root", "-silent"], capture_output=True, timeout=30).stdout
    h = struct.unpack(">25I", data[:100])
    header, w, hh, bytes_per_line, ncolors = h[0], h[4], h[5], h[12], h[19]
    off = header + ncolors * 12
    px = np.frombuffer(data[off:off + bytes_per_line * hh], np.uint8).reshape(hh, bytes_per_line)
    px = px[:, :w * 4].reshape(hh, w, 4)[::-1, :, [2, 1, 0]].astype(np.float32) / 255.0   # BGRX, top row first
    img = bpy.data.images.new("x_capture", w, hh)
    rgba = np.concatenate([px, np.ones((hh, w, 1), np.float32)], axis=2)
    img.pixels.foreach_set(rgba.ravel())
    img.filepath_raw, img.file_format = path, "PNG"
    img.save()
    bpy.data.images.remove(img)
    return True


def screenshot(out_dir, name, shots=None):
    """Blender's own screenshot; where it reads back black (Blender 4.3 on Mesa's llvmpipe reads
    the window's front buffer as zeros although the window shows the UI), the X display's pixels."""
    win, area, region = view3d()
    path = os.path.join(out_dir, name)
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        bpy.ops.screen.screenshot(filepath=path)
    if _is_black(path):
        _x_capture(path)
    if shots is not None:
        shots.append(path)
    return path


class StepClock:
    """Wall and CPU seconds of each step (CPU: Blender's threads — llvmpipe draws in them — and its
    waited-for workers), kept in the session's result to see where a session's time goes."""

    def __init__(self):
        self.wall, self.cpu = time.time(), self._cpu()

    @staticmethod
    def _cpu():
        own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return own.ru_utime + own.ru_stime, children.ru_utime + children.ru_stime

    def lap(self, name):
        """[name, wall s, Blender CPU s, workers' CPU s] since the last lap."""
        wall, (own, children) = time.time(), self._cpu()
        row = [name, round(wall - self.wall, 2), round(own - self.cpu[0], 2), round(children - self.cpu[1], 2)]
        self.wall, self.cpu = wall, (own, children)
        return row


def xdotool(*args):
    subprocess.run(["xdotool", *map(str, args)], check=True, timeout=20)


def screen_xy(win, x, y):
    """Window coordinates (origin bottom-left) → X screen coordinates (origin top-left)."""
    return win.x + x, win.y + win.height - y




def run_steps(steps, out_dir, prefix, shots, wait_ticks=5, no_wait=("fit_wait",), quick=()):
    """Drive a session from a Blender timer: ``steps`` = [(name, step, repeat)] — a step is called
    again while it returns True (at most ``repeat`` more ticks); ``None`` takes the screenshot
    ``PREFIX_<name without 'shot_'>.png``; the step named "quit" ends the timer. Between steps the
    UI gets ``wait_ticks`` ticks of 0.1 s to redraw and handle the X events; one tick after the
    steps named in ``quick`` (no X event sent, no screenshot next), none after ``no_wait``. An
    exception prints a traceback and ends Blender with status 1."""
    import json
    import sys
    import traceback
    state = {"step": 0, "wait": 0, "tries": 0}
    clock, laps = StepClock(), []

    def tick():
        try:
            if state["wait"] > 0:
                state["wait"] -= 1
                return 0.1
            name, step, repeat = steps[state["step"]]
            if name == "quit":            # before the step: quitting may end Python at once
                with open(os.path.join(out_dir, f"{prefix}_steps.json"), "w") as f:
                    json.dump(laps, f)
            if step is None:
                screenshot(out_dir, f"{prefix}_{name[5:]}.png", shots)
                again = False
            else:
                again = bool(step()) and state["tries"] < repeat
            if not again:
                laps.append(clock.lap(name))
            if name == "quit":
                return None
            state["tries"] = state["tries"] + 1 if again else 0
            state["step"] += 0 if again else 1
            state["wait"] = 0 if name in no_wait else 1 if name in quick and not again else wait_ticks
            return 0.1
        except Exception:
            traceback.print_exc()
            sys.stderr.flush()
            os._exit(1)
    bpy.app.timers.register(tick, first_interval=1.0, persistent=True)


def import_face_for_photo(model, photo, components=8):
    """The add-on enabled, an empty scene with the model's face, the photo as the Fit panel's
    image, ``components`` shape and colour components, the sidebar open."""
    import addon_utils
    addon_utils.enable("momo_prt", default_set=True)
    win, area, region = view3d()
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        for ob in list(bpy.data.objects):
            bpy.data.objects.remove(ob)
        bpy.ops.momo_prt.import_model("EXEC_DEFAULT", True, filepath=model)
        s = bpy.context.scene.momo_prt
        s.fit_image = photo
        s.fit_shape_components, s.fit_color_components = components, components
        area.spaces.active.show_region_ui = True
