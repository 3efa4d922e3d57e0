"""Work in forked children (core/forked.py): values and exceptions come back, unwanted children
end, the caller's order is kept — and a fit whose mode-finder starts are searched side by side is
the fit searched one start after the other, bit for bit."""
from __future__ import annotations

import os
import time

import numpy as np
import pytest

from momo_prt.core import forked
from momo_prt.core.fitting.problem.options import FitOptions
from momo_prt.core.fitting.problem.setup import FitSetup
from momo_prt.core.fitting.running.run import FitRun
from momo_prt.core.synthetic import synthesize
from momo_prt.core.uncertainty.posterior import calibration_targets

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork on this platform: everything runs in one process")


def test_a_forked_call_returns_its_value_computed_in_another_process():
    pid, value = forked.Forked(lambda: (os.getpid(), np.arange(5.0) * 2)).result()
    assert pid != os.getpid()
    assert np.array_equal(value, [0, 2, 4, 6, 8])


def test_a_forked_calls_exception_is_raised_in_the_caller():
    def fails():
        raise ValueError("bad start: shape (3,) expected")
    with pytest.raises(ValueError, match="bad start"):
        forked.Forked(fails).result()


def test_a_child_that_dies_without_a_result_is_an_error_not_a_hang():
    with pytest.raises(RuntimeError, match="ended without a result"):
        forked.Forked(lambda: os._exit(3)).result()


def test_a_cancelled_child_is_ended_and_reaped():
    f = forked.Forked(lambda: time.sleep(60))
    pid = f._pid
    t0 = time.perf_counter()
    f.cancel()
    assert time.perf_counter() - t0 < 10
    with pytest.raises(ChildProcessError):          # reaped: no zombie left
        os.waitpid(pid, os.WNOHANG)


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_ahead_gives_every_value_in_order_and_the_first_is_the_callers(workers):
    calls = [lambda k=k: (k, os.getpid()) for k in range(5)]
    ahead = forked.Ahead(calls, workers)
    got = []
    try:
        for k in range(len(calls)):
            ahead.fill(k)
            got.append(ahead.take(k) if ahead.running(k) else calls[k]())
    finally:
        ahead.close()
    assert [k for k, _ in got] == list(range(5))
    assert got[0][1] == os.getpid()                 # never ahead: the caller shows its progress
    elsewhere = sum(pid != os.getpid() for _, pid in got)
    assert elsewhere == 0 if workers == 1 else elsewhere >= 1


def test_jobs_follow_the_environment(monkeypatch):
    monkeypatch.setenv(forked.JOBS_ENV, "1")
    assert forked.jobs() == 1
    monkeypatch.setenv(forked.JOBS_ENV, "3")
    assert forked.jobs() == 3
    monkeypatch.delenv(forked.JOBS_ENV)
    assert forked.jobs() == len(os.sched_getaffinity(0))


@pytest.fixture(scope="module")
def target(fake_ao):
    model = synthesize("low", 0, fake_ao).face.truncate(10, 10, 0).neutral()
    img, lms, _ = calibration_targets(model, 1, 11)[0]
    return model, np.round(img * 255) / 255, lms


def _fit(target, monkeypatch, jobs):
    monkeypatch.setenv(forked.JOBS_ENV, str(jobs))
    model, img, lms = target
    o = FitOptions(iterations=60, landmark_iterations=60, n_shape=10, n_color=10, n_expression=0, mode_finder=True,
                   mode_finder_iterations=5, mode_finder_starts=3, seed=4)
    run = FitRun(FitSetup(model, img, lms, o))
    steps = [(s.phase, s.iteration, s.accepted, s.log_image, s.log_landmarks, s.log_prior) for s in run.steps()]
    return steps, run.result


def test_a_fit_with_its_starts_searched_side_by_side_is_the_fit_searched_in_turn(target, monkeypatch):
    parents = []
    real = forked.Forked.__init__

    def counted(self, call):
        parents.append(os.getpid())
        real(self, call)
    monkeypatch.setattr(forked.Forked, "__init__", counted)
    one_steps, one = _fit(target, monkeypatch, 1)
    assert not parents
    two_steps, two = _fit(target, monkeypatch, 2)
    assert len(parents) >= 1                        # a start was searched in a child
    assert one_steps == two_steps                   # every step, the children's replayed in order
    assert one.best == two.best and one.best_posterior == two.best_posterior
    assert one.acceptance == two.acceptance


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="Linux's parent-death signal")
def test_a_child_ends_with_its_parent(tmp_path):
    """A fit killed mid-search leaves no forked search behind."""
    import subprocess
    import sys
    script = tmp_path / "parent.py"
    pidfile = tmp_path / "child.pid"
    script.write_text(
        "import os, sys, time\n"
        f"sys.path.insert(0, {str(pathlib_root())!r})\n"
        "from core import forked\n"
        f"f = forked.Forked(lambda: (open({str(pidfile)!r}, 'w').write(str(os.getpid())), time.sleep(60)))\n"
        "time.sleep(60)\n")
    parent = subprocess.Popen([sys.executable, str(script)])
    try:
        deadline = time.time() + 30
        while not (pidfile.exists() and pidfile.read_text()) and time.time() < deadline:
            time.sleep(0.05)
        child = int(pidfile.read_text())
    finally:
        parent.kill()
        parent.wait()
    deadline = time.time() + 10
    while time.time() < deadline and _alive(child):
        time.sleep(0.05)
    assert not _alive(child)


def pathlib_root():
    import pathlib
    return pathlib.Path(__file__).resolve().parents[2]


def _alive(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            return "State:\tZ" not in f.read()
    except FileNotFoundError:
        return False


def test_a_joint_fit_with_its_photos_linearised_side_by_side_is_the_same_fit(fake_ao, monkeypatch):
    """Several photos: each photo's part of the mode finder's linearisation computed in a child
    (core/fitting/mode/photos_system.py) gives the fit computed in one process, bit for bit."""
    from momo_prt.core.render.params import MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
    from momo_prt.core.render.renderer import MoMoRenderer
    model = synthesize("low", 0, fake_ao).face.truncate(8, 8, 0).neutral()
    rng = np.random.default_rng(5)
    shape, color = tuple(rng.normal(0, 1, 8)), tuple(rng.normal(0, 1, 8))
    r = MoMoRenderer(model)
    o = FitOptions(iterations=30, landmark_iterations=40, n_shape=8, n_color=8, n_expression=0, mode_finder=True,
                   mode_finder_iterations=4, mode_finder_starts=1, seed=2)
    setups = []
    for yaw in (-0.5, 0.0, 0.5):
        p = RenderParameter.default_square().fit_to_image_size(96, 96).with_pose(
            Pose(1.0, (0, 0, -1000), yaw=yaw)).with_environment_map(
            SphericalHarmonicsLight(np.vstack([np.ones((1, 3)), np.zeros((8, 3))]))).with_momo(MoMoInstance(shape, color))
        img = r.render(p)
        img[img[..., 3] == 0, :3] = 0.4
        img[..., 3] = 1.0
        setups.append(FitSetup(model, img, [lm for lm in r.render_landmarks(p, occlusion=True) if lm.visible], o))
    from momo_prt.core.fitting.mode import photos_system
    forks = []
    real = forked.Forked.__init__

    def counted(self, call):
        forks.append(call)
        real(self, call)
    monkeypatch.setattr(forked.Forked, "__init__", counted)
    results = []
    for jobs, work in ((1, 0), (2, 0), (2, photos_system.FORK_WORK)):
        monkeypatch.setenv(forked.JOBS_ENV, str(jobs))
        monkeypatch.setattr(photos_system, "FORK_WORK", work)    # 0: these small photos forked too
        forks.clear()
        run = FitRun(list(setups))
        steps = [(s.phase, s.iteration, s.accepted, s.log_image, s.log_landmarks, s.log_prior) for s in run.steps()]
        results.append((steps, run.result.best, run.result.best_posterior, len(forks)))
    (one, best1, post1, n1), (two, best2, post2, n2), (small, best3, _, n3) = results
    assert n1 == 0 and n2 > 0
    assert n3 == 0                  # photos this small are not worth a fork: linearised in turn
    assert one == two == small and best1 == best2 == best3 and post1 == post2


def test_macos_forks_only_when_asked(monkeypatch):
    """Apple's Accelerate BLAS is not safe in a forked child: one process there unless MOMO_PRT_JOBS says."""
    monkeypatch.delenv(forked.JOBS_ENV, raising=False)
    monkeypatch.setattr(forked.sys, "platform", "darwin")
    assert forked.jobs() == 1
    monkeypatch.setenv(forked.JOBS_ENV, "2")
    assert forked.jobs() == 2


def test_a_child_never_returns_into_the_callers_code(tmp_path):
    """Whatever fails in the child — here its pipe is gone before it writes (BrokenPipeError: Python
    ignores SIGPIPE) — it ends there: the caller's code after the fork runs in the caller only."""
    marker = tmp_path / "after_fork"
    f = forked.Forked(lambda: time.sleep(0.3) or b"x" * (1 << 20))
    with open(marker, "a") as out:                  # a child that came back would write here too
        out.write(f"{os.getpid()}\n")
    os.close(f._read)
    f._read, f._done = None, True
    deadline = time.time() + 20
    while time.time() < deadline and os.waitpid(f._pid, os.WNOHANG) == (0, 0):
        time.sleep(0.05)
    else:
        if time.time() >= deadline:
            os.kill(f._pid, 9)
            os.waitpid(f._pid, 0)
            pytest.fail("the child went on running the caller's code")
    assert marker.read_text().split() == [str(os.getpid())]
