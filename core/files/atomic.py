"""Atomic file writes: write to a temporary file next to the target, then rename.

A crash or an exception mid-write leaves the previous file (or nothing) in place,
never a half-written one. The temporary file is ``.<name>.<pid>.<random>.tmp``: one a killed
writer left is recognised by its pid (:func:`remove_orphans`).

Every rename of this project's outputs goes through :func:`replace`, so that tests can stop the
process exactly there: with ``MOMO_PRT_FAULT_AT_REPLACE=K[:SIGNAL]`` in the environment the
process sends itself SIGNAL (default KILL) just before its K-th rename (fault injection;
``tests/blender/test_fault_injection.py``).
"""
from __future__ import annotations

import contextlib
import ctypes
import errno
import glob
import hashlib
import os
import signal
import tempfile


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path in the target's folder; on success rename it to ``path``. A
    ``path`` that is a symlink stays one: its target is written."""
    path = os.fspath(path)
    if os.path.islink(path):
        path = os.path.realpath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.{os.getpid()}.", suffix=".tmp", dir=folder)
    os.close(fd)
    try:
        yield tmp
        # mkstemp creates the file 0600; a written file gets the permissions any other tool
        # would give it: those of the file it replaces, else 0666 less the umask.
        os.chmod(tmp, _target_mode(path))
        replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


_REPLACES = [0]


def _fault_point() -> None:
    fault = os.environ.get("MOMO_PRT_FAULT_AT_REPLACE")
    if fault:
        _REPLACES[0] += 1
        at, _, sig = fault.partition(":")
        if _REPLACES[0] == int(at):
            os.kill(os.getpid(), getattr(signal, f"SIG{sig or 'KILL'}"))


def replace(src, dst) -> None:
    """``os.replace`` — the one place outputs are renamed into place (fault injection above)."""
    _fault_point()
    os.replace(src, dst)


def exchange(a, b) -> bool:
    """Swap two paths in one atomic step (Linux ``renameat2(RENAME_EXCHANGE)``, through libc):
    a reader sees one or the other at each name, never none. False where the system or the file
    system cannot (then nothing happened)."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    _fault_point()
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EXDEV):
        return False
    raise OSError(err, os.strerror(err), os.fspath(a))


def alive(pid: int) -> bool:
    """Whether process ``pid`` runs (on this machine)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_orphans(folder, name: str = "*") -> None:
    """Remove the temporary files (of ``name``, or all) that writers no longer running left in ``folder``."""
    for tmp in glob.glob(os.path.join(glob.escape(os.fspath(folder)), f".{name}.*.tmp")):
        parts = os.path.basename(tmp)[:-len(".tmp")].rsplit(".", 2)
        if len(parts) == 3 and parts[1].isdigit() and not alive(int(parts[1])):
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def _target_mode(path: str) -> int:
    try:
        return os.stat(path).st_mode & 0o7777
    except OSError:
        pass
    mask = os.umask(0)      # reading the umask means setting it; restore at once
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write_bytes(path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def sha256_of(path) -> str:
    """The SHA-256 hex digest of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
