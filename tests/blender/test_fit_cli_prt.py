"""cli.py fit end to end, and PRT vs local fits of a self-shadowed target."""
import json
import os

import numpy as np
import pytest

from momo_prt.blender.images import read_image, write_png
from momo_prt.core.files.landmarks import write_tlms
from momo_prt.core.fitting.problem.metrics import ground_truth_errors
from momo_prt.core.files.model_io import read_model
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.files.params_io import read_rps, write_rps
from momo_prt.core.render.renderer import MoMoRenderer, PRTRenderer


def _truth(n=8, seed=0, light=None):
    rng = np.random.default_rng(seed)
    L = np.zeros((9, 3))
    L[0], L[1], L[3] = [1.0, 0.9, 0.8], [0.3, 0.25, 0.2], [-0.3, -0.25, -0.2]
    return RenderParameter.default_square().with_image_size(ImageSize(128, 128)).with_pose(
        Pose(1.0, (20, -10, -1000), yaw=0.3, pitch=-0.05)).with_environment_map(
        SphericalHarmonicsLight(L if light is None else light)).with_momo(
        MoMoInstance(tuple(rng.normal(0, 1, n)), tuple(rng.normal(0, 1, n))))


def _foreground():
    """A child's SIGINT at its default, as a terminal's foreground command has it (a suite started
    in the background hands SIGINT on ignored, and an ignored SIGINT stays ignored in the CLI)."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start_fit(repo, face, tmp_path, *args, preexec_fn=None):
    """``cli.py fit`` of the target written by ``_write_target`` into ``tmp_path/fit`` as a child
    process (text pipes; SIGINT at its default unless ``preexec_fn`` says otherwise)."""
    import subprocess
    import sys
    return subprocess.Popen([sys.executable, str(repo / "cli.py"), "fit", face, "--image", str(tmp_path / "t.png"),
                             "--landmarks", str(tmp_path / "t.tlms"), "--out", str(tmp_path / "fit"), *args,
                             "--shape-components", "8", "--color-components", "8"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=preexec_fn or _foreground)


def _wait_until_staged(proc, tmp_path, poll=0.1):
    """Until the fit has started (its output set staged) or ended; a safety net of 600 s against a
    hang, not what is checked."""
    import time
    deadline = time.monotonic() + 600
    while not list(tmp_path.glob(".fit.staging-*")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(poll)


def _write_target(model_path, folder):
    """t.png (opaque), t.tlms and gt.rps of a known synthetic truth; returns the truth."""
    truth = _truth()
    r = MoMoRenderer(read_model(model_path).truncate(8, 8))
    img = r.render(truth)
    img[..., 3] = 1.0
    write_png(folder / "t.png", img)
    write_tlms(folder / "t.tlms", r.render_landmarks(truth))
    write_rps(folder / "gt.rps", truth)
    return truth


def test_cli_fit_writes_all_outputs(cli, synthetic_low, tmp_path):
    _write_target(synthetic_low["face"], tmp_path)
    out = tmp_path / "fit"
    res = cli("fit", synthetic_low["face"], "--image", tmp_path / "t.png", "--landmarks", tmp_path / "t.tlms",
              "--out", out, "--iterations", "400", "--landmark-iterations", "100", "--shape-components", "8",
              "--color-components", "8", "--ground-truth", tmp_path / "gt.rps",
              # the truth's camera: the position error is only meaningful at the true distance and focal length
              "--no-adapt-distance", "--no-focal-length", "--mode-finder")
    assert res.returncode == 0, res.stderr
    for f in ("fit.rps", "fit.png", "albedo.png", "compare.png", "trace.csv", "summary.json"):
        assert (out / f).exists(), f
    summary = json.loads((out / "summary.json").read_text())
    assert summary["iterations_done"] == 400 and summary["landmark_error_px"] < 3.0
    manifest = json.loads((out / "manifest.json").read_text())      # the free-space check's bound holds
    assert 0 < sum(f["bytes"] for f in manifest["files"].values()) <= manifest["estimated_bytes"]
    assert summary["ground_truth_errors"]["PositionError"] < 30
    fit = read_rps(out / "fit.rps")
    assert len(fit.momo.shape) == 8 and fit.momo.model_uri.endswith("face.h5")
    assert read_image(out / "compare.png").shape == (128, 384, 4)
    lines = (out / "trace.csv").read_text().splitlines()
    assert lines[0].startswith("phase,iteration,proposal,accepted") and "avgShapeError" in lines[0]
    phases = [line.split(",")[0] for line in lines[1:]]
    assert phases.count("landmarks") == 100 and phases.count("init") == 1 and phases.count("image") == 400
    assert phases.count("mode") > 0 and phases.count("polish") > 0 and len(lines) == 1 + len(phases)
    assert phases.index("init") > phases.index("mode") and phases.index("polish") > phases.index("init")


def test_cli_fit_bad_input(cli, synthetic_low, tmp_path):
    img = np.ones((64, 64, 4)) * 0.5
    write_png(tmp_path / "t.png", img)
    (tmp_path / "few.tlms").write_text("center.nose.tip 1 30 30\nleft.lips.corner 1 35 40\n")
    r = cli("fit", synthetic_low["face"], "--image", tmp_path / "t.png", "--landmarks", tmp_path / "few.tlms",
            "--out", tmp_path / "o", "--iterations", "5")
    assert r.returncode == 1 and "at least 4" in r.stderr


@pytest.mark.slow
@pytest.mark.lane_b      # CI's lanes evened out (testing.md)
def test_prt_fit_of_a_self_shadowed_target_beats_the_local_fit(cli, synthetic_low, tmp_path):
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.running.run import run_fit
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.files.transfer_model_io import read_transfer_model
    r = cli("transfer-model", synthetic_low["deluminated"], "--out", tmp_path / "tm.h5", "--components", "4",
            "--shapes", "8", "--expression-components", "0", "--samples", "256")
    assert r.returncode == 0, r.stderr
    tm = read_transfer_model(tmp_path / "tm.h5")
    face, delum = read_model(synthetic_low["face"]), read_model(synthetic_low["deluminated"])
    L = np.zeros((9, 3))
    L[0], L[1], L[2], L[4] = [0.9, 0.85, 0.8], [0.9, 0.85, 0.8], [0.3, 0.3, 0.3], [0.2, 0.2, 0.2]   # from above
    truth = _truth(n=4, seed=2, light=L)
    prt_truth_renderer = PRTRenderer(delum.truncate(4, 8), tm)
    target = prt_truth_renderer.render(truth.with_momo(truth.momo.copy_with(color=truth.momo.color + (0.0,) * 4)))
    target[..., 3] = 1.0
    lms = prt_truth_renderer.render_landmarks(truth)
    init = RenderParameter.default_square().with_image_size(ImageSize(128, 128))
    opts = FitOptions(iterations=3000, n_shape=4, n_color=8, seed=3, landmark_iterations=300,
                      adapt_distance=False, with_focal_length=False, pixel_sdev=0.03, lm_sdev=1.0)
    prt_fit = run_fit(FitSetup(delum, target, lms, opts, tm, init)).best
    local_fit = run_fit(FitSetup(face, target, lms, opts, None, init)).best
    # ground truth of each model: its own instance of the target mesh and albedo (the tutorial's protocol)
    gt_points = delum.shape_points(truth.momo.shape)
    gt_albedo = delum.colors(truth.momo.color)
    gt_local = face.coefficients(gt_points, gt_albedo)
    truth_local = truth.with_momo(MoMoInstance(tuple(gt_local.shape[:4]), tuple(gt_local.color[:8])))
    e_prt = ground_truth_errors(PRTRenderer(delum.truncate(4, 8), tm), prt_fit, truth, target)
    e_loc = ground_truth_errors(MoMoRenderer(face.truncate(4, 8)), local_fit, truth_local, target)
    print("PRT", e_prt, "\nlocal", e_loc)
    assert e_prt["avgTextureError"] < e_loc["avgTextureError"], (e_prt, e_loc)
    assert e_prt["IlluminationError"] < e_loc["IlluminationError"], (e_prt, e_loc)


def test_ctrl_c_writes_the_best_so_far_and_exits_130(repo, synthetic_low, tmp_path):
    import signal
    import time
    _write_target(synthetic_low["face"], tmp_path)
    out = tmp_path / "fit"
    proc = _start_fit(repo, synthetic_low["face"], tmp_path, "--iterations", "1000000", "--landmark-iterations", "50",
                      "--mode-finder-iterations", "5")
    # Ctrl-C once the image chain has reported progress (loading and the landmark stage first),
    # however busy the machine is: the progress lines are read as they come
    seen, lines = [], []

    def read():
        buf = ""
        while True:
            c = proc.stderr.read(1)
            if not c:
                return
            buf += c
            if c in "\r\n" or buf.endswith(")"):
                lines.append(buf)
                if "fit: " in buf and "/1000000" in buf and not seen:
                    seen.append(time.monotonic())
                buf = ""
    import threading
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    deadline = time.monotonic() + 600          # a safety net against a hang, not what is checked
    while not seen and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert seen, "".join(lines)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=600)
    reader.join(timeout=60)
    assert proc.returncode == 130, "".join(lines)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and 0 < summary["iterations_done"] < 1000000
    assert (out / "fit.rps").exists() and (out / "fit.png").exists()


def test_ctrl_c_in_the_landmark_stage_writes_its_best_with_no_image_likelihood(repo, synthetic_low, tmp_path):
    """Ctrl-C before the image chain (a long landmark stage): the set is written whole — the
    landmark stage's best, 0 image iterations, best_log_image null (it has none) — and exit 130."""
    import signal
    import time
    _write_target(synthetic_low["face"], tmp_path)
    out = tmp_path / "fit"
    proc = _start_fit(repo, synthetic_low["face"], tmp_path, "--landmark-iterations", "100000000")
    _wait_until_staged(proc, tmp_path)
    time.sleep(1.5)                            # then well inside the 10⁸-iteration landmark stage
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 130, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and summary["iterations_done"] == 0 and summary["best_log_image"] is None
    assert (out / "fit.rps").exists() and (out / "fit.png").exists()


def test_a_fit_started_with_ctrl_c_ignored_keeps_ignoring_it(repo, synthetic_low, tmp_path):
    """A job a shell starts in the background inherits SIGINT ignored: Ctrl-C at the terminal is
    not its. The fit keeps it so (as every other command does), runs to its end and exits 0 — its
    own Ctrl-C handling does not switch SIGINT back on."""
    import signal
    _write_target(synthetic_low["face"], tmp_path)
    out = tmp_path / "fit"
    proc = _start_fit(repo, synthetic_low["face"], tmp_path, "--landmark-iterations", "3000", "--iterations", "50",
                      "--mode-finder-iterations", "5", preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    _wait_until_staged(proc, tmp_path, poll=0.05)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["interrupted"] and summary["iterations_done"] == 50


@pytest.mark.slow
@pytest.mark.lane_b      # CI's lanes evened out (testing.md)
def test_a_kill_at_any_moment_leaves_a_complete_set_and_ctrl_c_keeps_the_finished_one(repo, synthetic_low, tmp_path):
    """SIGKILL at random moments of re-fits into a folder holding a finished fit (loading, fitting,
    writing, the renames): afterwards the folder is always a complete set, the old or a new one,
    its files as the manifest lists them; the next run leaves no staging folder or lock. Then a
    Ctrl-C'd re-fit goes beside the finished one."""
    import hashlib
    import signal
    import subprocess
    import sys
    import time
    from momo_prt.core.files.output_set import is_complete, read_manifest
    _write_target(synthetic_low["face"], tmp_path)
    out = tmp_path / "fit"
    cmd = [sys.executable, str(repo / "cli.py"), "fit", synthetic_low["face"], "--image", str(tmp_path / "t.png"),
           "--landmarks", str(tmp_path / "t.tlms"), "--out", str(out), "--landmark-iterations", "50",
           "--shape-components", "8", "--color-components", "8", "--no-mode-finder"]     # (the kills are tested)
    assert subprocess.run(cmd + ["--iterations", "200"], capture_output=True).returncode == 0

    def check():
        assert is_complete(out)
        m = read_manifest(out)
        for name, f in m["files"].items():
            assert hashlib.sha256((out / name).read_bytes()).hexdigest() == f["sha256"], name
        assert set(os.listdir(out)) == set(m["files"]) | {"manifest.json"}
    rng = np.random.default_rng(0)
    for delay in rng.uniform(0.3, 4.0, 6):
        p = subprocess.Popen(cmd + ["--iterations", "300"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(delay)
        p.kill()
        p.wait()
        check()
    assert subprocess.run(cmd + ["--iterations", "100"], capture_output=True).returncode == 0
    check()
    assert not [f for f in os.listdir(tmp_path) if ".staging-" in f or f.endswith(".lock")]
    finished = (out / "fit.rps").read_bytes()
    p = subprocess.Popen(cmd + ["--iterations", "1000000"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         preexec_fn=_foreground)
    seen = b""                        # Ctrl-C once the image chain runs (its progress line), however slow the start
    while b"fit: " not in seen:
        chunk = p.stderr.read1(4096)
        assert chunk, seen.decode(errors="replace")
        seen += chunk
    p.send_signal(signal.SIGINT)
    stdout, rest = p.communicate(timeout=1800)     # a safety net against a hang
    stdout, stderr = stdout.decode(), (seen + rest).decode()
    assert p.returncode == 130 and "complete result" in stderr
    assert (out / "fit.rps").read_bytes() == finished and is_complete(out)
    assert json.loads(stdout)["out"] == str(out) + ".interrupted"
    assert read_manifest(str(out) + ".interrupted")["interrupted"]


def test_a_second_writer_of_the_same_folder_stops_at_its_start(repo, synthetic_low, tmp_path):
    import subprocess
    import sys
    _write_target(synthetic_low["face"], tmp_path)
    out = tmp_path / "fit"
    (tmp_path / "fit.lock").write_text(f"{os.getpid()}\n")          # a live writer (this test)
    r = subprocess.run([sys.executable, str(repo / "cli.py"), "fit", synthetic_low["face"], "--image",
                        str(tmp_path / "t.png"), "--landmarks", str(tmp_path / "t.tlms"), "--out", str(out),
                        "--iterations", "10"], capture_output=True, text=True)
    assert r.returncode == 1 and r.stderr.strip().splitlines()[-1] == (
        f"error: {out}: another run (pid {os.getpid()}) is writing this output; wait for it to end or "
        "choose another --out")
    assert not out.exists()


@pytest.mark.slow
def test_cli_fits_several_photos_of_one_person_jointly(cli, synthetic_low, tmp_path):
    """Two photos of different sizes (--image/--landmarks pairs): one folder with a fit.rps per
    photo (each of its own image, the same identity), identity.json, a compare row per photo, the
    summary per photo and in total; the mode finder on by default for several photos."""
    from momo_prt.core.files.landmarks import write_tlms
    face = read_model(synthetic_low["face"]).truncate(8, 8)
    r = MoMoRenderer(face)
    args = []
    for k, (yaw, size) in enumerate(((-0.5, (128, 96)), (0.4, (96, 128)))):
        p = _truth().with_image_size(ImageSize(*size)).fit_to_image_size(*size).with_pose(
            Pose(1.0, (0, 0, -1000), yaw=yaw))
        img = r.render(p)
        img[..., 3] = 1.0
        write_png(tmp_path / f"p{k}.png", img)
        write_tlms(tmp_path / f"p{k}.tlms", [lm for lm in r.render_landmarks(p, occlusion=True) if lm.visible])
        args += ["--image", tmp_path / f"p{k}.png", "--landmarks", tmp_path / f"p{k}.tlms"]
    out = tmp_path / "joint"
    res = cli("fit", synthetic_low["face"], *args, "--out", out, "--iterations", "20", "--landmark-iterations", "20",
              "--shape-components", "8", "--color-components", "8", "--mode-finder-iterations", "2",
              "--samples", "3", "--sample-every", "2", "--sample-burn-in", "10")
    assert res.returncode == 0, res.stderr
    printed = json.loads(res.stdout.strip().splitlines()[-1])
    assert printed["photos"] == 2 and [p["folder"] for p in printed["per_photo"]] == ["photo_01", "photo_02"]
    fits = [read_rps(out / f"photo_0{k}" / "fit.rps") for k in (1, 2)]
    assert [(f.image_size.width, f.image_size.height) for f in fits] == [(128, 96), (96, 128)]
    assert fits[0].momo.shape == fits[1].momo.shape and fits[0].momo.color == fits[1].momo.color
    assert fits[0].pose.yaw < 0 < fits[1].pose.yaw
    identity = json.loads((out / "identity.json").read_text())
    assert tuple(identity["shape"]) == fits[0].momo.shape and identity["photos"] == 2
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["photos"]) == 2 and summary["inconsistent_photos"] == [] and summary["samples"] == 3
    assert summary["iterations_done"] == 40
    for f in ("samples.h5", "uncertainty.png", "uncertainty.json", "posterior_mean.rps"):
        assert (out / f).exists(), f                      # the joint posterior's, in photo 1's frame
    assert read_image(out / "compare.png").shape == (96 + 128, 3 * 128, 4)
    phases = {line.split(",")[0] for line in (out / "trace.csv").read_text().splitlines()[1:]}
    assert {"landmarks", "mode", "init", "image", "polish", "sample"} <= phases
    manifest = json.loads((out / "manifest.json").read_text())
    assert "photo_02/fit.rps" in manifest["files"] and len(manifest["inputs"]["images"]) == 2
    for extra, message in ((["--chains", "2", "--samples", "2"], "--chains is not available for several photos yet"),
                           (["--landmarks", tmp_path / "p0.tlms"], "p0.tlms: no --image after it")):
        bad = cli("fit", synthetic_low["face"], *args, *extra, "--out", tmp_path / "bad")
        assert bad.returncode in (1, 2) and message in bad.stderr.strip().splitlines()[-1], bad.stderr
