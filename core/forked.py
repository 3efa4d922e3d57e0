"""Work beside the caller in forked child processes: the other cores of the machine.

A child is a copy of the caller (``os.fork``: the loaded model, the photo, every cache, shared
copy-on-write), computes one call and sends its value back pickled through a pipe, then ends
(``os._exit``: no exit handlers, no flushed buffers of the parent's). The value is what the call
would have returned in the caller — bit for bit: the same code on the same data — or its
exception, raised again in the caller. The pure-numpy work of a fit holds Python's lock most of
its time, so threads would not run it side by side; processes do.

How many: :func:`jobs` — the environment's ``MOMO_PRT_JOBS`` (1: everything in the caller's
process), else the CPUs this process may run on; 1 where there is no ``fork`` (Windows) and on
macOS unless asked for (numpy's BLAS there, Accelerate, runs on libdispatch, which a forked child
cannot use). A child inherits the caller's niceness (the Blender UI's worker runs niced: so do
its children).
"""
from __future__ import annotations

import os
import pickle
import signal
import sys
import warnings

JOBS_ENV = "MOMO_PRT_JOBS"


def jobs() -> int:
    """How many processes a fit's independent parts may use at once (module docstring)."""
    if not hasattr(os, "fork"):
        return 1
    given = os.environ.get(JOBS_ENV, "").strip()
    if given:
        try:
            return max(1, int(given))
        except ValueError:
            return 1
    if sys.platform == "darwin":     # Apple's BLAS (Accelerate) and libdispatch are not safe after fork
        return 1
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _end_with(parent: int) -> None:
    """In a child: be ended when the parent ends (Linux's parent-death signal), so a killed fit
    leaves no computation behind; where that is not available the child ends at its result."""
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)          # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:         # the parent ended before the signal was asked for
        os._exit(1)


def _send(write: int, call) -> None:
    """In a child: ``call()``'s value, or its exception, pickled into the pipe ``write``."""
    try:
        payload = ("value", call())
    except BaseException as e:   # noqa: BLE001 — every failure is the caller's to raise
        payload = ("error", e)
    try:
        data = pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as e:       # noqa: BLE001 — an unpicklable value or exception
        data = pickle.dumps(("error", RuntimeError(f"a forked computation's result could not be sent: {e}")))
    with os.fdopen(write, "wb") as out:
        out.write(data)


class Forked:
    """``call()`` computed in a forked child from now on; :meth:`result` waits for its value (or
    raises its exception); :meth:`cancel` ends the child where its value is not wanted."""

    def __init__(self, call):
        read, write = os.pipe()
        parent = os.getpid()
        with warnings.catch_warnings():
            # Python ≥ 3.12 warns when a process with threads forks (a child could inherit a lock
            # another thread holds); the child here runs numpy code, pickles and writes to its own
            # pipe, then ends — it takes none of the locks of the threads it leaves behind (the
            # worker's stdin watcher, a pytest or Blender thread)
            warnings.filterwarnings("ignore", message=".*use of fork\\(\\) may lead to deadlocks",
                                    category=DeprecationWarning)
            pid = os.fork()
        if pid == 0:                     # the child: compute, send, end — never back into the caller's code
            try:
                os.close(read)
                _end_with(parent)
                _send(write, call)
            finally:
                os._exit(0)
        os.close(write)
        self._pid, self._read, self._done = pid, read, False

    def result(self):
        """The call's value (waits for the child); its exception raised here."""
        if self._done:
            raise RuntimeError("a forked computation's result was already taken")
        read, self._read = self._read, None
        with os.fdopen(read, "rb") as got:       # closed however the read ends (Ctrl-C: cancel() reaps)
            data = got.read()
        self._done = True
        _, status = os.waitpid(self._pid, 0)
        if not data:
            raise RuntimeError(f"a forked computation ended without a result (wait status {status})")
        kind, value = pickle.loads(data)
        if kind == "error":
            raise value
        return value

    def cancel(self) -> None:
        """End the child if its result was not taken (nothing is waited for longer than its end)."""
        if self._done:
            return
        self._done = True
        try:
            os.kill(self._pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        os.waitpid(self._pid, 0)
        if self._read is not None:
            os.close(self._read)
            self._read = None


class Ahead:
    """A sequence of calls (zero-argument callables), each taken in turn, the later ones computed
    ahead of their turn in up to ``workers − 1`` children: at item k's turn :meth:`fill` starts
    children for items after k while there are fewer; :meth:`running` then says whether item k is
    computed by one (its value: :meth:`take`); the others the caller computes itself, in turn. The first
    item is never ahead: the caller computes it (and can show its progress) while the children
    compute the others. :meth:`close` ends the children whose values were not taken."""

    def __init__(self, calls, workers: int):
        self.calls, self.workers = list(calls), max(1, int(workers))
        self._running, self._next = {}, 1

    def fill(self, k: int) -> None:
        self._next = max(self._next, k + 1)
        while self._next < len(self.calls) and len(self._running) < self.workers - 1:
            self._running[self._next] = Forked(self.calls[self._next])
            self._next += 1

    def running(self, k: int) -> bool:
        return k in self._running

    def take(self, k: int):
        return self._running.pop(k).result()

    def close(self) -> None:
        for f in self._running.values():
            f.cancel()
        self._running.clear()


__all__ = ["JOBS_ENV", "Ahead", "Forked", "jobs"]
