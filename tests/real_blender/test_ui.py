"""Tier 4: the real Blender UI under Xvfb — import, the MoMo-PRT sidebar tab, sliders, screenshots.

Screenshots are kept in ``screenshots/`` (gitignored) to be looked at.
"""
import json
import os
import shutil

import pytest

pytestmark = pytest.mark.ui


def run_ui_session(blender, legacy_scripts, repo, tmp_path, require, script, args, timeout):
    """Blender's real UI under Xvfb at 1024×640, the legacy add-on from this tree, running
    ``tests/real_blender/SCRIPT -- ARGS``; returns (exit status, log). Screenshots go to
    ``screenshots/``. (The size is the session's cost: under software OpenGL a redraw of the whole
    window takes ≈ 0.3 s of CPU at 1280×800, 0.5 s at 1600×1000, and most of a session is redraws:
    the sidebar session took 118 s of CPU at 1280×800, 83 s at 1024×640.)"""
    import subprocess
    xvfb_run = os.environ.get("MOMO_PRT_XVFB_RUN") or shutil.which("xvfb-run")
    require(xvfb_run is not None, "xvfb-run is not installed (.ci/run installs xvfb)")
    require(shutil.which("xdotool") is not None, "xdotool is not installed (.ci/run installs it)")
    empty = tmp_path / "empty.blend"   # opening a file skips the splash screen
    r = subprocess.run([blender, "-b", "--factory-startup", "--python-expr",
                        f"import bpy; bpy.ops.wm.save_as_mainfile(filepath={str(empty)!r})"],
                       capture_output=True, text=True, timeout=120)
    assert empty.exists(), r.stdout + r.stderr
    cmd = [xvfb_run, "-a", "-s", "-screen 0 1024x640x24", blender, "--factory-startup", str(empty), "-P",
           str(repo / "tests" / "real_blender" / script), "--", *map(str, args)]
    # the workers at Blender's own priority: beside another busy lane (CI) a worker 10 lower gets a
    # sliver of a core while Blender redraws the live view, so every wait for one costs more redraws
    # (the setting for a busy machine, core/worker/client.py; its effect is tested in test_worker.py)
    env = dict(os.environ, BLENDER_USER_SCRIPTS=str(legacy_scripts), MOMO_PRT_WORKER_NICE="0")
    # its own session: on a time-out the whole group goes (xvfb-run, Xvfb and Blender), not only xvfb-run
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)
        out, err = proc.communicate()
        pytest.fail(f"the UI session {script} did not finish in {timeout} s:\n" + out[-3000:] + err[-3000:])
    return proc.returncode, out + err


def test_sidebar_import_and_sliders_in_the_real_ui(blender, legacy_scripts, repo, synthetic_model, tmp_path,
                                                    require):
    shots = repo / "screenshots"
    shots.mkdir(exist_ok=True)
    for old in [*shots.glob("ui_*.png"), shots / "result.json"]:      # a session that dies writes none
        old.unlink(missing_ok=True)
    returncode, log = run_ui_session(blender, legacy_scripts, repo, tmp_path, require, "ui_session.py",
                                     [synthetic_model, shots], 600)
    (shots / "ui_blender.log").write_text(log)
    result = json.loads((shots / "result.json").read_text())
    # A real ESC key press sets Blender's global "break" flag, which becomes its exit status (1)
    # at quit; every step ran (completed) and the log has no traceback.
    assert result.get("completed") and returncode in (0, 1), log
    expected = ["MoMo-PRT error: the face object was deleted during the fit",     # the deletion test's report
                "MoMo-PRT error: Fit Face: the worker process ended unexpectedly (exit code -9)"]
    clean = log
    for line in expected:
        assert line in log, line
        clean = clean.replace(line, "")
    for bad in ("Traceback", "Error:", "ERROR"):
        assert bad not in clean, log
    assert result["import"] == ["FINISHED"]
    assert result["panel_draws"] > 0, "the MoMo-PRT sidebar tab was never drawn"
    assert result["status"] == ""
    assert result["random_first_coefficient"] != 0.0
    assert result["undo_coefficients_zero"] and result["undo_face_still_there"]
    assert result["undo_mesh_error"] < 1e-3, "undo did not restore the mean mesh"
    # the modal transfer-model build ran across timer ticks with rising progress, then wrote its file
    assert result["build_invoke"] == ["RUNNING_MODAL"]
    seen = result["progress_seen"]
    assert len(seen) >= 3 and seen == sorted(seen) and seen[-1] > seen[0], seen
    assert result["build_written"]
    if result["embree"]:
        assert result.get("build_pids"), "the Embree build did not run in a worker process"
    else:      # Blender's BVH bakes in Blender's process
        assert not result.get("build_pids"), result["build_pids"]
    # the quantitative experiment from the panel ran in a worker and wrote its report
    assert result["deluminate"] == ["FINISHED"] and result["experiment_invoke"] == ["RUNNING_MODAL"]
    assert result["experiment_pids"] and result["experiment_report"].endswith("report.md")
    assert os.path.exists(result["experiment_report"])
    # without a path: the file browser asks (Enter confirms), then the build still runs modally
    assert result["browse_invoke"] == ["RUNNING_MODAL"]
    assert result.get("browsed_ran_modally") and result["browsed_written"], result
    # the modal fit: progress rises and the mesh changes across timer ticks; ESC stops it and
    # keeps the best so far; a second fit runs to completion
    assert result["fit_invoke"] == [["RUNNING_MODAL"]] * 8
    # the fit runs in a worker process; every phase shows progress, the mesh moves in the landmark phase
    assert result["worker_pids"], "no worker process was seen"
    phases = result["fit_phases"]
    names = [p[0] for p in phases]
    assert "pose initialisation" in names or "landmark chain" in names, names
    assert "landmark chain" in names and names[-1] == "fitting", names
    lm = [(count, v) for p, count, v, _ in phases if p == "landmark chain"]
    assert len({c for c, _ in lm}) > 1, f"the landmark chain's count did not move: {lm}"
    assert len({tuple(v) for _, v in lm} | {tuple(result["vertex0_at_fit_start"][0])}) > 1, \
        "the mesh did not change by the landmark phase"
    # the best state (placed face, camera) is shown from the landmark phase on: the pose initialisation's
    moved = [loc for p, _, _, loc in phases if p == "landmark chain" and loc != result["location_at_fit_start"]]
    assert moved, "the face was not placed by the landmark phase"
    prog = result["fit_progress"]
    assert prog == sorted(prog) and prog[-1] > prog[0], prog
    assert len({tuple(v) for v in result["fit_vertex0"]}) > 1
    assert "accepted" in result["fit_status"] and "log-likelihood" in result["fit_status"], result["fit_status"]
    assert result["running_before_esc"] and not result["running_after_esc"]
    assert result["best_kept_after_esc"] and result["iterations_at_esc"] > 0
    # Fast Live View: anti-aliasing off during the fit, the preference as before afterwards (not marked unsaved)
    assert result["aa_during_fast_fit"] == "OFF" and result["aa_after_fast_fit"] == result["aa_before_fast_fit"] != "OFF"
    # … and the selection outline and text info overlays off during it, on again afterwards
    assert result["overlays_before_fast_fit"] == [True, True] == result["overlays_after_fast_fit"], result
    assert result["overlays_during_fast_fit"] == [False, False], result
    assert result["prefs_dirty_after_fast_fit"] == result["prefs_dirty_before_fast_fit"]
    assert result["second_fit_iterations"] == 300 and result["second_fit_landmark_error"] < 3.0
    assert result["running_before_delete"] and not result["running_after_delete"]
    # no worker: a one-line warning, the fit in Blender's process; worker, fallback and execute()
    # give the same result for the same seed
    assert "Fit Face: no worker process (cannot start the worker interpreter /nonexistent/python3" in log
    assert result["fallback_pids"] == [] and result["exec_invoke"] == ["FINISHED"]
    assert result["fit2_rps"] and result["fit2_rps"] == result["fallback_rps"] == result["exec_rps"]
    # a killed worker: one error line (checked above), the face as before that fit
    assert result["killed_worker"] and result["vertex0_after_kill"] == result["vertex0_at_fit_start"][3]
    # a file loaded during a fit ends the job and its worker; quitting during a fit leaves no worker
    assert result["pids_before_load"] and result["pids_after_load"] == [] and not result["running_after_load"]
    assert result["running_at_quit"] and result["pids_at_quit"]
    import time
    deadline = time.monotonic() + 10
    pids = result["worker_pids"] + result.get("build_pids", []) + result["experiment_pids"]
    alive = lambda: [p for p in pids if _alive(p)]   # noqa: E731
    while alive() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(), f"worker processes outlived Blender: {alive()}"
    assert result["inspect"] == [["FINISHED"]] * 4
    # a fit with posterior samples: the spreads on the face, Shape uncertainty shown, Sample Faces
    assert result["samples_kept"] == 20 and result["uncertainty_attributes"] == ["albedo_std", "shape_std"]
    assert result["sample_faces"] == ["FINISHED"] and result["sample_keys"] == ["sample 01", "sample 02", "sample 03"]
    before_fit2 = result["vertex0_at_fit_start"][1]     # recorded when the second fit started
    assert result["vertex0_after_fit2"] != before_fit2
    assert result["vertex0_after_undo"] == before_fit2, "undo did not restore the face before the fit"
    assert result["vertex0_after_redo"] == result["vertex0_after_fit2"]
    for path in result["screenshots"]:
        with open(path, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:      # a zombie (not reaped yet) is gone for our purposes
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[1][0] != "Z"
    except OSError:
        return True


@pytest.fixture(scope="module")
def photo_session(blender, legacy_scripts, repo, synthetic_model, tmp_path_factory, require):
    """One UI session on the astronaut photo (the detector's models needed), from landmarks to the
    relit texture; its result JSON (``screenshots/photo_result.json``), after checking it
    completed with a clean log. Two tests read it: the landmark editor and the texture."""
    import fetch_astronaut
    from momo_prt.core.detection import models
    require(models.unavailable_reason() is None, str(models.unavailable_reason()))
    fetch_astronaut.fetch(os.path.join(repo, ".cache", "data"))
    photo = os.path.join(repo, ".cache", "data", "astronaut.png")
    shots = repo / "screenshots"
    shots.mkdir(exist_ok=True)
    (shots / "photo_result.json").unlink(missing_ok=True)          # a session that dies writes none
    returncode, log = run_ui_session(blender, legacy_scripts, repo, tmp_path_factory.mktemp("photo_ui"), require,
                                     "ui_photo_session.py", [synthetic_model, photo, shots], 600)
    (shots / "ui_photo_blender.log").write_text(log)
    result = json.loads((shots / "photo_result.json").read_text())
    assert result.get("completed") and returncode == 0, log
    for bad in ("Traceback", "Error:", "ERROR"):
        assert bad not in log, log
    return result


def test_landmark_editor_in_the_real_ui(photo_session):
    """Detect the astronaut's landmarks, drag the nose tip with the real mouse (the Move tool's
    handle), undo and redo with real keys, write the TLMS, and fit from the scene's landmarks."""
    import numpy as np
    from momo_prt.core.files.landmarks import read_tlms
    result = photo_session
    assert result["detect"] == ["FINISHED"] and len(result["detected"]) >= 25
    assert result["hidden_mesh_points"] > 350        # the model has the dense correspondence (synth)
    assert result.get("landmark_panel_draws"), "the Landmarks panel was never drawn"
    name = "center.nose.tip"
    before, dragged = np.array(result["detected"][name]), np.array(result["after_drag"][name])
    assert result["selected_before_drag"] == [name] == result["selected_after_drag"], result
    moved = dragged - before
    # the mouse moved (+40, +24) screen px; the photo is shown at some zoom: same direction, > 5 px
    assert moved[0] > 5 and moved[1] > 3 and abs(moved[1] / moved[0] - 0.6) < 0.15, moved
    others = [n for n in result["detected"] if n != name]
    assert all(result["after_drag"][n] == result["detected"][n] for n in others)
    assert np.allclose(result["after_undo"][name], before) and np.allclose(result["after_redo"][name], dragged)
    written = {l.name: l.point for l in read_tlms(result["tlms"], 2)}
    assert np.allclose(written[name], dragged, atol=1e-4)
    assert result["fit_invoke"] == ["RUNNING_MODAL"] and result["fit_iterations"] == 300
    used = {n: p for n, p, v in result["fit_inputs"]["landmarks"]}
    assert np.allclose(used[name], dragged, atol=1e-4) and len(used) == len(result["detected"])
    assert result["fit_landmark_error"] < 8.0
    # fitted with the occlusion segmentation: Inspect › Segmentation shows it behind the camera
    assert 0.0 <= result["fit_occluded"] < 0.6 and result["show_segmentation"] == ["FINISHED"]
    assert result["background_shown"] == "MoMo segmentation" and result["hide_segmentation"] == ["FINISHED"]
    # the modal fit fitted 5 expression components and left them as shape keys on the face
    assert result["shape_keys"] == (["Basis"] + [f"expression {k:02d}" for k in range(1, 6)]
                                    + ["expression (fitted)", "neutral identity (model mean)"])
    assert any(abs(v) > 0.05 for v in result["expression_sliders"][:5])


def test_bake_photo_texture_and_relight_in_the_real_ui(photo_session):
    """After that fit: Bake Photo Texture, then the face relit by a sun from the image's left in
    Material Preview, Cycles and EEVEE (screenshots and renders kept)."""
    import numpy as np
    from PIL import Image            # not bpy: importing the wheel here would set its OCIO for the binary
    result = photo_session
    assert result["detect"] == ["FINISHED"] and result["fit_invoke"] == ["RUNNING_MODAL"]
    assert result["fit_iterations"] == 300 and result["bake"] == ["FINISHED"] and result["show_photo"] == ["FINISHED"]
    assert result["material"] == "MoMo textured" and result["uv_maps"] == ["MoMo UV"]
    for engine, path in result["renders"].items():
        img = np.asarray(Image.open(path).convert("RGB"), np.float64) / 255.0
        background = img[2, 2]
        face = np.abs(img - background).max(2) > 0.03
        assert face.mean() > 0.05, (engine, face.mean())
        lum = img.mean(2)
        cols = np.nonzero(face.any(0))[0]
        mid = (cols.min() + cols.max()) // 2
        left, right = lum[:, :mid][face[:, :mid]].mean(), lum[:, mid:][face[:, mid:]].mean()
        assert left > 1.1 * right, (engine, left, right)      # lit by the sun from the image's left
