"""Inside a real Blender UI (Xvfb): the modal fit's speed, live-view rate and input latency.

    blender --factory-startup EMPTY.blend -P bench/ui_fit_session.py -- MODEL IMAGE TLMS ITERATIONS SEED OUT.json

Started by ``bench/ui_fit.py``. Imports the face, looks through the camera, starts
``momo_prt.fit('INVOKE_DEFAULT')`` as the Fit button does, and records on a 20 ms timer the
status line (phase, count); a depsgraph handler records every update of the face's mesh (the
live view); during the image chain a separate process presses a real key (xdotool, the J key)
at random moments about once a second and notes when it sent each, and a small modal operator
notes when Blender handles it. (Sent from outside Blender's loop: a key sent from a timer in
the loop would never arrive while Blender draws, and the latency would miss the draws.) After
the fit, a second fit is started and cancelled with a real ESC, sent the same way at a random
moment in the second second of the image chain: the time until the job has ended.
"""
import json
import os
import subprocess
import sys
import time
import traceback

import addon_utils
import bpy

MODEL, IMAGE, TLMS, ITERATIONS, SEED, OUT = sys.argv[sys.argv.index("--") + 1:]
bpy.context.preferences.view.show_splash = False
if os.environ.get("MOMO_BENCH_VIEWPORT_AA"):        # Preferences > Viewport > Anti-Aliasing
    bpy.context.preferences.system.viewport_aa = os.environ["MOMO_BENCH_VIEWPORT_AA"]
log_aa = bpy.context.preferences.system.viewport_aa + (" + Fast Live View" if os.environ.get("MOMO_BENCH_FAST_VIEW", "1") == "1"
                                                       else "")
log = {"version": list(bpy.app.version), "viewport_aa": log_aa, "draws": [], "cpu": [], "samples": [], "mesh_updates": [], "keys_sent": [], "keys_handled": []}
state = {"step": "start", "keys": None, "esc": None, "esc_sent": None}
KEYS_LOG, ESC_LOG = OUT + ".keys", OUT + ".esc"
for _path in (KEYS_LOG, ESC_LOG):       # an earlier run's
    if os.path.exists(_path):
        os.remove(_path)


class BENCH_OT_key_log(bpy.types.Operator):
    """Notes when Blender handles a J key press (the fit's modal handler passes it on)."""
    bl_idname = "momo_bench.key_log"
    bl_label = "Key log"

    def invoke(self, context, event):
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "J" and event.value == "PRESS":
            log["keys_handled"].append(time.time())
            return {"RUNNING_MODAL"}
        return {"FINISHED"} if state["step"] == "quit" else {"PASS_THROUGH"}


def on_depsgraph(scene, depsgraph):
    for u in depsgraph.updates:
        if isinstance(u.id, bpy.types.Mesh) and u.is_updated_geometry:
            log["mesh_updates"].append(time.time())
            return


def on_draw():
    log["draws"].append(time.time())


def on_editor_draw(name):
    """Counts the redraws of another editor's main region (which editors a live update redraws)."""
    log.setdefault("editor_draws", {}).setdefault(name, []).append(time.time())


EDITORS = (("SpaceView3D", "UI"), ("SpaceView3D", "HEADER"), ("SpaceProperties", "WINDOW"),
           ("SpaceOutliner", "WINDOW"), ("SpaceDopeSheetEditor", "WINDOW"), ("SpaceFileBrowser", "WINDOW"))


def cpu_seconds():
    """This process's CPU time (all threads: the UI, drawing; not the worker)."""
    t = os.times()
    return t.user + t.system


def view3d():
    win = bpy.context.window_manager.windows[0]
    area = max((a for a in win.screen.areas if a.type == "VIEW_3D"), key=lambda a: a.width * a.height)
    return win, area, next(r for r in area.regions if r.type == "WINDOW")


def xdotool(*args):
    return subprocess.Popen(["xdotool", *map(str, args)])


# a key pressed at random moments, from its own process: "python3 -c SENDER KEY PAUSE SPREAD COUNT LOG"
SENDER = """
import random, subprocess, sys, time
key, pause, spread, count, out = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
rng = random.Random()
for _ in range(count):
    time.sleep(pause + spread * rng.random())
    sent = time.time()
    subprocess.run(["xdotool", "key", key])
    with open(out, "a") as f:
        f.write(repr(sent) + chr(10))
"""


def key_sender(key, pause, spread, count, path):
    return subprocess.Popen(["python3", "-c", SENDER, key, str(pause), str(spread), str(count), path])


def sent_times(path):
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [float(x) for x in f.read().split()]


def start_fit(iterations):
    win, area, region = view3d()
    s = bpy.context.scene.momo_prt
    s.fit_image, s.fit_landmarks, s.fit_iterations, s.fit_seed = IMAGE, TLMS, int(iterations), int(SEED)
    s.fit_landmark_iterations = 200
    s.fit_shape_components, s.fit_color_components = 10, 10
    s.fit_fast_view = os.environ.get("MOMO_BENCH_FAST_VIEW", "1") == "1"
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        return sorted(bpy.ops.momo_prt.fit("INVOKE_DEFAULT"))


def tick():
    """One tick of the session's state machine (a Blender timer): the steps of a measured fit in
    order, kept in one function so that the timer sees every transition in one place."""
    try:
        now = time.time()
        step = state["step"]
        st = bpy.context.window_manager.momo_prt if step != "start" else None
        if step == "start":
            addon_utils.enable("momo_prt", default_set=True)
            bpy.utils.register_class(BENCH_OT_key_log)
            bpy.app.handlers.depsgraph_update_post.append(on_depsgraph)
            bpy.types.SpaceView3D.draw_handler_add(on_draw, (), "WINDOW", "POST_PIXEL")
            for space, region_type in EDITORS:
                try:
                    getattr(bpy.types, space).draw_handler_add(on_editor_draw, (f"{space}.{region_type}",),
                                                               region_type, "POST_PIXEL")
                except (TypeError, ValueError, AttributeError):
                    pass
            from momo_prt.operators import jobs
            cancel_now = jobs.JobOperator._cancel_now

            def timed_cancel(self, context):     # measurement only: when ESC's handling began and ended
                log["esc_begun"] = time.time()
                try:
                    return cancel_now(self, context)
                finally:
                    log["esc_handled"] = time.time()
            jobs.JobOperator._cancel_now = timed_cancel
            win, area, region = view3d()
            with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
                for ob in list(bpy.data.objects):
                    bpy.data.objects.remove(ob)
                bpy.ops.momo_prt.import_model("EXEC_DEFAULT", filepath=MODEL)
                bpy.ops.momo_bench.key_log("INVOKE_DEFAULT")
            area.spaces.active.show_region_ui = True
            area.spaces.active.shading.color_type = "VERTEX"
            x, y = win.x + area.x + area.width // 2, win.y + win.height - (area.y + area.height // 2)
            xdotool("mousemove", x, y).wait()
            state["step"] = "fit"
            return 1.0
        if step == "fit":
            log["invoke"] = start_fit(ITERATIONS)
            area = view3d()[1]
            area.spaces.active.region_3d.view_perspective = "CAMERA"
            log["t_start"] = now
            state["step"] = "running"
            return 0.02
        if step == "running":
            log["samples"].append([now, st.status_text, st.progress])
            log["cpu"].append([now, cpu_seconds()])
            if not st.is_running:
                if state["keys"] is not None:
                    state["keys"].kill()
                    state["keys"].wait()
                log["keys_sent"] = sent_times(KEYS_LOG)
                log["t_end"] = now
                log["fit_rps"] = bpy.data.objects["face"].momo_prt.fit_rps
                log["fit_iterations"] = bpy.data.objects["face"].momo_prt.fit_iterations
                state["step"] = "esc_fit"
                return 0.5
            if st.status_text.startswith("fitting") and state["keys"] is None:
                state["keys"] = key_sender("j", 0.6, 0.8, 100000, KEYS_LOG)
            return 0.02
        if step == "esc_fit":
            start_fit(100000)
            state["step"] = "esc_wait"
            return 0.02
        if step == "esc_wait":
            if st.status_text.startswith("fitting") and state["esc_sent"] is None:
                state.setdefault("fitting_since", now)
                if state["esc"] is None:       # ESC at a random moment 1-2 s into the image chain
                    state["esc"] = key_sender("Escape", 1.0, 1.0, 1, ESC_LOG)
                if sent_times(ESC_LOG):
                    state["esc_sent"] = sent_times(ESC_LOG)[0]
            elif state["esc_sent"] is None and not st.is_running and sent_times(ESC_LOG):
                state["esc_sent"] = sent_times(ESC_LOG)[0]     # ended before this timer saw the log
                return 0.005
            elif state["esc_sent"] is not None and not st.is_running:
                # handled when the operator has kept the best and ended (noted by the wrapper
                # below), not when this timer runs: Blender redraws the changed scene in between
                log["esc_seconds"] = log.get("esc_handled", now) - state["esc_sent"]
                log["esc_own_seconds"] = log.get("esc_handled", now) - log.get("esc_begun", now)
                log["esc_kept_iterations"] = bpy.data.objects["face"].momo_prt.fit_iterations
                state["step"] = "quit"
            return 0.005
        if step == "quit":
            with open(OUT, "w") as f:
                json.dump(log, f)
            bpy.ops.wm.quit_blender()
            return None
    except Exception:
        traceback.print_exc()
        sys.stderr.flush()
        os._exit(1)


bpy.app.timers.register(tick, first_interval=1.0)
