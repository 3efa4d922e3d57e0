"""Fault injection for the long commands (issue: outputs as one set): texture, transfer-model,
deluminate and the quantitative experiment, run as child processes and killed (SIGKILL) just
before each of their renames (``MOMO_PRT_FAULT_AT_REPLACE``, core/files/atomic.py) and at random
moments, and stopped by Ctrl-C. Afterwards the output is always exactly a complete old or a
complete new result (a set as its manifest lists it; a file readable and equal to a full run's),
an earlier complete result is never lost, and after the next run no temporary file, staging
folder or lock is left. (``fit``'s own cases: test_fit_cli_prt.py.)"""
from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from momo_prt.core.files.output_set import is_complete, read_manifest

pytestmark = [pytest.mark.slow, pytest.mark.lane_b]      # long: CI runs it in lane B (./run)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory, repo):
    """The low synthetic model, its transfer model and deluminated model, a photo and its fit."""
    from momo_prt.blender.images import write_png
    from momo_prt.blender.raycast import ambient_occlusion
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.files.params_io import write_rps
    from momo_prt.core.synthetic import photo_target, write_synthetic
    d = tmp_path_factory.mktemp("faults")
    paths = write_synthetic(d / "m", "low", 0, ambient_occlusion)
    img, lms, truth = photo_target(read_model(paths["face"]), 96, 5)
    write_png(d / "photo.png", img)
    write_rps(d / "fit.rps", truth)
    from momo_prt.core.files.landmarks import write_tlms
    write_tlms(d / "photo.tlms", lms)
    assert _run(repo, _transfer_model_args(paths["deluminated"], d / "tm.h5")).returncode == 0
    assert _run(repo, ["deluminate", paths["face"], "--transfer-model", d / "tm.h5", "--out", d / "d.h5"]
                ).returncode == 0
    return {**paths, "tm": d / "tm.h5", "delum": d / "d.h5", "photo": d / "photo.png", "fit": d / "fit.rps",
            "landmarks": d / "photo.tlms"}


def _transfer_model_args(model, out, shapes=6, samples=64):
    return ["transfer-model", model, "--out", out, "--components", "2", "--shapes", str(shapes), "--samples",
            str(samples), "--expression-components", "0"]


def _foreground():
    """A child's SIGINT at its default, as a terminal's foreground command has it (a suite started
    in the background hands SIGINT on ignored, and an ignored SIGINT stays ignored in the CLI)."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _run(repo, args, fault=None, **kw):
    """The command as a child process; ``fault``: MOMO_PRT_FAULT_AT_REPLACE (K or K:SIGNAL)."""
    env = {**os.environ, **({"MOMO_PRT_FAULT_AT_REPLACE": str(fault)} if fault else {})}
    return subprocess.run([sys.executable, str(repo / "cli.py"), *map(str, args)], env=env, capture_output=True,
                          text=True, timeout=300, preexec_fn=_foreground, **kw)


def _at_each_rename(repo, args, check, stride):
    """Kill the command before its k-th rename for k = 1, 1 + stride, … until a run ends normally
    (k beyond its renames), then at each k of that last stride (the commit's renames are the last
    ones); ``check()`` after every run. Returns the largest k at which a run was killed (a run's
    renames, when nothing is cached between runs) and the number of killed runs."""
    renames, killed, k = 0, 0, 1
    while True:
        r = _run(repo, args, fault=k)
        check()
        if r.returncode == 0:
            break
        assert r.returncode == -signal.SIGKILL, r.stderr
        renames, killed = k, killed + 1
        k += stride
    for k2 in range(max(1, k - stride + 1), k):
        rc = _run(repo, args, fault=k2).returncode
        assert rc in (0, -signal.SIGKILL)
        check()
        renames, killed = max(renames, k2 if rc else 0), killed + bool(rc)
    return renames, killed


def _at_random_moments(repo, args, check, seconds, n=2, seed=0):
    for delay in np.random.default_rng(seed).uniform(0.3, seconds, n):
        p = subprocess.Popen([sys.executable, str(repo / "cli.py"), *map(str, args)], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
        time.sleep(delay)
        p.kill()
        p.wait()
        check()


def _newer(paths, since):
    """The paths modified after ``since`` (a file removed meanwhile is not)."""
    out = []
    for f in paths:
        try:
            if f.stat().st_mtime > since:
                out.append(f)
        except FileNotFoundError:
            pass
    return out


def _complete_set(out):
    """``out`` is a complete set (an interrupted run's too): manifest complete, every file as
    listed, nothing else."""
    m = read_manifest(out)
    assert m and m["complete"] and (m["interrupted"] or is_complete(out)), out
    listed = set(m["files"]) | {"manifest.json"}
    present = {os.path.relpath(os.path.join(root, n), out) for root, _, names in os.walk(out) for n in names}
    assert present == listed, present ^ listed
    for name, f in m["files"].items():
        assert hashlib.sha256((out / name).read_bytes()).hexdigest() == f["sha256"], name
    assert 0 < sum(f["bytes"] for f in m["files"].values()) <= m["estimated_bytes"]     # the space check's bound
    return m


def _nothing_left(folder):
    left = [os.path.join(root, n) for root, dirs, names in os.walk(folder) for n in names + dirs
            if n.endswith((".tmp", ".lock")) or ".staging-" in n or ".partial" in n]
    assert not left, left


def test_a_fit_killed_or_interrupted_at_each_rename_keeps_the_finished_one(repo, inputs, tmp_path):
    """SIGKILL before each rename: the finished fit stays or the new one is whole. Ctrl-C
    (SIGINT) at each rename: the set is still written whole (the interrupt waits for it), marked
    interrupted, and put beside the finished fit, which stays."""
    out = tmp_path / "fit"
    args = ["fit", inputs["face"], "--image", inputs["photo"], "--landmarks", inputs["landmarks"], "--out", out,
            "--iterations", "60", "--landmark-iterations", "20", "--shape-components", "5", "--color-components", "5",
            "--no-mode-finder"]          # the renames are what is tested: the chain alone, at each kill
    assert _run(repo, args).returncode == 0
    first = _complete_set(out)
    fit = (out / "fit.rps").read_bytes()

    def check():
        m = _complete_set(out)
        assert not m["interrupted"] and (out / "fit.rps").read_bytes() == fit       # the same seed: the same fit
    renames, _ = _at_each_rename(repo, args, check, stride=1)
    assert renames == len(first["files"]) + 2        # each file, the exchange, the move to .previous
    for k in (1, renames // 2, renames - 1, renames):
        r = _run(repo, args, fault=f"{k}:INT")
        assert r.returncode == 130, r.stderr
        check()
        beside = tmp_path / "fit.interrupted"
        m = _complete_set(beside)
        assert m["interrupted"] and set(m["files"]) == set(first["files"]), k
    assert _run(repo, args).returncode == 0
    check()
    _nothing_left(tmp_path)


def test_texture_killed_at_each_rename_and_at_random_keeps_a_whole_set(repo, inputs, tmp_path):
    out = tmp_path / "tex"
    args = ["texture", inputs["face"], "--fit", inputs["fit"], "--image", inputs["photo"], "--out", out,
            "--size", "64"]
    assert _run(repo, args).returncode == 0
    first = _complete_set(out)

    def check():
        m = _complete_set(out)
        assert {k: v["sha256"] for k, v in m["files"].items()} == {k: v["sha256"] for k, v in first["files"].items()}
    assert _at_each_rename(repo, args, check, stride=2)[0] == 7     # 5 files, the exchange, .previous
    _at_random_moments(repo, args, check, 1.5)
    assert _run(repo, args).returncode == 0
    check()
    _nothing_left(tmp_path)


def test_transfer_model_and_deluminate_killed_at_each_rename_leave_the_old_file_or_a_whole_new_one(
        repo, inputs, tmp_path):
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.files.transfer_model_io import read_transfer_model
    ref_tm = read_transfer_model(inputs["tm"])
    ref_delum = read_model(inputs["delum"])
    out = tmp_path / "tm.h5"
    args = _transfer_model_args(inputs["deluminated"], out)

    def check_tm(from_scratch=False):
        if out.exists():                                  # no file before the first run completes
            np.testing.assert_allclose(read_transfer_model(out).T, ref_tm.T, atol=1e-6)
        if from_scratch:                                  # the next run bakes everything again
            shutil.rmtree(tmp_path / ".transfer-cache", ignore_errors=True)
    # each of the 8 bakes' cache writes and the model's own
    assert _at_each_rename(repo, args, lambda: check_tm(from_scratch=True), stride=1)[0] == 9
    _at_random_moments(repo, args + ["--cache", tmp_path / "fresh-cache"], check_tm, 1.0)
    # Ctrl-C while a longer build bakes (other settings: its model would differ): --out untouched
    longer = _transfer_model_args(inputs["deluminated"], out, shapes=40, samples=1024)
    p = subprocess.Popen([sys.executable, str(repo / "cli.py"), *map(str, longer)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, preexec_fn=_foreground)
    time.sleep(3.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and err.strip().splitlines()[-1] == "error: interrupted", err
    check_tm()
    assert _run(repo, args).returncode == 0 and _run(repo, args + ["--cache", tmp_path / "fresh-cache"]).returncode == 0
    check_tm()

    dout = tmp_path / "d.h5"
    dargs = ["deluminate", inputs["face"], "--transfer-model", inputs["tm"], "--out", dout]

    def check_delum():
        if dout.exists():
            np.testing.assert_array_equal(read_model(dout).color.mean, ref_delum.color.mean)
    assert _at_each_rename(repo, dargs, check_delum, stride=1)[0] == 1
    assert _run(repo, dargs).returncode == 0
    check_delum()
    _nothing_left(tmp_path)


def test_the_experiment_killed_at_each_rename_resumes_and_never_loses_the_complete_report(repo, inputs, tmp_path):
    out = tmp_path / "Q"
    args = ["experiment", "quantitative", "--model", inputs["face"], "--deluminated", inputs["delum"],
            "--transfer-model", inputs["tm"], "--out", out, "--targets", "2", "--candidates", "2",
            "--iterations", "10"]
    assert _run(repo, args).returncode == 0
    first = _complete_set(out)
    metrics = (out / "metrics.csv").read_text()

    def check():
        _complete_set(out)
        assert (out / "metrics.csv").read_text() == metrics       # the same settings: the same numbers
    assert _at_each_rename(repo, args, check, stride=9)[0] >= 10
    _at_random_moments(repo, args, check, 2.5)
    # Ctrl-C in the middle of a run with more targets: the complete report stays, the finished
    # targets are kept and the next run resumes from them
    more = [{"2": "3", "10": "300"}.get(a, a) for a in args]
    started = time.time()               # a target this run finished (killed runs may have left some)
    p = subprocess.Popen([sys.executable, str(repo / "cli.py"), *map(str, more)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, preexec_fn=_foreground)
    deadline = time.monotonic() + 120                 # the first of three targets finished, then Ctrl-C
    while not _newer((tmp_path / ".Q.partial").glob("targets/target_*.json"), started):
        assert p.poll() is None and time.monotonic() < deadline, p.communicate()
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "the same command resumes from it" in err, err
    assert (tmp_path / ".Q.partial").is_dir()
    check()
    r = _run(repo, more)
    assert r.returncode == 0 and "resuming from" in r.stderr, r.stderr
    m = _complete_set(out)
    assert m["options"]["targets"] == 3 and m["inputs"]["model"] == str(inputs["face"])
    assert len((out / "metrics.csv").read_text().splitlines()) == 1 + 2 * 3
    assert read_manifest(tmp_path / "Q.previous")["options"]["targets"] == 2 and first["complete"]
    _nothing_left(tmp_path)
