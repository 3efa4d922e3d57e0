"""Running the expensive loops on a Dask cluster (``dask.distributed``, an optional dependency:
imported only here, only when asked for).

``connect(scheduler=ADDRESS)`` joins a running ``dask scheduler``; ``connect(cluster="local:N")``
starts a local cluster of N worker processes (one thread each). Then:

* **Code**: the client zips this ``core`` package as the top-level package ``momo_prt_core``
  and uploads it to every worker (``Client.upload_file``; workers that join later get it too).
  Workers need only Python with numpy, scipy and h5py (and embreex for bakes) — the same
  versions as the client, since results are plain arrays. Tasks are sent as
  ``(module, function, arguments)`` through one small function pickled by value, which imports
  ``momo_prt_core.<module>`` on the worker.
* **Data**: model and transfer-model files are read by the client, and their bytes scattered
  to every worker once (``broadcast``), named by their SHA-256; a worker writes each to its
  temporary folder once (``momo_prt_cluster/<sha256>.h5``) and reads it from there: no shared
  file system is needed.
* **Failures**: a worker that dies mid-task makes the scheduler run the task again elsewhere
  (Dask's own retry); each result is gathered exactly once by the client, which writes the
  caches (per-target JSON, per-bake .npy) as results arrive, so an interrupted run resumes
  with only the missing tasks. A scheduler that cannot be reached or goes away ends the run
  with one line; what finished is kept.
"""
from __future__ import annotations

import hashlib
import importlib
import io
import logging
import os
import sys
import tempfile
import zipfile

from ..errors import MomoError
from ..files.atomic import atomic_path

PACKAGE_ON_WORKERS = "momo_prt_core"
CONNECT_TIMEOUT = "10s"
PINS = ("dask==2026.11.0", "distributed==2026.11.0")


class ClusterError(MomoError):
    pass


def available() -> str | None:
    """None when dask.distributed can be imported, else why not."""
    try:
        import distributed  # noqa: F401
    except ImportError as e:
        return f"Dask is not installed ({e}): pip install {' '.join(PINS)}"
    return None


def parse_cluster(text: str) -> int:
    """``local`` or ``local:N`` → N worker processes (default: the CPU count)."""
    if text == "local":
        return os.cpu_count() or 1
    if text.startswith("local:"):
        try:
            n = int(text.split(":", 1)[1])
        except ValueError:
            n = 0
        if n >= 1:
            return n
    raise ClusterError(f"--cluster: expected local or local:N (N ≥ 1 worker processes), got '{text}'")


def connect(scheduler: str | None = None, cluster: str | None = None):
    """A ``distributed.Client`` on the scheduler at ``scheduler`` or on a new local cluster; the
    package is uploaded to the workers. One-line :class:`ClusterError` when it cannot connect."""
    why = available()
    if why:
        raise ClusterError(why)
    from distributed import Client, LocalCluster
    logging.getLogger("distributed").setLevel(logging.ERROR)
    try:
        if scheduler:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        else:
            import dask
            n = parse_cluster(cluster or "local")
            # the workers' statistical profiler samples every thread's stack 100× a second, which
            # slows the GIL-bound fits (docs/results.md, Dask); the local workers run without it
            with dask.config.set({"distributed.worker.profile.enabled": False}):
                client = Client(LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                             dashboard_address=None, silence_logs=logging.ERROR))
    except ClusterError:
        raise
    except (OSError, TimeoutError) as e:
        raise ClusterError(f"cannot reach the Dask scheduler at {scheduler}: {str(e).splitlines()[0]}") from None
    ship_code(client)
    return client


def package_zip() -> bytes:
    """This ``core`` package as a zip whose top-level package is ``momo_prt_core``."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))     # core/, above worker/
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for folder, dirs, files in os.walk(root):
            dirs[:] = sorted(d for d in dirs if d != "__pycache__")
            for f in sorted(files):
                if f.endswith(".py"):
                    full = os.path.join(folder, f)
                    z.write(full, os.path.join(PACKAGE_ON_WORKERS, os.path.relpath(full, root)))
    return buf.getvalue()


def ship_code(client) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, PACKAGE_ON_WORKERS + ".zip")
        with open(path, "wb") as f:
            f.write(package_zip())
        client.upload_file(path, load=True)


class SharedFile:
    """A file's bytes on every worker (scattered once), named by their SHA-256."""

    def __init__(self, client, path):
        with open(path, "rb") as f:
            data = f.read()
        self.sha256 = hashlib.sha256(data).hexdigest()
        self.suffix = os.path.splitext(str(path).split("#", 1)[0])[1] or ".bin"
        self.future = client.scatter(data, broadcast=True, hash=False)

    def ref(self):
        """What a task receives: (sha256, suffix, the bytes — Dask resolves the future)."""
        return (self.sha256, self.suffix, self.future)


def local_copy(ref) -> str:
    """On a worker: the path of a shared file's copy in its temporary folder (written once)."""
    sha, suffix, data = ref
    folder = os.path.join(tempfile.gettempdir(), "momo_prt_cluster")
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, sha + suffix)
    if not os.path.exists(path):
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                f.write(data)
    return path


def _make_call():
    # A local function cannot be pickled by reference, so Dask ships it by value (cloudpickle):
    # the scheduler and workers never need to import this client's package (``momo_prt`` or
    # ``bl_ext.….momo_prt``), only the uploaded ``momo_prt_core``.
    def call(module, function, *args):
        from distributed import get_worker
        result = getattr(importlib.import_module(module), function)(*args)
        return result, get_worker().address
    return call


_CALL = _make_call()


def submit(client, function, *args, key=None):
    """Run ``function(*args)`` on a worker — a module-level function of this ``core`` package,
    called there from the uploaded ``momo_prt_core`` — ; a future of (result, the worker's address)."""
    return client.submit(_CALL, worker_module(function.__module__), function.__name__, *args, key=key, pure=False)


def worker_module(name: str) -> str:
    """The name on the workers of this core package's module ``name`` (e.g.
    ``momo_prt.core.prt.transfer_model`` → ``momo_prt_core.prt.transfer_model``)."""
    core = __package__.rsplit(".", 1)[0]
    if name != core and not name.startswith(core + "."):
        raise ValueError(f"{name} is not a module of {core}")
    return PACKAGE_ON_WORKERS + name[len(core):]


def gather_steps(client, futures: dict, on_result):
    """Gather ``futures`` ({key: future}) as they finish: ``on_result(key, value)`` once each, then
    yield (done, total, {worker address: tasks done}). A scheduler that goes away or a task that
    fails for good is one :class:`ClusterError` (results handled before it are kept)."""
    from distributed import as_completed
    per_worker, done, total = {}, 0, len(futures)
    keys = {f.key: k for k, f in futures.items()}
    try:
        for fut in as_completed(list(futures.values())):
            value, worker = fut.result()
            on_result(keys[fut.key], value)
            done += 1
            per_worker[worker] = per_worker.get(worker, 0) + 1
            yield done, total, dict(per_worker)
    except (OSError, TimeoutError) as e:
        raise ClusterError(f"lost the Dask scheduler after {done} of {total} tasks ({str(e).splitlines()[0]}); "
                           "finished tasks are cached: run again to resume") from None
    except Exception as e:  # noqa: BLE001 — a task's own error is re-raised as it is
        if type(e).__name__ in ("CancelledError", "CommClosedError", "FutureCancelledError"):
            raise ClusterError(f"the Dask run stopped after {done} of {total} tasks ({type(e).__name__}); "
                               "finished tasks are cached: run again to resume") from None
        raise


def run_all(client, futures: dict, on_result, progress=None):
    """:func:`gather_steps` to the end; ``progress(done, total, per_worker)`` after each result."""
    for done, total, per_worker in gather_steps(client, futures, on_result):
        if progress:
            progress(done, total, per_worker)


def per_worker_text(per_worker: dict) -> str:
    """"37583: 5, 38765: 2" — tasks done per worker (by port, or name)."""
    return ", ".join(f"{w.rsplit(':', 1)[-1] if ':' in w else w}: {n}" for w, n in sorted(per_worker.items()))


def progress_line(label):
    """progress(done, total, per_worker): one line on stderr, rewritten in place."""

    def report(done, total, per_worker):
        sys.stderr.write(f"\r{label}: {done}/{total} tasks (per worker {per_worker_text(per_worker)})")
        if done == total:
            sys.stderr.write("\n")
        sys.stderr.flush()
    return report


__all__ = ["PACKAGE_ON_WORKERS", "PINS", "ClusterError", "available", "parse_cluster", "connect", "package_zip",
           "ship_code", "SharedFile", "local_copy", "submit", "gather_steps", "run_all", "per_worker_text", "progress_line"]
