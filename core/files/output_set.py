"""A command's output folder as one set: written whole, put in place in one step, never mixed.

A command (``fit``, ``texture``) writes into a **staging folder** beside ``--out``
(``.<name>.staging-<pid>``), then :meth:`OutputSet.commit` adds ``manifest.json`` — the files of
the set with their sizes and SHA-256, the command and its options, the model's fingerprint,
``complete: true`` and whether the run was interrupted — and renames the staging folder into
place:

* ``--out`` absent → the new set becomes it;
* ``--out`` holds a set and the new set is complete → the old one is kept as ``<out>.previous``
  (replacing an older ``.previous``) and the new set becomes ``--out``; an empty folder is simply
  replaced; a folder holding files the project's commands do not write (``KNOWN_FILES``; e.g. a
  home folder given as ``--out``) is refused at the start — it is never moved;
* ``--out`` holds a *complete, uninterrupted* set and the new one was interrupted (Ctrl-C, ESC)
  → the new set goes beside it, to ``<out>.interrupted``, and the complete one stays: an
  interrupted run never replaces a finished result.

So a reader sees the old set or the new set, never a mix, and files of an earlier run cannot
linger beside a new summary (the folder is replaced, not overwritten file by file). A
replacement is one atomic exchange of the two folders (Linux ``renameat2``; ``--out`` is never
absent), then the old set is renamed to ``.previous``; where the file system cannot exchange,
two renames, between which ``--out`` is briefly absent. :func:`recover` (run on every start)
finishes a commit a kill cut short at any of these steps. A **lock** ``<out>.lock`` (the writer's pid)
makes a second writer of the same folder stop at its start with one line; a lock or a staging
folder left by a killed process (its pid no longer runs) is removed. The lock is taken when the
command starts, so a folder that cannot be written fails before the work, not after it.
``--out`` given as a symlink stays one: the set is put at its target.

A **resumable** set (the quantitative experiment: hours of targets) works in ``.<name>.partial``
instead, a folder of a stable name: a run that stops (Ctrl-C, a kill, ESC) leaves it — and the
complete ``--out`` untouched — and the same command started again goes on from what it holds.
When ``--out`` holds a complete set of the same command and no partial folder exists, the new
run starts from a copy of that set's ``targets/`` (the experiment reuses the targets whose
settings match), never from the set itself.
"""
from __future__ import annotations

import contextlib
import datetime
import errno
import glob
import hashlib
import json
import os
import shutil

import numpy as np

from ..errors import MomoError
from .atomic import alive, exchange, remove_orphans, replace, sha256_of

MANIFEST = "manifest.json"
MANIFEST_VERSION = 1
# what a folder of this project's commands holds (sets written before manifests existed count as
# sets: a re-fit into one replaces it); a folder with anything else is never moved or replaced
KNOWN_FILES = {"fit.rps", "fit_crop.rps", "fit.png", "albedo.png", "compare.png", "summary.json", "trace.csv",
               "samples.h5", "uncertainty.png", "uncertainty.json", "posterior_mean.rps", "posterior_mean.png",
               "texture_photo.png", "texture_albedo.png", "texture_albedo_local.png",
               "texture_delighting_difference.png", "face.obj", "face.mtl", "face.glb", MANIFEST,
               # the experiments' folders
               "report.md", "report.html", "metrics.csv", "calibration.csv", "images", "targets", "fits", "compare",
               "landmark_sets.json", "landmark_sets.md", "identity.json"}
# what a resumable run starts from when --out holds a complete set of the same command
RESUMABLE_PARTS = ("targets",)


class OutputSetError(MomoError):
    pass


def model_fingerprint(model) -> str:
    """SHA-256 of what makes a fit's coefficients mean a face: the mesh, the shape and colour
    means and bases (float32, as stored), the expression's if any."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(model.points, np.float32).tobytes())
    h.update(np.ascontiguousarray(model.triangles, np.int64).tobytes())
    for sub in (model.shape, model.color, model.expression):
        if sub is not None:
            for a in (sub.mean, sub.basis, sub.variance):
                h.update(np.ascontiguousarray(a, np.float32).tobytes())
    return h.hexdigest()


def read_manifest(folder) -> dict | None:
    """The manifest of a set folder, or None (no manifest, unreadable)."""
    try:
        with open(os.path.join(folder, MANIFEST), encoding="utf-8") as f:
            m = json.load(f)
        return m if isinstance(m, dict) else None
    except (OSError, ValueError):
        return None


def is_complete(folder) -> bool:
    """A set whose manifest says complete and uninterrupted, with every listed file of the listed size."""
    m = read_manifest(folder)
    if not m or not m.get("complete") or m.get("interrupted"):
        return False
    try:
        return all(os.path.getsize(os.path.join(folder, name)) == f["bytes"] for name, f in m["files"].items())
    except (OSError, KeyError, TypeError):
        return False


def is_ours(folder) -> bool:
    """A folder this project may replace: a set with a manifest, or one holding only the files
    its commands write (and their atomic writes' temporary files)."""
    if read_manifest(folder) is not None:
        return True
    try:
        names = os.listdir(folder)
    except OSError:
        return False
    return all(n in KNOWN_FILES or (n.startswith(".") and n.endswith(".tmp")) for n in names)


def neighbours(out) -> tuple:
    """The paths beside ``out`` a commit may replace: ``<out>.previous`` and ``<out>.interrupted``."""
    return out + ".previous", out + ".interrupted"


def check_neighbour(path) -> None:
    """Refuse (one line) where ``path`` — a neighbour a commit would remove or replace — exists and
    is not a set folder of this project: a file, a symlink, or a folder holding anything else."""
    if not os.path.lexists(path):
        return
    if os.path.islink(path) or not os.path.isdir(path) or not is_ours(path):
        kind = ("a symlink" if os.path.islink(path) else "a folder holding files this project did not write"
                if os.path.isdir(path) else "a file")
        raise OutputSetError(f"{path}: is {kind}; the set beside it would replace it — move it away or choose "
                             "another --out")


def _within(path, folders) -> str | None:
    """The one of ``folders`` that ``path`` lies in (after resolving links), or None."""
    real = os.path.realpath(path)
    for folder in folders:
        top = os.path.realpath(folder)
        if real == top or real.startswith(top.rstrip(os.sep) + os.sep):
            return folder
    return None


def _target(out) -> str:
    """Where ``out`` writes: itself, or a symlink's target; a symlink loop is refused."""
    out = os.path.abspath(os.fspath(out))
    if not os.path.islink(out):
        return out
    try:
        os.path.realpath(out, strict=True)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise OutputSetError(f"{out}: is a symlink loop (it leads back to itself); choose another --out") from None
    return os.path.realpath(out)


def recover(out) -> None:
    """Clean what killed writers of ``out`` left — their lock, half-written staging folders — and
    finish a commit a kill cut short: a staging folder whose manifest is complete is either the
    new set not yet in place (it is put in place now, by the same rules) or, after the exchange,
    the old set displaced by it (it becomes ``<out>.previous``)."""
    out = _target(out)
    parent, name = os.path.dirname(out), os.path.basename(out)
    lock = out + ".lock"
    pid = _lock_pid(lock)
    if pid is not None and not alive(pid):
        _remove(lock)
    for fresh in glob.glob(os.path.join(glob.escape(parent), f".{glob.escape(name)}.partial.new-*")):
        with contextlib.suppress(ValueError):
            if not alive(int(fresh.rsplit("-", 1)[1])):
                shutil.rmtree(fresh, ignore_errors=True)
    for staging in glob.glob(os.path.join(glob.escape(parent), f".{glob.escape(name)}.staging-*")):
        try:
            spid = int(staging.rsplit("-", 1)[1])
        except ValueError:
            continue
        if alive(spid):
            continue
        m = read_manifest(staging) or {}
        placed = read_manifest(out) if os.path.isdir(out) else None
        if not m.get("complete"):
            shutil.rmtree(staging, ignore_errors=True)
        elif m.get("pid") != spid and placed and placed.get("pid") == spid:
            previous = out + ".previous"            # the displaced old set
            check_neighbour(previous)
            shutil.rmtree(previous, ignore_errors=True)
            replace(staging, previous)
        else:
            _place(staging, out, out)


def _place(staging, out, shown):
    """Put the complete set ``staging`` in place at ``out`` (the module docstring's rules); returns
    (where it went, a note or None). ``shown``: ``out`` as the user named it."""
    m = read_manifest(staging) or {}
    for neighbour in neighbours(out):               # every path it may replace checked before any is
        check_neighbour(neighbour)
    if m.get("interrupted") and os.path.isdir(out) and is_complete(out):
        target = out + ".interrupted"
        shutil.rmtree(target, ignore_errors=True)
        replace(staging, target)
        return target, f"the interrupted run's best is in {target}; the complete result in {shown} is kept"
    if os.path.isdir(out) and not os.listdir(out):
        os.rmdir(out)                           # an empty folder: nothing to keep
    if not os.path.lexists(out):
        replace(staging, out)
        return out, None
    previous = out + ".previous"
    shutil.rmtree(previous, ignore_errors=True)
    if exchange(staging, out):                  # --out is the new set at once, the old one at the staging name
        replace(staging, previous)
    else:
        replace(out, previous)                  # --out briefly absent: recover() finishes a kill here
        replace(staging, out)
    return out, f"the earlier result is kept as {previous}"


def check_space(folder, need_bytes: int) -> None:
    """Refuse (one line naming the folder) to start a run whose outputs — about ``need_bytes``,
    the caller's generous estimate — would not fit on the folder's file system."""
    if need_bytes <= 0:
        return
    free = shutil.disk_usage(folder).free
    if free < need_bytes:
        raise OutputSetError(f"{folder}: {free / 1e6:.1f} MB free, this run writes about {need_bytes / 1e6:.1f} MB; "
                             "free some space or choose another --out")


def verify_staged(folder) -> None:
    """Every file of a staged set readable as what its name says — PNG/JPEG whole and within the
    size limit, JSON parsed, .rps read (finite, in range), HDF5 opened — before the set is put in
    place; else one line naming the file (the set is not put in place, the earlier one stays)."""
    from .image_header import check_image_file
    from .params_io import read_rps
    for root, _, names in os.walk(folder):
        for n in names:
            path = os.path.join(root, n)
            ext = os.path.splitext(n)[1].lower()
            try:
                if ext in (".png", ".jpg", ".jpeg") and check_image_file(path) is None:
                    raise ValueError(f"not a {ext[1:].upper()} file")
                elif ext == ".json" and n != MANIFEST:
                    with open(path, encoding="utf-8") as f:
                        json.load(f)
                elif ext == ".rps":
                    read_rps(path)
                elif ext == ".h5":
                    import h5py
                    with h5py.File(path, "r"):
                        pass
            except (MomoError, OSError, ValueError) as e:
                raise OutputSetError(f"{os.path.relpath(path, folder)}: the output written is not readable ({e}); "
                                     "the earlier result stays") from None


def _holds_files(folder) -> bool:
    return any(names for _, _, names in os.walk(folder))


def _take_lock(lock, requested, parent) -> bool:
    """Create ``lock`` holding this pid (exclusive); one line naming the holder if it exists."""
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        pid = _lock_pid(lock)
        raise OutputSetError(f"{requested}: another run (pid {pid}) is writing this output; "
                             "wait for it to end or choose another --out") from None
    except OSError as e:
        raise OutputSetError(f"{e.filename or parent}: cannot write the output here ({e.strerror or e})") from None
    with os.fdopen(fd, "w") as f:
        f.write(f"{os.getpid()}\n")
    return True


def _lock_pid(lock):
    try:
        with open(lock, encoding="utf-8") as f:
            return int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return None if not os.path.exists(lock) else 0


def _remove(path):
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


class OutputSet:
    """``with OutputSet(out, "fit", options) as s:`` write into ``s.folder``, then
    ``s.commit(interrupted)``; leaving without a commit removes the staging folder (the old set
    stays). ``commit`` returns (the folder the set went to, a note for the user or None)."""

    def __init__(self, out, command: str, options: dict | None = None, model=None, inputs: dict | None = None,
                 resumable: bool = False, need_bytes: int = 0):
        self.requested = os.path.abspath(os.fspath(out))
        self.out = _target(out)
        self.command, self.options, self.inputs = command, options or {}, inputs or {}
        self.fingerprint = model_fingerprint(model) if model is not None else None
        self.lock = self.out + ".lock"
        self.resumable = resumable
        self.need_bytes = int(need_bytes)
        parent, name = os.path.dirname(self.out), os.path.basename(self.out)
        self.folder = os.path.join(parent, f".{name}.partial" if resumable else f".{name}.staging-{os.getpid()}")
        self._locked = self._committed = False

    def __enter__(self):
        parent = os.path.dirname(self.out)
        if os.path.exists(self.out) and not os.path.isdir(self.out):
            raise OutputSetError(f"{self.requested}: exists and is not a folder (an output set is a folder)")
        if os.path.isdir(self.out) and not is_ours(self.out):
            raise OutputSetError(f"{self.requested}: holds files this command did not write; its results go into "
                                 "a folder of their own — give a new or empty folder as --out")
        for neighbour in neighbours(self.out):
            check_neighbour(neighbour)
        for path in self._input_paths():
            folder = _within(path, neighbours(self.out))
            if folder is not None:
                raise OutputSetError(f"{path}: lies in {folder}, which this run's result would replace; copy it "
                                     "elsewhere first or choose another --out")
        try:
            os.makedirs(parent, exist_ok=True)
            recover(self.out)
        except OSError as e:
            raise OutputSetError(f"{e.filename or parent}: cannot write the output here ({e.strerror or e})") from None
        self._locked = _take_lock(self.lock, self.requested, parent)
        try:
            check_space(parent, self.need_bytes)
        except OutputSetError:
            self._release()
            raise
        try:
            if self.resumable:
                self._start_partial()
            else:
                os.makedirs(self.folder)
        except OSError as e:
            self._release()
            raise OutputSetError(f"{self.folder}: cannot create the staging folder ({e.strerror or e})") from None
        return self

    def _input_paths(self):
        for value in self.inputs.values():
            for path in (value if isinstance(value, (list, tuple)) else [value]):
                if isinstance(path, str) and path:
                    yield path

    def _start_partial(self):
        """The resumable run's folder: kept from an earlier run, else new — seeded with a copy of
        the reusable parts of a complete set of the same command in ``--out``."""
        if os.path.isdir(self.folder):
            _remove(os.path.join(self.folder, MANIFEST))    # a commit a kill cut short: not a set yet
            return
        fresh = f"{self.folder}.new-{os.getpid()}"
        shutil.rmtree(fresh, ignore_errors=True)
        os.makedirs(fresh)
        m = read_manifest(self.out) if os.path.isdir(self.out) else None
        if m and m.get("command") == self.command and is_complete(self.out):
            for part in RESUMABLE_PARTS:
                if os.path.isdir(os.path.join(self.out, part)):
                    shutil.copytree(os.path.join(self.out, part), os.path.join(fresh, part))
        replace(fresh, self.folder)

    @property
    def resumes(self) -> bool:
        """A resumable run's folder left by an earlier run (or seeded from the complete set)."""
        return self.resumable and _holds_files(self.folder)

    def __exit__(self, *exc):
        if not self._committed and (not self.resumable or not _holds_files(self.folder)):
            shutil.rmtree(self.folder, ignore_errors=True)       # a partial folder only with work in it
        self._release()
        return False

    def left_note(self) -> str | None:
        """After a resumable run stopped before its commit: where its work is kept."""
        if self.resumable and not self._committed and _holds_files(self.folder):
            return (f"the finished work is kept in {self.folder}; the same command resumes from it"
                    + (f" ({self.requested} is unchanged)" if os.path.isdir(self.out) else ""))
        return None

    def _release(self):
        if self._locked:
            _remove(self.lock)
            self._locked = False

    def path(self, name: str) -> str:
        return os.path.join(self.folder, name)

    def manifest(self, interrupted: bool) -> dict:
        files = {}
        for root, _, names in os.walk(self.folder):
            for n in sorted(names):
                p = os.path.join(root, n)
                rel = os.path.relpath(p, self.folder)
                if rel != MANIFEST:
                    files[rel] = {"bytes": os.path.getsize(p), "sha256": sha256_of(p)}
        return {"manifest_version": MANIFEST_VERSION, "command": self.command, "options": self.options,
                "inputs": self.inputs, "model_fingerprint": self.fingerprint, "complete": True,
                "estimated_bytes": self.need_bytes,
                "interrupted": bool(interrupted), "pid": os.getpid(),
                "written": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
                "files": files}

    def commit(self, interrupted: bool = False):
        """Check the staged files (:func:`verify_staged`), then put the set in place (module
        docstring); returns (its folder, a note or None)."""
        verify_staged(self.folder)
        with open(self.path(MANIFEST), "w", encoding="utf-8") as f:
            json.dump(self.manifest(interrupted), f, indent=1)
        staging = self.folder
        if self.resumable:                      # a staging folder of this pid, as recover() knows them
            staging = os.path.join(os.path.dirname(self.out), f".{os.path.basename(self.out)}.staging-{os.getpid()}")
            replace(self.folder, staging)
        where = _place(staging, self.out, self.requested)
        self._committed = True
        return where


class OutputFile:
    """``with OutputFile(path):`` one output file (a transfer model, a model) under the lock of a
    set: a second writer of ``path`` stops at its start with one line, an unwritable folder fails
    before the work, and the temporary files killed writers of ``path`` left are removed. The file
    itself is written whole by its atomic writer (``files/atomic.py``)."""

    def __init__(self, path, need_bytes: int = 0):
        self.need_bytes = int(need_bytes)
        self.requested = os.path.abspath(os.fspath(path))
        self.path = _target(path)
        self.lock = self.path + ".lock"
        self._locked = False

    def __enter__(self):
        parent = os.path.dirname(self.path)
        if os.path.isdir(self.path):
            raise OutputSetError(f"{self.requested}: is a folder (the output is one file)")
        try:
            os.makedirs(parent, exist_ok=True)
            pid = _lock_pid(self.lock)
            if pid is not None and not alive(pid):
                _remove(self.lock)
        except OSError as e:
            raise OutputSetError(f"{e.filename or parent}: cannot write the output here ({e.strerror or e})") from None
        self._locked = _take_lock(self.lock, self.requested, parent)
        remove_orphans(parent, glob.escape(os.path.basename(self.path)))
        try:
            check_space(parent, self.need_bytes)
        except OutputSetError:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc):
        if self._locked:
            _remove(self.lock)
            self._locked = False
        return False


def check_fit_model(fit_rps, model, model_path="") -> None:
    """A fit's ``fit.rps`` used with ``model``: where the fit's folder has a manifest (fits written
    by this project), its model fingerprint must be the model's — coefficients of another model
    of the same ranks would otherwise give a wrong face without a word."""
    folder = os.path.dirname(os.path.abspath(os.fspath(fit_rps)))
    m = read_manifest(folder)
    if m is None:                     # a photo's fit inside a joint fit's set (DIR/photo_NN/fit.rps)
        parent = read_manifest(os.path.dirname(folder))
        rel = os.path.join(os.path.basename(folder), os.path.basename(os.fspath(fit_rps)))
        m = parent if parent and rel in (parent.get("files") or {}) else None
    want = (m or {}).get("model_fingerprint")
    if want and want != model_fingerprint(model):
        fitted = (m.get("inputs") or {}).get("model", "another model")
        raise OutputSetError(f"{fit_rps}: this fit is of {fitted}, not of {model_path or 'the given model'} "
                             "(model fingerprint differs)")


__all__ = ["check_fit_model", "check_space", "MANIFEST", "OutputFile", "OutputSet", "verify_staged", "OutputSetError", "is_complete", "model_fingerprint", "read_manifest", "recover"]
