"""The quantitative experiment and the transfer-model build on a real Dask cluster — a
`dask scheduler` and `dask worker` processes on 127.0.0.1, driven through cli.py (no mocks).

Identical outputs, bit for bit, whatever the BLAS thread counts: the local reference runs with
the machine's, the nanny-less workers with theirs; the sums that would depend on it (the
target's projection, the light solver) are computed by einsum in one fixed order."""
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from momo_prt.core.files.transfer_model_io import read_transfer_model

pytestmark = pytest.mark.cluster


@pytest.fixture(autouse=True)
def dask_installed(require):
    from momo_prt.core.worker import cluster
    require(cluster.available() is None, str(cluster.available()) + " (./run test installs them in its main venv)")
DASK = str(Path(sys.executable).parent / "dask")


def _port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cluster:
    """A real scheduler and worker processes (no nanny: killing one is losing a machine)."""

    def __init__(self, tmp, workers=2):
        self.address = f"tcp://127.0.0.1:{_port()}"
        self.tmp = tmp
        port = self.address.rsplit(":", 1)[1]
        self.scheduler = self._start("scheduler", [DASK, "scheduler", "--host", "127.0.0.1", "--port", port,
                                                   "--no-dashboard"])
        self.workers = [self._start(f"worker{i}", [DASK, "worker", self.address, "--nthreads", "1", "--no-nanny",
                                                   "--no-dashboard", "--name", f"w{i}",
                                                   "--local-directory", str(tmp / f"w{i}")])
                        for i in range(workers)]
        from distributed import Client
        deadline = time.monotonic() + 60
        while True:
            try:
                with Client(self.address, timeout="5s") as c:
                    if len(c.scheduler_info()["workers"]) == workers:
                        break
            except OSError:
                pass
            assert time.monotonic() < deadline, "the Dask cluster did not start: " + self.logs()
            time.sleep(0.5)

    def _start(self, name, cmd):
        log = open(self.tmp / f"{name}.log", "w")
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)

    def logs(self):
        return "\n".join(p.read_text()[-2000:] for p in self.tmp.glob("*.log"))

    def close(self):
        for p in [*self.workers, self.scheduler]:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


@pytest.fixture()
def cluster(tmp_path):
    c = Cluster(tmp_path)
    yield c
    c.close()


@pytest.fixture(scope="module")
def models(synthetic_low, tmp_path_factory, cli):
    d = tmp_path_factory.mktemp("cluster_models")
    r = cli("transfer-model", synthetic_low["deluminated"], "--out", d / "tm.h5", "--components", "3", "--shapes",
            "6", "--expression-components", "0", "--samples", "64", "--cache", d / "cache")
    assert r.returncode == 0, r.stderr
    return {"model": synthetic_low["face"], "deluminated": synthetic_low["deluminated"], "tm": str(d / "tm.h5")}


def _experiment(models, out, *extra, targets=3, iterations=30):
    return [sys.executable, str(Path(__file__).parents[2] / "cli.py"), "experiment", "quantitative",
            "--model", models["model"], "--deluminated", models["deluminated"], "--transfer-model", models["tm"],
            "--targets", str(targets), "--candidates", "5", "--iterations", str(iterations), "--out", str(out), *extra]


def _run(cmd, **kw):
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)


def _last_json(r):
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_experiment_and_transfer_model_on_the_cluster_equal_local_runs(cluster, models, tmp_path):
    local = _run(_experiment(models, tmp_path / "local"))
    assert local.returncode == 0, local.stderr
    r = _run(_experiment(models, tmp_path / "dask", "--scheduler", cluster.address))
    assert r.returncode == 0, r.stderr + cluster.logs()
    assert _last_json(r)["tasks_sent"] == 3
    assert (tmp_path / "dask" / "metrics.csv").read_text() == (tmp_path / "local" / "metrics.csv").read_text()
    assert "per worker" in r.stderr and "3/3 tasks" in r.stderr
    # the transfer model: one bake per task, the same file as a local Embree build
    base = [sys.executable, str(Path(__file__).parents[2] / "cli.py"), "transfer-model", models["deluminated"],
            "--components", "3", "--shapes", "6", "--expression-components", "0", "--samples", "64"]
    a = _run(base + ["--out", str(tmp_path / "tm_local.h5"), "--cache", str(tmp_path / "c_local"),
                     "--ray-method", "embree"])
    b = _run(base + ["--out", str(tmp_path / "tm_dask.h5"), "--cache", str(tmp_path / "c_dask"),
                     "--scheduler", cluster.address])
    assert a.returncode == 0 and b.returncode == 0, a.stderr + b.stderr
    assert _last_json(b)["tasks_sent"] == 8
    ta, tb = read_transfer_model(tmp_path / "tm_local.h5"), read_transfer_model(tmp_path / "tm_dask.h5")
    np.testing.assert_array_equal(ta.T0, tb.T0)
    np.testing.assert_array_equal(ta.T, tb.T)
    assert ta.held_out == tb.held_out
    # again: everything is cached, nothing is sent
    b2 = _run(base + ["--out", str(tmp_path / "tm_dask2.h5"), "--cache", str(tmp_path / "c_dask"),
                      "--scheduler", cluster.address])
    assert b2.returncode == 0 and _last_json(b2)["tasks_sent"] == 0


def _wait_for(paths_glob, folder, n, proc, timeout=300):
    deadline = time.monotonic() + timeout
    while len(list(folder.glob(paths_glob))) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no target finished in time"
        time.sleep(0.1)


def test_a_worker_killed_mid_run_and_an_interrupted_client(cluster, models, tmp_path):
    local = _run(_experiment(models, tmp_path / "local", targets=4, iterations=150))
    assert local.returncode == 0, local.stderr
    # a worker dies after the first target: its task runs again on the other; nothing lost or doubled
    proc = subprocess.Popen(_experiment(models, tmp_path / "killed", "--scheduler", cluster.address, targets=4,
                                        iterations=150), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for("targets/target_*.json", tmp_path / ".killed.partial", 1, proc)     # the run's work in progress
    os.killpg(cluster.workers[0].pid, signal.SIGKILL)
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err + cluster.logs()
    assert (tmp_path / "killed" / "metrics.csv").read_text() == (tmp_path / "local" / "metrics.csv").read_text()
    # the client interrupted after the first target: a second run sends only the missing ones
    # Ctrl-C as in a terminal's foreground: a suite started in the background (`cmd &`) passes SIGINT
    # on ignored, and the command rightly keeps ignoring it (it then ran to its end: exit 0)
    proc = subprocess.Popen(_experiment(models, tmp_path / "resumed", "--scheduler", cluster.address, targets=4,
                                        iterations=150), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    _wait_for("targets/target_*.json", tmp_path / ".resumed.partial", 1, proc)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    cached = len(list((tmp_path / ".resumed.partial").glob("targets/target_*.json")))
    left = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.glob("*resumed*/**/*"))   # what a failure left
    assert 1 <= cached < 4 and proc.returncode == 130 and "the same command resumes from it" in err, \
        (proc.returncode, err, out, left)
    assert not (tmp_path / "resumed").exists()
    r = _run(_experiment(models, tmp_path / "resumed", "--scheduler", cluster.address, targets=4, iterations=150))
    assert r.returncode == 0, r.stderr
    assert _last_json(r)["tasks_sent"] == 4 - cached
    assert (tmp_path / "resumed" / "metrics.csv").read_text() == (tmp_path / "local" / "metrics.csv").read_text()


def test_bad_addresses_and_a_scheduler_that_goes_away(cluster, models, tmp_path):
    r = _run(_experiment(models, tmp_path / "bad", "--scheduler", f"tcp://127.0.0.1:{_port()}"))
    assert r.returncode == 1 and "cannot reach the Dask scheduler" in r.stderr and r.stderr.count("\n") == 1, r.stderr
    r = _run(_experiment(models, tmp_path / "bad", "--cluster", "local:x"))
    assert r.returncode == 1 and "--cluster: expected local or local:N" in r.stderr
    proc = subprocess.Popen(_experiment(models, tmp_path / "gone", "--scheduler", cluster.address, targets=6,
                                        iterations=200), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for("targets/target_*.json", tmp_path / ".gone.partial", 1, proc)
    os.killpg(cluster.scheduler.pid, signal.SIGKILL)
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 1, err
    lines = [l for l in err.splitlines() if l.startswith("error:")]
    assert len(lines) == 1 and "run again to resume" in lines[0], err
    assert len(list((tmp_path / ".gone.partial").glob("targets/target_*.json"))) >= 1      # what finished is kept


def test_a_local_cluster(models, tmp_path):
    r = _run(_experiment(models, tmp_path / "lc", "--cluster", "local:2", targets=2))
    assert r.returncode == 0, r.stderr
    assert _last_json(r)["tasks_sent"] == 2 and (tmp_path / "lc" / "metrics.csv").exists()


def test_the_experiments_panel_runs_on_a_scheduler(cluster, models, tmp_path):
    """From Blender: the scene's Dask scheduler address; the operator's execute() drives the same job."""
    import bpy
    local = _run(_experiment(models, tmp_path / "local", targets=2))
    assert local.returncode == 0, local.stderr
    bpy.ops.momo_prt.import_model(filepath=models["model"])
    s = bpy.context.scene.momo_prt
    s.deluminated_model_path, s.transfer_model_path = models["deluminated"], models["tm"]
    s.experiment_targets, s.experiment_candidates, s.experiment_iterations = 2, 5, 30
    s.experiment_folder, s.experiment_scheduler = str(tmp_path / "panel"), cluster.address
    s.fit_seed = 0
    assert bpy.ops.momo_prt.run_experiment(kind="QUANTITATIVE") == {"FINISHED"}
    assert (tmp_path / "panel" / "quantitative" / "metrics.csv").read_text() == \
        (tmp_path / "local" / "metrics.csv").read_text()
