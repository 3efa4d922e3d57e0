"""Run inside a real Blender UI (Xvfb): import a model, open the MoMo-PRT tab, screenshot.

    blender --factory-startup -P ui_session.py -- MODEL.h5 OUT_DIR      (under Xvfb, with xdotool)

Driven by ``bpy.app.timers`` (they fire in the UI). Keyboard and mouse input are real X
events sent with xdotool (the sidebar tab: Ctrl+wheel over its tab strip; ESC to cancel a
running fit). Writes screenshots and ``OUT_DIR/result.json``; any exception prints a
traceback and exits with 1.
"""
import json
import os
import sys
import time
import traceback

import addon_utils
import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import ui_common  # noqa: E402
from ui_common import screen_xy, view3d, xdotool  # noqa: E402

args = sys.argv[sys.argv.index("--") + 1:]
MODEL, OUT = args[0], args[1]
os.makedirs(OUT, exist_ok=True)
# Blender 4.2+ shows its first-run "Quick Setup" splash without saved preferences even when a
# file is opened; it is modal and would swallow the test's input
bpy.context.preferences.view.show_splash = False
result = {"version": list(bpy.app.version), "panel_draws": 0, "screenshots": []}
ui_common.cheap_viewport_aa()


def screenshot(name):
    path = ui_common.screenshot(OUT, name, result["screenshots"])
    return path


def step_import():
    addon_utils.enable("momo_prt", default_set=True)
    from momo_prt.panels import model_panel
    original = model_panel.MOMO_PRT_PT_model.draw

    def counting_draw(self, context):
        result["panel_draws"] += 1
        original(self, context)
    model_panel.MOMO_PRT_PT_model.draw = counting_draw
    win, area, region = view3d()
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        for ob in list(bpy.data.objects):
            bpy.data.objects.remove(ob)
        # 'EXEC_DEFAULT', True: push undo steps as a click in the UI does (scripts don't by default)
        result["import"] = sorted(bpy.ops.momo_prt.import_model("EXEC_DEFAULT", True, filepath=MODEL))
        space = area.spaces.active
        space.show_region_ui = True
        space.shading.type = "SOLID"
        space.shading.color_type = "VERTEX"      # the albedo colour attribute
        space.shading.light = "STUDIO"
        bpy.ops.view3d.view_axis(type="FRONT")
        bpy.ops.view3d.view_selected()
    area.tag_redraw()


def step_select_tab():
    """Ctrl+wheel (real X events) over the sidebar's tab strip cycles its tabs until ours is drawn."""
    win, area, _ = view3d()
    ui = next(r for r in area.regions if r.type == "UI")
    x, y = screen_xy(win, ui.x + ui.width - 10, ui.y + ui.height // 2)
    if result["panel_draws"] == 0:
        xdotool("mousemove", x, y, "keydown", "ctrl", "click", 5, "keyup", "ctrl")
    area.tag_redraw()
    return result["panel_draws"] == 0


def _mesh_points(obj):
    import numpy as np
    buf = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.vertices.foreach_get("co", buf)
    return buf.reshape(-1, 3)


def step_random():
    win, area, region = view3d()
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        bpy.ops.momo_prt.random_face("EXEC_DEFAULT", True, seed=5)
    obj = bpy.data.objects["face"]
    result["random_first_coefficient"] = obj.momo_prt.shape[0].value
    state["mean_points"] = None


def step_undo():
    """Undo the random face: coefficients and mesh are back to the mean in one step."""
    import numpy as np
    from momo_prt.core.files.model_io import read_model
    win, area, region = view3d()
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        bpy.ops.ed.undo()
    obj = bpy.data.objects["face"]
    mean = read_model(MODEL).mean().points
    result["undo_coefficients_zero"] = all(c.value == 0.0 for c in obj.momo_prt.shape)
    result["undo_mesh_error"] = float(np.abs(_mesh_points(obj) - mean).max())
    result["undo_face_still_there"] = obj.momo_prt.is_face


def step_slider():
    obj = bpy.context.view_layer.objects.active
    obj.momo_prt.shape[0].value = 2.5
    obj.momo_prt.shape[1].value = -2.0
    obj.momo_prt.color[0].value = 2.0
    result["status"] = obj.momo_prt.status
    for a in bpy.context.window_manager.windows[0].screen.areas:
        a.tag_redraw()


def step_modal_build():
    """Start the transfer-model build modally, as the panel button does (Embree: in a worker)."""
    from momo_prt.core.prt import embree
    result["embree"] = embree.available()     # Embree bakes run in a worker; Blender's BVH in Blender
    win, area, region = view3d()
    s = bpy.context.scene.momo_prt
    # several progress updates (4 Hz): ≈ 2 s with Embree in a worker; Blender's BVH, in Blender's own
    # process, casts ≈ 4× slower — a quarter of the rays
    s.prt_samples, s.prt_components, s.prt_shapes = 1024 if result["embree"] else 256, 3, 10
    s.prt_cache = os.path.join(OUT, "prt-cache")
    import shutil
    shutil.rmtree(s.prt_cache, ignore_errors=True)     # a fresh build (a cached one finishes at once)
    result["build_path"] = os.path.join(OUT, "ui_transfer_model.h5")
    if os.path.exists(result["build_path"]):
        os.remove(result["build_path"])
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        result["build_invoke"] = sorted(bpy.ops.momo_prt.build_transfer_model("INVOKE_DEFAULT",
                                                                              filepath=result["build_path"]))
    result["progress_seen"] = []


def step_wait_build():
    """True while the modal job runs; records the progress the panel shows."""
    st = bpy.context.window_manager.momo_prt
    if st.is_running:
        result["progress_seen"].append(round(st.progress, 3))
        result["build_pids"] = sorted(set(result.get("build_pids", []) + _worker_pids()))
        return True
    result["build_written"] = os.path.exists(result["build_path"])
    return False


def _make_target():
    """A synthetic photo of the imported face (known parameters) and its landmarks."""
    from momo_prt.blender.images import write_png
    from momo_prt.core.files.landmarks import write_tlms
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.synthetic import photo_target
    img, landmarks, _ = photo_target(read_model(MODEL))
    write_png(os.path.join(OUT, "ui_target.png"), img)
    write_tlms(os.path.join(OUT, "ui_target.tlms"), landmarks)


def _vertex0():
    obj = bpy.data.objects["face"]
    return tuple(round(c, 4) for c in obj.data.vertices[0].co)


def step_fit_start(iterations, seed=0, landmark_iterations=200, mode_finder_iterations=None):
    win, area, region = view3d()
    s = bpy.context.scene.momo_prt
    s.fit_seed = seed
    s.fit_image = os.path.join(OUT, "ui_target.png")
    s.fit_landmarks = os.path.join(OUT, "ui_target.tlms")
    s.fit_iterations = iterations
    s.fit_landmark_iterations = landmark_iterations
    s.fit_shape_components, s.fit_color_components = 10, 10
    # the fits here search briefly (the search's quality is tests/core's)
    from momo_prt.core.fitting.problem.options import FitOptions
    s.fit_mode_finder_iterations = mode_finder_iterations or FitOptions().mode_finder_iterations
    obj = bpy.data.objects["face"]
    bpy.context.view_layer.objects.active = obj
    result.setdefault("fit_vertex0", []).append(_vertex0())
    result.setdefault("vertex0_at_fit_start", []).append(_vertex0())
    result.setdefault("location_at_fit_start", [round(c, 5) for c in obj.matrix_world.translation])
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        result.setdefault("fit_invoke", []).append(sorted(bpy.ops.momo_prt.fit("INVOKE_DEFAULT")))
    result["fit_progress"] = result.get("fit_progress") or []
    result["worker_pids"] = sorted(set(result.get("worker_pids", []) + _worker_pids()))


def _worker_pids():
    from momo_prt.core.worker import client
    return [w.pid for w in client.live_workers()]


def _phase(status):
    return status.split(" ·")[0]


def step_fit_watch():
    """Watch ticks until the image chain's progress has risen over 6 ticks (at most 240 s: the
    landmark phase of 3,000 iterations takes 3-8 s, longer on a busy machine): every phase shows
    its progress, the mesh moves already in the landmark phase."""
    st = bpy.context.window_manager.momo_prt
    prog = result["fit_progress"]
    phase = _phase(st.status_text)
    loc = [round(c, 5) for c in bpy.data.objects["face"].matrix_world.translation]
    result.setdefault("fit_phases", []).append([phase, st.status_text.rsplit(" ", 1)[-1], _vertex0(), loc])
    if phase == "fitting":
        prog.append(round(st.progress, 4))
    result["fit_status"] = st.status_text
    result["fit_vertex0"].append(_vertex0())
    result["worker_pids"] = sorted(set(result["worker_pids"] + _worker_pids()))
    watched = time.time() - result.setdefault("fit_watch_since", time.time())
    return (len(prog) < 6 or prog[-1] <= prog[0]) and watched < 240


def step_camera_view():
    win, area, region = view3d()
    area.spaces.active.region_3d.view_perspective = "CAMERA"
    area.tag_redraw()


def step_esc():
    """A real ESC key press (xdotool) over the 3D view."""
    win, area, _ = view3d()
    result["running_before_esc"] = bpy.context.window_manager.momo_prt.is_running
    x, y = screen_xy(win, area.x + area.width // 2, area.y + area.height // 2)
    xdotool("mousemove", x, y, "key", "Escape")


def step_after_esc():
    st = bpy.context.window_manager.momo_prt
    obj = bpy.data.objects["face"]
    result["running_after_esc"] = st.is_running
    result["best_kept_after_esc"] = bool(obj.momo_prt.fit_rps)
    result["iterations_at_esc"] = obj.momo_prt.fit_iterations


def _live_view_overlays():
    """The selection outline and text info overlays of the session's 3D view."""
    overlay = view3d()[1].spaces.active.overlay
    return [overlay.show_outline_selected, overlay.show_text]


def step_fit_wait():
    st = bpy.context.window_manager.momo_prt
    if st.is_running:
        return True
    obj = bpy.data.objects["face"]
    result["second_fit_iterations"] = obj.momo_prt.fit_iterations
    result["fit2_rps"] = obj.momo_prt.fit_rps
    result["aa_after_fast_fit"] = bpy.context.preferences.system.viewport_aa
    result["overlays_after_fast_fit"] = _live_view_overlays()
    result["prefs_dirty_after_fast_fit"] = bpy.context.preferences.is_dirty
    bpy.context.scene.momo_prt.fit_fast_view = False
    result["second_fit_landmark_error"] = obj.momo_prt.fit_landmark_error
    return False


def step_browse_build():
    """Without a file path the build asks with the file browser; Enter confirms (real key)."""
    import shutil
    win, area, region = view3d()
    s = bpy.context.scene.momo_prt
    s.prt_samples = 256 if result["embree"] else 64     # what is checked is the browser and the modal run
    s.transfer_model_path = os.path.join(OUT, "ui_transfer_model_browsed.h5")
    if os.path.exists(s.transfer_model_path):
        os.remove(s.transfer_model_path)
    shutil.rmtree(s.prt_cache, ignore_errors=True)
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        result["browse_invoke"] = sorted(bpy.ops.momo_prt.build_transfer_model("INVOKE_DEFAULT"))


def step_confirm_browser():
    wm = bpy.context.window_manager
    result["windows_with_browser"] = len(wm.windows)
    xdotool("key", "Return")


def step_wait_browsed():
    st = bpy.context.window_manager.momo_prt
    if st.is_running:
        result["browsed_ran_modally"] = True
        return True
    result["browsed_written"] = os.path.exists(os.path.join(OUT, "ui_transfer_model_browsed.h5"))
    return False


def step_samples_fit_start():
    """A fit with posterior samples: the spreads go onto the face as attributes."""
    s = bpy.context.scene.momo_prt
    s.fit_samples, s.fit_sample_every, s.fit_sample_burn_in = 20, 5, 100
    step_fit_start(300, seed=2, mode_finder_iterations=5)


def step_samples_fit_wait():
    if bpy.context.window_manager.momo_prt.is_running:
        return True
    s = bpy.context.scene.momo_prt
    s.fit_samples = 0                       # the later fits without samples
    obj = bpy.data.objects["face"]
    result["samples_kept"] = len(json.loads(obj.momo_prt.fit_samples or "[]"))
    result["uncertainty_attributes"] = sorted(a.name for a in obj.data.attributes if a.name.endswith("_std"))
    return False


def step_sample_faces():
    """Sample Faces, then one sample's key at 1: that sample as it lies over the photo."""
    win, area, region = view3d()
    obj = bpy.data.objects["face"]
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        result["sample_faces"] = sorted(bpy.ops.momo_prt.sample_faces(count=3))
    keys = obj.data.shape_keys.key_blocks
    result["sample_keys"] = [k.name for k in keys if k.name.startswith("sample ")]
    keys["sample 03"].value = 1.0
    obj.data.update()


state = {"step": 0, "tries": 0, "wait": 0}
def step_inspect(mode):
    win, area, region = view3d()
    area.spaces.active.shading.color_type = "VERTEX"
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        result.setdefault("inspect", []).append(sorted(bpy.ops.momo_prt.inspect(mode=mode)))


def step_undo_fit():
    """A finished fit is one undo step: undo restores the face as it was before the fit."""
    win, area, region = view3d()
    result["vertex0_after_fit2"] = _vertex0()
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        bpy.ops.ed.undo()
    result["vertex0_after_undo"] = _vertex0()
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        bpy.ops.ed.redo()
    result["vertex0_after_redo"] = _vertex0()


def step_delete_face():
    result["running_before_delete"] = bpy.context.window_manager.momo_prt.is_running
    bpy.data.objects.remove(bpy.data.objects["face"])


def step_after_delete():
    result["running_after_delete"] = bpy.context.window_manager.momo_prt.is_running


def step_experiment_start():
    """The quantitative experiment from the Experiments panel (tiny settings), modally."""
    import shutil
    win, area, region = view3d()
    s = bpy.context.scene.momo_prt
    s.experiment_folder = os.path.join(OUT, "experiments")
    shutil.rmtree(s.experiment_folder, ignore_errors=True)
    s.experiment_targets, s.experiment_candidates, s.experiment_iterations = 2, 3, 20
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        result["deluminate"] = sorted(bpy.ops.momo_prt.deluminate_model(
            "EXEC_DEFAULT", filepath=os.path.join(OUT, "ui_deluminated.h5")))
        bpy.context.scene.momo_prt.deluminated_model_path = os.path.join(OUT, "ui_deluminated.h5")
        result["experiment_invoke"] = sorted(bpy.ops.momo_prt.run_experiment("INVOKE_DEFAULT", kind="QUANTITATIVE"))
    result["experiment_pids"] = _worker_pids()


def step_experiment_wait():
    st = bpy.context.window_manager.momo_prt
    if st.is_running:
        result["experiment_pids"] = sorted(set(result["experiment_pids"] + _worker_pids()))
        return True
    result["experiment_report"] = bpy.context.scene.momo_prt.experiment_report
    return False


def step_fallback_start():
    """No worker can start: the fit runs in Blender's process after a one-line warning."""
    os.environ["MOMO_PRT_WORKER_PYTHON"] = "/nonexistent/python3"
    try:
        step_fit_start(300, seed=1, mode_finder_iterations=8)      # fit2's options: the same fit
    finally:
        del os.environ["MOMO_PRT_WORKER_PYTHON"]
    result["fallback_pids"] = _worker_pids()


def step_fallback_wait():
    st = bpy.context.window_manager.momo_prt
    if st.is_running:
        return True
    result["fallback_rps"] = bpy.data.objects["face"].momo_prt.fit_rps
    return False


def step_exec_fit():
    """The same fit synchronously (execute(): scripts, blender -b)."""
    win, area, region = view3d()
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        result["exec_invoke"] = sorted(bpy.ops.momo_prt.fit("EXEC_DEFAULT"))
    result["exec_rps"] = bpy.data.objects["face"].momo_prt.fit_rps


def step_kill_worker():
    """SIGKILL the worker once the image chain runs."""
    import signal
    st = bpy.context.window_manager.momo_prt
    if _phase(st.status_text) != "fitting" or st.progress == 0.0:
        return True
    pids = _worker_pids()
    result["killed_worker"] = pids
    for pid in pids:
        os.kill(pid, signal.SIGKILL)
    result["vertex0_before_kill"] = _vertex0()
    return False


def step_after_kill():
    st = bpy.context.window_manager.momo_prt
    if st.is_running:
        return True
    result["vertex0_after_kill"] = _vertex0()
    return False


def step_load_file():
    """Open a .blend while a fit runs: its worker goes, the job ends."""
    result["pids_before_load"] = _worker_pids()
    bpy.ops.wm.open_mainfile(filepath=EMPTY)


def step_after_load():
    result["pids_after_load"] = _worker_pids()
    result["running_after_load"] = bpy.context.window_manager.momo_prt.is_running


def step_reimport():
    win, area, region = view3d()
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region):
        bpy.ops.momo_prt.import_model("EXEC_DEFAULT", filepath=MODEL)


STEPS = ["import", "tab", "shot_panel", "random", "undo", "slider", "shot_slider", "build", "wait_build",
         "browse_build", "confirm_browser", "wait_browsed", "experiment_start", "experiment_wait",
         "target", "fit_start", "fit_watch", "camera_view", "shot_fit", "esc", "after_esc",
         "fit2_start", "fit2_wait", "undo_fit", "shot_final", "inspect_shading", "shot_shading", "inspect_difference",
         "shot_difference", "inspect_albedo", "fallback_start", "fallback_wait", "exec_fit",
         "kill_start", "kill_worker", "after_kill", "fit3_start", "delete_face", "after_delete",
         "reimport", "load_start", "load_file", "after_load", "reimport", "samples_fit_start", "samples_fit_wait",
         "camera_view", "inspect_shape_uncertainty", "shot_shape_uncertainty", "sample_faces", "shot_sample_face",
         "quit_fit_start", "quit"]
EMPTY = bpy.data.filepath
CLOCK = ui_common.StepClock()


def tick():
    try:
        if state["wait"] > 0:
            state["wait"] -= 1
            return 0.1
        name = STEPS[state["step"]]
        again = False
        if name == "import":
            step_import()
        elif name == "tab":
            again = step_select_tab() and state["tries"] < 12
            state["tries"] += 1
        elif name == "shot_panel":
            screenshot("ui_sidebar_model.png")
        elif name == "random":
            step_random()
        elif name == "undo":
            step_undo()
        elif name == "slider":
            step_slider()
        elif name == "shot_slider":
            screenshot("ui_after_sliders.png")
        elif name == "build":
            step_modal_build()
        elif name == "wait_build":
            again = step_wait_build() and state["tries"] < 600
            state["tries"] += 1
        elif name == "browse_build":
            step_browse_build()
        elif name == "confirm_browser":
            step_confirm_browser()
        elif name == "wait_browsed":
            again = step_wait_browsed() and state["tries"] < 600
            state["tries"] += 1
        elif name == "target":
            _make_target()
        elif name == "fit_start":
            step_fit_start(100000, landmark_iterations=3000,     # a landmark phase long enough to watch (several ticks)
                           mode_finder_iterations=5)
        elif name == "fit_watch":
            again = step_fit_watch()
        elif name == "camera_view":
            step_camera_view()
        elif name == "shot_fit":
            screenshot("ui_fit_through_camera.png")
        elif name == "esc":
            step_esc()
        elif name == "after_esc":
            step_after_esc()
        elif name == "fit2_start":
            bpy.context.scene.momo_prt.fit_fast_view = True
            result["aa_before_fast_fit"] = bpy.context.preferences.system.viewport_aa
            result["prefs_dirty_before_fast_fit"] = bpy.context.preferences.is_dirty
            result["overlays_before_fast_fit"] = _live_view_overlays()
            step_fit_start(300, seed=1, mode_finder_iterations=8)
            result["aa_during_fast_fit"] = bpy.context.preferences.system.viewport_aa
            result["overlays_during_fast_fit"] = _live_view_overlays()
            result["fit2_started"] = True
        elif name == "fit2_wait":
            again = step_fit_wait() and state["tries"] < 900
            state["tries"] += 1
        elif name == "shot_final":
            screenshot("ui_fit_finished.png")
        elif name == "undo_fit":
            step_undo_fit()
        elif name.startswith("inspect_"):
            step_inspect(name.split("_", 1)[1].upper())
        elif name in ("shot_shading", "shot_difference", "shot_shape_uncertainty"):
            screenshot(f"ui_inspect_{name.split('_', 1)[1]}.png")
        elif name == "samples_fit_start":
            step_samples_fit_start()
        elif name == "samples_fit_wait":
            again = step_samples_fit_wait() and state["tries"] < 900
            state["tries"] += 1
        elif name == "sample_faces":
            step_sample_faces()
        elif name == "shot_sample_face":
            screenshot("ui_sample_face.png")
        elif name in ("fit3_start", "kill_start", "load_start", "quit_fit_start"):
            step_fit_start(100000, mode_finder_iterations=5)
        elif name == "experiment_start":
            step_experiment_start()
        elif name == "experiment_wait":
            again = step_experiment_wait() and state["tries"] < 1200
            state["tries"] += 1
        elif name == "fallback_start":
            step_fallback_start()
        elif name == "fallback_wait":
            again = step_fallback_wait() and state["tries"] < 900
            state["tries"] += 1
        elif name == "exec_fit":
            step_exec_fit()
        elif name == "kill_worker":
            again = step_kill_worker() and state["tries"] < 300
            state["tries"] += 1
        elif name == "after_kill":
            again = step_after_kill() and state["tries"] < 100
            state["tries"] += 1
        elif name == "load_file":
            step_load_file()
        elif name == "after_load":
            step_after_load()
        elif name == "reimport":
            step_reimport()
        elif name == "delete_face":
            step_delete_face()
        elif name == "after_delete":
            step_after_delete()
        elif name == "quit":
            result["completed"] = True
            result["running_at_quit"] = bpy.context.window_manager.momo_prt.is_running
            result["pids_at_quit"] = _worker_pids()
            with open(os.path.join(OUT, "result.json"), "w") as f:
                json.dump(result, f)
            bpy.ops.wm.quit_blender()
            return None
        if not again:
            result.setdefault("step_seconds", []).append(CLOCK.lap(name))
            state["step"] += 1
            state["tries"] = 0
        # ticks to wait before the next step: none while polling; three after a real input event
        # and before a screenshot (the UI handles the event, then redraws); else one (≈ 1 s a
        # tick under software OpenGL, so this is most of the session's time)
        if name in ("wait_build", "fit2_wait", "wait_browsed", "fallback_wait", "kill_worker", "experiment_wait",
                    "after_kill", "fit_start", "fit_watch", "samples_fit_wait"):
            state["wait"] = 0
        elif name in ("tab", "esc", "confirm_browser") or STEPS[state["step"]].startswith("shot_"):
            state["wait"] = 3
        else:
            state["wait"] = 1
        return 0.1
    except Exception:
        traceback.print_exc()
        sys.stderr.flush()
        os._exit(1)


bpy.app.timers.register(tick, first_interval=1.0, persistent=True)   # survives the file load step
