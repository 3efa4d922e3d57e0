"""The parent's side of a worker process (see the package): start, poll, stop, kill.

Nothing here blocks for long: a reader thread turns the worker's messages into a queue that
:meth:`Worker.poll` drains, a writer thread sends the job. Every live worker is killed at
interpreter exit (:func:`stop_all`, also the add-on's handler before a file is loaded), and a
worker ends by itself when this process's end of its stdin closes — so none outlives Blender.
"""
from __future__ import annotations

import atexit
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
import weakref

from ..errors import MomoError
from . import framing

START_SECONDS = 60.0        # from start to "ready" (imports numpy/scipy/h5py; slow on a cold disk)
TERMINAL = ("result", "stopped", "error", "eof")
BLAS_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
# How much lower than Blender's the worker's priority is (POSIX niceness; Windows: "below
# normal" for any value > 0); MOMO_PRT_WORKER_NICE sets it. Default 10: the UI goes first when
# both want a core (what it costs and gains: docs/results.md, The live fit in Blender's UI). It
# also yields to any other busy program; MOMO_PRT_WORKER_NICE=0 on a busy machine.
WORKER_NICENESS = 10

_BOOT = (
    "import importlib.util, os, sys\n"
    "d = sys.argv[1]\n"
    "s = importlib.util.spec_from_file_location('momo_prt_worker_core', os.path.join(d, '__init__.py'),"
    " submodule_search_locations=[d])\n"
    "m = importlib.util.module_from_spec(s)\n"
    "sys.modules[s.name] = m\n"
    "s.loader.exec_module(m)\n"
    "from momo_prt_worker_core import task_registry\n"
    "from momo_prt_worker_core.worker import serve\n"
    "sys.exit(serve.main(task_registry.load))\n")

_LIVE: "weakref.WeakSet[Worker]" = weakref.WeakSet()


class WorkerError(MomoError):
    """The worker reported an error, or ended without a result."""


class WorkerStartError(WorkerError):
    """No worker could be started (no interpreter, or it failed before it was ready)."""


def ignore_broken_pipes() -> None:
    """A worker that dies must not take its parent with it. Blender embeds Python without Python's
    signal setup, so SIGPIPE keeps its default action there — end the process — and a write to the
    pipe of a worker that has just died (the stop line, an unsent job flushed on close) would end
    Blender. Ignored, the write raises BrokenPipeError, which the client handles. Main thread only
    (where signal dispositions can be set); plain Python already ignores SIGPIPE."""
    if not hasattr(signal, "SIGPIPE") or threading.current_thread() is not threading.main_thread():
        return
    if signal.getsignal(signal.SIGPIPE) != signal.SIG_IGN:
        signal.signal(signal.SIGPIPE, signal.SIG_IGN)


def _is_python(path) -> bool:
    return bool(path) and os.path.isfile(path) and os.path.basename(path).lower().startswith("python")


def _inside(path, folder) -> bool:
    try:
        return bool(folder) and os.path.commonpath([os.path.realpath(path), os.path.realpath(folder)]) \
            == os.path.realpath(folder)
    except ValueError:              # another drive (Windows)
        return False


def python_executable():
    """The interpreter that runs this Python, for a worker; None if none is found.

    ``MOMO_PRT_WORKER_PYTHON`` overrides (empty: no worker). Inside Blender ``sys.executable``
    is not always this interpreter: Blender 2.91+ sets it to its bundled Python, but a Blender
    built against the system Python (Debian's) reports the first ``python3.X`` on ``PATH`` (a
    pyenv shim, say). So prefer an interpreter inside ``sys.prefix``, then ``sys.executable``,
    then ``python3.X`` on ``PATH``; the worker checks its version against ours anyway.
    """
    override = os.environ.get("MOMO_PRT_WORKER_PYTHON")
    if override is not None:
        return override or None
    major, minor = sys.version_info[:2]
    exe = sys.executable or ""
    prefixes = [p for p in dict.fromkeys((sys.prefix, sys.exec_prefix)) if p]
    if _is_python(exe) and any(_inside(exe, p) for p in prefixes):
        return exe
    suffix = ".exe" if os.name == "nt" else ""
    for prefix in prefixes:
        for sub in ("bin", ""):
            for name in (f"python{major}.{minor}", f"python{major}", "python"):
                cand = os.path.join(prefix, sub, name + suffix)
                if _is_python(cand):
                    return cand
    if _is_python(exe):
        return exe
    return shutil.which(f"python{major}.{minor}")


def worker_niceness() -> int:
    """How much lower than this process a worker runs (``MOMO_PRT_WORKER_NICE``, default
    :data:`WORKER_NICENESS`, clamped to 0–19; a value that is not a number: the default)."""
    value = os.environ.get("MOMO_PRT_WORKER_NICE", "").strip()
    try:
        return max(0, min(19, int(value))) if value else WORKER_NICENESS
    except ValueError:
        return WORKER_NICENESS


class Worker:
    """One task in a worker process. ``messages = worker.poll()`` never blocks; the first
    message is ``ready`` (or an ``error``/``eof`` if the worker could not start: then
    :attr:`failed_to_start` is True), the last one of :data:`TERMINAL`."""

    def __init__(self, task: str, args=None, *, python=None, interval: float = 0.1):
        ignore_broken_pipes()
        exe = python or python_executable()
        if not exe:
            raise WorkerStartError("no Python interpreter found for a worker process")
        core_dir = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        # one BLAS thread: the fit's small products are fastest so (docs/results.md), and the
        # second core stays with Blender's UI and drawing
        env = dict(os.environ)
        for name in BLAS_THREAD_VARIABLES:
            env.setdefault(name, "1")
        try:
            # Windows: Blender is a GUI program, python.exe a console one — no console window
            flags = getattr(subprocess, "CREATE_NO_WINDOW", 0) if os.name == "nt" else 0
            nice = worker_niceness()
            if os.name == "nt" and nice > 0:
                flags |= getattr(subprocess, "BELOW_NORMAL_PRIORITY_CLASS", 0)
            self.process = subprocess.Popen([exe, "-c", _BOOT, core_dir], stdin=subprocess.PIPE,
                                            stdout=subprocess.PIPE, env=env, creationflags=flags)
        except OSError as e:
            raise WorkerStartError(f"cannot start the worker interpreter {exe}: {e.strerror or e}") from None
        if nice > 0 and hasattr(os, "setpriority"):
            try:
                os.setpriority(os.PRIO_PROCESS, self.process.pid, os.getpriority(os.PRIO_PROCESS, 0) + nice)
            except OSError:          # not allowed here: it runs at Blender's priority
                pass
        self.python, self.task = exe, task
        self.started_at = time.monotonic()
        self.ready = False
        self.ended = False
        self._queue = queue.SimpleQueue()
        self._stdin_lock = threading.Lock()
        job = {"task": task, "args": args or {}, "sys_path": list(sys.path), "python": list(sys.version_info[:2]),
               "interval": interval}
        self._writer = threading.Thread(target=self._write_job, args=(job,), daemon=True)
        self._writer.start()
        threading.Thread(target=self._read, daemon=True).start()
        _LIVE.add(self)

    # -- threads ---------------------------------------------------------------------------
    def _write_job(self, job):
        with self._stdin_lock:
            try:
                framing.write(self.process.stdin, job)
            except OSError:            # the worker died before reading: its exit shows as "eof"
                try:                   # drop the unsent job (flushed at garbage collection, it
                    self.process.stdin.close()      # would raise where nobody catches it)
                except OSError:
                    pass

    def _read(self):
        stream = self.process.stdout
        try:
            while True:
                message = framing.read(stream)
                if message is None:
                    break
                self._queue.put(message)
        except Exception as e:  # noqa: BLE001  (a torn message: treated as the end)
            self._queue.put(("error", f"unreadable message from the worker: {type(e).__name__}: {e}"))
        self._queue.put(("eof",))

    # -- the parent's calls ----------------------------------------------------------------
    @property
    def failed_to_start(self) -> bool:
        return not self.ready and self.ended

    @property
    def start_timed_out(self) -> bool:
        return not self.ready and not self.ended and time.monotonic() - self.started_at > START_SECONDS

    def poll(self, timeout: float = 0.0) -> list:
        """The messages that arrived (waits up to ``timeout`` s for the first one); after a
        terminal message nothing more is returned."""
        out = []
        while not self.ended:
            try:
                message = self._queue.get(timeout=timeout) if timeout > 0 and not out else self._queue.get_nowait()
            except queue.Empty:
                break
            if message[0] == "ready":
                self.ready = True
            if message[0] in TERMINAL:
                self.ended = True
            out.append(message)
        return out

    def stop(self, timeout: float = 0.15) -> list:
        """Ask the task to stop; the messages until its ``stopped`` (or other terminal) message,
        waited for up to ``timeout`` s. The process is gone afterwards (killed if need be)."""
        out = []
        if not self.ended and self._stdin_lock.acquire(timeout=min(timeout, 0.05)):
            try:
                self.process.stdin.write(b"stop\n")
                self.process.stdin.flush()
            except OSError:
                pass
            finally:
                self._stdin_lock.release()
            deadline = time.monotonic() + timeout
            while not self.ended and time.monotonic() < deadline:
                out += self.poll(timeout=max(deadline - time.monotonic(), 0.001))
        self.close()
        return out

    def close(self, grace: float = 0.2) -> None:
        """End the process: close its stdin (it exits by itself), kill it after ``grace`` s."""
        proc = self.process
        try:
            # also when it has ended: a job it never read stays in the buffer, and flushing
            # that at garbage collection would raise BrokenPipeError where nobody catches it
            proc.stdin.close()
        except OSError:
            pass
        if proc.poll() is None:
            try:
                proc.wait(grace)
            except subprocess.TimeoutExpired:
                proc.kill()
                try:
                    proc.wait(2.0)
                except subprocess.TimeoutExpired:
                    pass
        _LIVE.discard(self)

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            try:
                self.process.wait(2.0)
            except subprocess.TimeoutExpired:
                pass
        _LIVE.discard(self)

    @property
    def alive(self) -> bool:
        return self.process.poll() is None

    @property
    def pid(self) -> int:
        return self.process.pid


def live_workers() -> list:
    return [w for w in list(_LIVE) if w.alive]


def stop_all() -> None:
    """Kill every worker this process started (at exit, before a new .blend is loaded)."""
    for w in list(_LIVE):
        w.kill()


atexit.register(stop_all)
