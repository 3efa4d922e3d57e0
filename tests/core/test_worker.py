"""Worker processes (core.worker): a real child Python per job, streaming progress; the fit
task gives exactly the in-process fit; no worker outlives its parent."""
import dataclasses
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from momo_prt.core.fitting.problem.inputs import FitInputs
from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.fitting.running.progress import fit_progress
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.files.model_io import read_model, write_model
from momo_prt.core.files.params_io import from_json
from momo_prt.core.worker import client
from momo_prt.core.worker.client import Worker, WorkerStartError, python_executable
from momo_prt.core.steps import run_steps


def drain(worker, timeout=600):          # a safety net: a hung worker, never what is checked
    out, deadline = [], time.monotonic() + timeout
    while not worker.ended:
        assert time.monotonic() < deadline, f"no terminal message in {timeout} s: {out[-3:]}"
        out += worker.poll(timeout=0.5)
    return out


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:      # a zombie is gone for our purposes
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[1][0] != "Z"
    except OSError:
        return True


def test_python_executable_is_this_interpreter_version():
    exe = python_executable()
    out = subprocess.run([exe, "-c", "import sys; print(sys.version_info[:2])"], capture_output=True, text=True)
    assert out.stdout.strip() == str(tuple(sys.version_info[:2]))


def test_a_task_streams_ready_progress_and_its_result_from_another_process():
    w = Worker("selftest", {"steps": 30, "sleep": 0.01, "echo": [1, "two"]}, interval=0.05)
    msgs = drain(w)
    assert msgs[0][0] == "ready" and msgs[0][1] == w.pid != os.getpid()
    progress = [m for m in msgs if m[0] == "progress"]
    counts = [m[1] for m in progress]
    assert 2 <= len(progress) < 30 and counts == sorted(counts) and counts[-1] == 30   # coalesced; the last is urgent
    assert all(m[4]["count"] == m[1] and m[4]["pid"] == w.pid for m in progress)
    assert msgs[-1] == ("result", {"count": 30, "echo": [1, "two"], "pid": w.pid})
    w.close()
    assert not w.alive and w not in client.live_workers()


def test_stop_returns_the_newest_state_at_once_and_ends_the_process():
    w = Worker("selftest", {"steps": 100000, "sleep": 0.002}, interval=10.0)   # progress messages: rarely
    msgs = drain_until(w, lambda m: m[0] == "progress")
    t0 = time.monotonic()
    got = w.stop(timeout=1.0)
    took = time.monotonic() - t0
    assert got[-1][0] == "stopped", got
    assert got[-1][1] > msgs[-1][1] and got[-1][4]["count"] == got[-1][1]     # newer than the last message
    assert not w.alive
    print(f"stop answered in {1000 * took:.1f} ms")


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "getpriority"), reason="POSIX priorities")
def test_the_worker_priority_follows_the_niceness_setting(monkeypatch):
    """MOMO_PRT_WORKER_NICE lowers the worker's priority below its parent's, so that Blender's UI
    can go first when both want a core (the UI's input latency; docs/results.md)."""
    own = os.getpriority(os.PRIO_PROCESS, 0)
    for env, expected in ((None, min(19, own + client.WORKER_NICENESS)), ("0", own), ("3", min(19, own + 3)),
                          ("10", min(19, own + 10)), ("x", min(19, own + client.WORKER_NICENESS))):
        if env is None:
            monkeypatch.delenv("MOMO_PRT_WORKER_NICE", raising=False)
        else:
            monkeypatch.setenv("MOMO_PRT_WORKER_NICE", env)
        w = Worker("selftest", {"steps": 100000, "sleep": 0.002}, interval=10.0)
        try:
            drain_until(w, lambda m: m[0] == "ready")
            assert os.getpriority(os.PRIO_PROCESS, w.process.pid) == expected, env
        finally:
            w.stop(timeout=1.0)


def drain_until(w, cond, timeout=600):
    out, deadline = [], time.monotonic() + timeout
    while not any(cond(m) for m in out):
        assert time.monotonic() < deadline and not w.ended, out
        out += w.poll(timeout=0.2)
    return out


def test_task_errors_arrive_as_one_line_and_a_crash_as_the_end_of_the_stream():
    w = Worker("selftest", {"steps": 10, "fail_at": 3})
    assert drain(w)[-1] == ("error", "selftest failed at step 3")
    w.close()
    w = Worker("selftest", {"steps": 10, "crash_at": 3})
    msgs = drain(w)
    assert msgs[0][0] == "ready" and msgs[-1] == ("eof",) and w.process.wait(5) == 7
    assert not w.failed_to_start


@pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")   # the unsent job's pipe
def test_a_worker_that_cannot_start_says_so(tmp_path):
    with pytest.raises(WorkerStartError, match="cannot start the worker interpreter"):
        Worker("selftest", {}, python=str(tmp_path / "no-python"))
    fake = tmp_path / "python-broken"
    fake.write_text("#!/bin/sh\nexit 3\n")
    fake.chmod(0o755)
    w = Worker("selftest", {}, python=str(fake))
    assert drain(w)[-1] == ("eof",) and w.failed_to_start
    w = Worker("no-such-task", {})
    msgs = drain(w)
    assert w.failed_to_start and msgs[-1][0] == "error" and "unknown worker task" in msgs[-1][1]


def test_other_python_version_is_refused_before_ready(require):
    peer = os.environ.get("MOMO_PRT_PEER_PYTHON", "")
    require(bool(peer) and os.path.exists(peer), "MOMO_PRT_PEER_PYTHON (a venv of another Python) is not set")
    out = subprocess.run([peer, "-c", "import sys; print(sys.version_info[:2])"], capture_output=True, text=True)
    if out.stdout.strip() == str(tuple(sys.version_info[:2])):
        pytest.skip(f"MOMO_PRT_PEER_PYTHON is this Python's version {sys.version_info[0]}.{sys.version_info[1]}")
    w = Worker("selftest", {}, python=peer)
    msgs = drain(w)
    assert w.failed_to_start and msgs[-1][0] == "error" and "is not the parent's" in msgs[-1][1], msgs


PARENT = textwrap.dedent("""
    import runpy, sys, time
    pkg = runpy.run_path(sys.argv[1])["load_package"]()
    import importlib
    client = importlib.import_module(pkg.__name__ + ".core.worker.client")
    w = client.Worker("selftest", {"steps": 1000000, "sleep": 0.01})
    while not w.ready:
        w.poll(timeout=0.5)
    print(w.pid, flush=True)
    time.sleep(600)
""")


@pytest.mark.slow
@pytest.mark.skipif(os.name != "posix", reason="SIGKILL of the parent: POSIX")
def test_no_worker_outlives_a_killed_parent(repo):
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(repo / "cli.py")], stdout=subprocess.PIPE, text=True)
    try:
        pid = int(parent.stdout.readline())
        assert _alive(pid)
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 5
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(pid), "the worker outlived its killed parent"
    finally:
        parent.kill()


@pytest.fixture(scope="module")
def fit_inputs(tmp_path_factory, fake_ao):
    from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
    from momo_prt.core.render.renderer import MoMoRenderer
    from momo_prt.core.synthetic import synthesize
    path = str(tmp_path_factory.mktemp("worker") / "face.h5")
    write_model(synthesize("low", 0, fake_ao).face, path)
    model = read_model(path)
    L = np.zeros((9, 3))
    L[0], L[1] = [1.0, 0.9, 0.8], [0.3, 0.25, 0.2]
    rng = np.random.default_rng(0)
    truth = RenderParameter.default_square().with_image_size(ImageSize(96, 96)).with_pose(
        Pose(1.0, (10, -5, -1000), yaw=0.3)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance(tuple(rng.normal(0, 1, 5)), tuple(rng.normal(0, 1, 5))))
    r = MoMoRenderer(model.truncate(5, 5))
    target = r.render(truth)
    target[target[..., 3] == 0, :3] = 0.4
    target[..., 3] = 1.0
    options = FitOptions(iterations=300, landmark_iterations=100, n_shape=5, n_color=5, seed=3, mode_finder=True)
    return path, model, target, r.render_landmarks(truth), options


@pytest.mark.slow
def test_the_fit_in_a_worker_equals_the_fit_in_this_process(fit_inputs):
    path, model, target, lms, options = fit_inputs
    phases = []
    here = run_steps(fit_progress(FitSetup(model, target, lms, options)),
                     lambda done, total, text, state, urgent: phases.append(text.split(" ·")[0]))
    assert phases[0] == "pose initialisation" and "landmark chain" in phases and "mode finder" in phases
    assert "fitting" in phases and phases[-1] == "mode finder (polish)"
    inputs = FitInputs(path, "", [(lm.name, lm.point, lm.visible) for lm in lms], options)
    args = {"photos": [{"inputs": inputs.as_dict(), "target": target}]}
    w = Worker("fit", args, interval=0.02)
    msgs = drain(w)
    assert msgs[-1][0] == "result", msgs[-1]
    there = msgs[-1][1]
    assert there == here                 # same seed, same inputs: the same chain to the last bit
    seen = [m[4]["phase"] for m in msgs if m[0] == "progress"]
    assert seen[0] == "pose" and "landmarks" in seen and "mode" in seen and seen[-1] == "polish"
    assert here["phase"] == "polish" and here["image_error"] > 0
    assert len(there["best"]) == 1 and from_json(there["best"][0]).momo.shape != (0.0,) * 5


@pytest.mark.slow
def test_the_quantitative_experiment_in_a_worker_equals_the_one_in_this_process(tmp_path, fake_ao):
    from dataclasses import asdict
    from momo_prt.core.prt import transfer as tr
    from momo_prt.core.experiments import quantitative as q
    from momo_prt.core.experiments.experiment_jobs import quantitative_steps
    from momo_prt.core.synthetic import synthesize
    from momo_prt.core.files.transfer_model_io import read_transfer_model, write_transfer_model
    from momo_prt.core.prt.transfer_model import build
    syn = synthesize("low", 0, fake_ao)
    paths = {"model": str(tmp_path / "face.h5"), "deluminated": str(tmp_path / "delum.h5"),
             "transfer_model": str(tmp_path / "tm.h5")}
    write_model(syn.face, paths["model"])
    write_model(syn.deluminated, paths["deluminated"])
    face, delum = read_model(paths["model"]), read_model(paths["deluminated"])
    write_transfer_model(build(delum, 3, 6, lambda p, t, n: tr.unoccluded_transfer(n, 3) * 0.9, backend="analytic"),
                         paths["transfer_model"])
    tm = read_transfer_model(paths["transfer_model"])
    settings = q.QuantitativeSettings(targets=2, candidates=3, iterations=20, n_shape=5, n_color=5)
    here = run_steps(quantitative_steps(face, delum, tm, settings, str(tmp_path / "here")))
    w = Worker("quantitative", {**paths, "settings": asdict(settings), "out": str(tmp_path / "there")})
    msgs = drain(w, timeout=300)
    assert msgs[-1][0] == "result", msgs[-1]
    there = msgs[-1][1]
    assert there == str(tmp_path / "there" / "report.md") and here == str(tmp_path / "here" / "report.md")
    assert [m[1:3] for m in msgs if m[0] == "progress"] == [(0, 2), (1, 2), (2, 2)]
    # bit for bit, although the worker runs one BLAS thread and this process the machine's: the
    # sums that would depend on the thread count are einsums (model.coefficients, the light solver)
    assert (tmp_path / "there" / "metrics.csv").read_text() == (tmp_path / "here" / "metrics.csv").read_text()


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(signal, "SIGPIPE"), reason="POSIX signals")
def test_a_dead_worker_cannot_end_a_parent_that_dies_of_sigpipe(tmp_path, repo):
    """Blender keeps SIGPIPE's default action (terminate): the parent here does too. Its worker is
    killed, then the parent writes to the dead worker's pipe (a stop line, a close) again and again;
    it must live on — the client ignores SIGPIPE once it starts a worker. A parent that writes to
    a dead child's pipe without that dies of SIGPIPE (the second part shows the check can fail)."""
    script = tmp_path / "parent.py"
    script.write_text(textwrap.dedent(f"""
        import os, signal, subprocess, sys, time
        sys.path.insert(0, {str(repo.parent)!r})
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)           # as in Blender
        if sys.argv[1] == "bare":
            p = subprocess.Popen([sys.executable, "-c", "pass"], stdin=subprocess.PIPE)
            p.wait()
            for _ in range(50):
                p.stdin.write(b"stop\\n" * 1000)
                p.stdin.flush()
            print("alive")
            sys.exit(0)
        import importlib.util
        spec = importlib.util.spec_from_file_location("momo_prt", {str(repo / "__init__.py")!r},
                                                      submodule_search_locations=[{str(repo)!r}])
        m = importlib.util.module_from_spec(spec); sys.modules["momo_prt"] = m; spec.loader.exec_module(m)
        from momo_prt.core.worker.client import Worker
        w = Worker("selftest", {{"steps": 100000, "sleep": 0.01}}, interval=0.05)
        deadline = time.monotonic() + 30
        while not w.ready and time.monotonic() < deadline:
            w.poll(timeout=0.1)
        os.kill(w.process.pid, signal.SIGKILL)
        w.process.wait()
        for _ in range(50):
            try:
                w.process.stdin.write(b"stop\\n" * 1000)
                w.process.stdin.flush()
            except BrokenPipeError:
                pass
        w.stop(timeout=0.5)
        print("alive")
    """))
    r = subprocess.run([sys.executable, str(script), "worker"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "alive" in r.stdout, (r.returncode, r.stderr[-2000:])
    bare = subprocess.run([sys.executable, str(script), "bare"], capture_output=True, text=True, timeout=60)
    assert bare.returncode == -signal.SIGPIPE, (bare.returncode, bare.stderr[-500:])


@pytest.mark.slow
def test_a_joint_fit_in_a_worker_equals_the_joint_fit_in_this_process(fit_inputs):
    """The fit's worker task with two photos (the target and a copy shifted by 6 px) gives the
    state the same steps give here."""
    path, model, target, lms, options = fit_inputs
    options = dataclasses.replace(options, iterations=40, mode_finder_iterations=3)
    mirrored = np.roll(target, 6, axis=1)
    lms2 = [type(lm)(lm.name, (lm.point[0] + 6, lm.point[1]), lm.visible) for lm in lms]
    setups = [FitSetup(model, target, lms, options), FitSetup(model, mirrored, lms2, options)]
    here = run_steps(fit_progress(setups))
    photos = [{"inputs": FitInputs(path, "", [(lm.name, lm.point, lm.visible) for lm in ls], options).as_dict(),
               "target": t} for ls, t in ((lms, target), (lms2, mirrored))]
    msgs = drain(Worker("fit", {"photos": photos}, interval=0.02))
    assert msgs[-1][0] == "result", msgs[-1]
    there = msgs[-1][1]
    assert there == here and len(there["best"]) == 2 and "inconsistent" in there
    assert from_json(there["best"][0]).momo.shape == from_json(there["best"][1]).momo.shape
