"""The worker process's side: read the job, run the task, stream its progress (see the package).

Started by :class:`.client.Worker` as ``python -c BOOT CORE_DIR``; ``BOOT`` imports this
``core`` package under the name ``momo_prt_worker_core`` and calls :func:`main` with the
task registry :func:`core.task_registry.load`.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time
import traceback

from ..errors import MomoError
from . import framing
from .task_lookup import Stopped, resolve


def _resolve(state):
    return state() if callable(state) else state


class Reporter:
    """The ``report`` callback handed to a task: coalesces progress to one message per
    ``interval`` seconds (``urgent`` ones always go) and raises :class:`Stopped` once the
    parent asked to stop. ``state`` may be a zero-argument function: it is called only
    when a message is sent."""

    def __init__(self, send, stop: threading.Event, interval: float):
        self._send, self._stop, self._interval = send, stop, interval
        self._sent_at = -1e9
        self.latest = None

    def __call__(self, done, total, text, state=None, urgent=False):
        self.latest = (done, total, text, state)
        if self._stop.is_set():
            raise Stopped
        now = time.monotonic()
        if urgent or now - self._sent_at >= self._interval:
            self._sent_at = now
            self._send(("progress", done, total, text, _resolve(state)))

    def latest_message(self, kind):
        done, total, text, state = self.latest or (0, 0, "", None)
        return (kind, done, total, text, _resolve(state))


def _watch_parent(stdin, stop: threading.Event):
    """``stop`` lines ask for a graceful stop; the end of the pipe means the parent is gone."""
    try:
        for line in stdin:
            if line.strip() == b"stop":
                stop.set()
    finally:
        os._exit(0)


def main(load_tasks) -> int:
    """Run one job, its task looked up in ``load_tasks()`` (the registry, :func:`core.task_registry.load`);
    ends the process (``os._exit``: the stdin watcher thread must not hold up
    the interpreter's shutdown)."""
    code = _serve(load_tasks)
    sys.stderr.flush()
    os._exit(code)


def _serve(load_tasks) -> int:
    channel = os.fdopen(os.dup(1), "wb")       # the messages; from here on prints go to stderr
    os.dup2(2, 1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C in Blender's terminal is the parent's to handle
    lock = threading.Lock()

    def send(message):
        with lock:
            try:
                framing.write(channel, message)
            except (BrokenPipeError, OSError):   # the parent is gone
                os._exit(0)

    stdin = sys.stdin.buffer
    job = framing.read(stdin)
    if job is None:
        return 2
    want = tuple(job.get("python", ()))
    if want and want != tuple(sys.version_info[:2]):
        send(("error", f"worker Python {sys.version_info[0]}.{sys.version_info[1]} is not the parent's "
                       f"{'.'.join(map(str, want))}"))
        return 2
    paths = list(job.get("sys_path", ()))
    sys.path[:] = paths + [p for p in sys.path if p not in paths]
    stop = threading.Event()
    threading.Thread(target=_watch_parent, args=(stdin, stop), daemon=True).start()
    try:
        task = resolve(job["task"], load_tasks())
    except Exception as e:  # noqa: BLE001  (reported before "ready": the parent falls back)
        send(("error", f"worker cannot import its task: {type(e).__name__}: {e}"))
        return 2
    send(("ready", os.getpid(), list(sys.version_info[:3])))
    report = Reporter(send, stop, float(job.get("interval", 0.1)))
    try:
        result = task(job.get("args", {}), report)
    except Stopped:
        send(report.latest_message("stopped"))
        return 0
    except MomoError as e:
        send(("error", str(e) or type(e).__name__))
        return 1
    except Exception as e:  # noqa: BLE001
        traceback.print_exc()
        send(("error", f"{type(e).__name__}: {e}"))
        return 1
    send(("result", result))
    return 0
