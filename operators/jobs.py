"""One long job, three drivers.

A job is a generator that yields ``(done, total, text[, state])`` and returns its result;
``state`` is the job's small snapshot, or a zero-argument function that builds it (called only
when the snapshot is shown). A job that needs no bpy may instead be a :class:`RemoteJob`: a
``core.worker`` task name with plain-data arguments, plus the same job as a local generator.

* ``execute()`` (scripts, ``blender -b``, tests) drains the local generator in this process.
* ``invoke()`` + ``modal()`` in the UI run a RemoteJob in a worker process: the modal handler
  only polls its messages on a timer and shows the newest state at most every
  ``LIVE_SECONDS``, so Blender's event loop stays free. Where no worker starts, the local
  generator runs in ~30 ms slices on the timer instead, after a one-line warning.
* Plain generator jobs (the Cycles and BVH bakes need Blender) always run in those slices.

The operator's ``finish(context, result)`` writes the result; ``live(context, state)``
(optional) shows intermediate states; ``cancelled(context, state)`` keeps what the newest
state holds when the user cancels (ESC, the Cancel button); ``failed(context)`` undoes live
updates after an error. Progress is in the status bar and the panel. Only one job runs at a
time (``WindowManager.momo_prt.is_running``).
"""
from __future__ import annotations

import sys
import traceback
from dataclasses import dataclass
from typing import Callable

import bpy

from ..blender import view
from ..core.errors import MomoError
from ..core.worker import client
from ..core import pacing
from ..core.steps import drive, drive_until

TICK_SECONDS = 0.03         # in-process slices: compute this long per timer event
LOCAL_TIMER = 0.05
REMOTE_TIMER = 0.05         # polling a worker costs nothing; showing a state does (LIVE_SECONDS)
LIVE_SECONDS = pacing.LIVE_SECONDS      # the live view's shortest wait (core/pacing.py)
STOP_SECONDS = 0.15         # ESC: how long the worker may take to hand over its newest state


@dataclass
class RemoteJob:
    """A job for a worker process: ``task``/``args`` (see ``core.worker.task_lookup``), and ``local``
    — a function returning the same job as a generator, for ``execute()`` and the fallback."""
    task: str
    args: dict
    local: Callable


def _resolve(state):
    return state() if callable(state) else state


class JobOperator:
    """Mixin for operators whose work is ``self.job(context)`` (a generator or RemoteJob)."""

    _gen = None
    _worker = None
    _timer = None
    _payload = None
    _item = None
    _shown = None
    _pacing = None

    def live(self, context, state):
        pass

    def cancelled(self, context, state):
        """Keep what ``state`` holds; return True if the scene was changed (then the
        operator ends FINISHED, so the kept result is an undo step)."""
        return False

    def failed(self, context):
        """Undo partial live updates after an error (optional)."""

    def check(self, context):
        """Raise MomoError if the job's target is gone (called on every timer event; optional)."""

    def fast_view(self, context):
        """Whether the viewport's anti-aliasing and the overlays a live view does not need are off
        while the job runs modally (optional; ``view.suspend_for_live_view``)."""
        return False

    def job(self, context):  # pragma: no cover - overridden
        raise NotImplementedError

    def finish(self, context, result):  # pragma: no cover - overridden
        return {"FINISHED"}

    # -- shared -------------------------------------------------------------------------
    def _state(self, context):
        return context.window_manager.momo_prt

    def _begin(self, context):
        st = self._state(context)
        if st.is_running:
            self.report({"ERROR"}, "another MoMo-PRT job is running; wait for it or press ESC")
            return False
        st.is_running, st.cancel_requested, st.progress, st.status_text = True, False, 0.0, self.bl_label
        return True

    def _end(self, context):
        restore, self._restore_view = getattr(self, "_restore_view", None), None
        if restore is not None and restore in _VIEW_RESTORES:
            _VIEW_RESTORES.remove(restore)
            restore()
        st = self._state(context)
        st.is_running, st.cancel_requested = False, False
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        if self._worker is not None:
            self._worker.kill()
            self._worker = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        if self._gen is not None:
            self._gen.close()
            self._gen = None
        self._redraw(context)

    def _redraw(self, context):
        """Redraw the sidebars (the job's progress). Only them: under software OpenGL one
        viewport redraw costs 0.1–0.3 s, and the 3D views redraw anyway when the live state
        changes the scene."""
        for area in (context.screen.areas if context.screen else ()):
            if area.type == "VIEW_3D":
                for region in area.regions:
                    if region.type == "UI":
                        region.tag_redraw()

    def _show_progress(self, context, done, total, text):
        st = self._state(context)
        st.progress = done / total if total else 0.0
        st.status_text = f"{text} {done}/{total}" if total else text
        context.window_manager.progress_update(int(1000 * st.progress))
        if context.workspace is not None and not bpy.app.background:
            context.workspace.status_text_set(f"MoMo-PRT: {st.status_text} — ESC to cancel")

    def _keep(self, item):
        """Remember a step: its progress, and its state if it has one."""
        self._item = item
        if len(item) > 3 and item[3] is not None:
            self._payload = item[3]

    def _refresh(self, context):
        """Show the newest step (progress; state through ``live``) if it is new and the live
        view's pacing (core/pacing.py) says it is due; redraw only then."""
        if self._item is None or self._item is self._shown:
            return
        if self._pacing is None:
            self._pacing = pacing.LivePacing(REMOTE_TIMER, minimum=LIVE_SECONDS)
        if not self._pacing.due():
            return
        self._pacing.shown(adapt=self._worker is not None)
        self._shown = self._item
        if self._payload is not None:
            self._payload = _resolve(self._payload)
            self.live(context, self._payload)
        self._show_progress(context, *self._item[:3])
        self._redraw(context)

    def _fail(self, context, err):
        if not isinstance(err, MomoError):
            traceback.print_exc()
        try:
            self.failed(context)
        finally:
            self._end(context)
        message = str(err) or type(err).__name__
        self.report({"ERROR"}, message)
        if not bpy.app.background:     # Blender prints a cancelled modal operator's reports nowhere
            print(f"MoMo-PRT error: {message}", file=sys.stderr, flush=True)
        return {"CANCELLED"}

    def _done(self, context, result):
        self._end(context)
        return self.finish(context, result)

    # -- synchronous ------------------------------------------------------------------
    def execute(self, context):
        if not self._begin(context):
            return {"CANCELLED"}
        context.window_manager.progress_begin(0, 1000)
        try:
            job = self.job(context)
            gen = job.local() if isinstance(job, RemoteJob) else job

            def on_step(item):
                self._keep(item)
                if not bpy.app.background or item[0] == item[1]:
                    self._refresh(context)
            result = drive(gen, on_step)
        except Exception as e:  # noqa: BLE001  (reported, the job ends cleanly)
            return self._fail(context, e)
        return self._done(context, result)

    # -- modal (UI only; in background INVOKE_DEFAULT calls execute) ------------------
    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        if not self._begin(context):
            return {"CANCELLED"}
        try:
            job = self.job(context)
            if isinstance(job, RemoteJob):
                self._remote = job
                self._start_worker(context, job)
            else:
                self._gen = job
        except Exception as e:  # noqa: BLE001
            return self._fail(context, e)
        if self.fast_view(context):
            self._restore_view = view.suspend_for_live_view(context)
            _VIEW_RESTORES.append(self._restore_view)
        wm = context.window_manager
        wm.progress_begin(0, 1000)
        self._timer = wm.event_timer_add(REMOTE_TIMER if self._worker else LOCAL_TIMER, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _start_worker(self, context, job):
        try:
            self._worker = client.Worker(job.task, job.args)
        except client.WorkerStartError as e:
            return self._fall_back(context, str(e))
        self._show_progress(context, 0, 0, f"{self.bl_label}: starting the worker process…")

    def _fall_back(self, context, why):
        if self._worker is not None:
            self._worker.kill()
            self._worker = None
        self.report({"WARNING"}, f"{self.bl_label}: no worker process ({why}); running in Blender's process (slower)")
        self._gen = self._remote.local()
        if self._timer is not None:            # the local slices' rate
            wm = context.window_manager
            wm.event_timer_remove(self._timer)
            self._timer = wm.event_timer_add(LOCAL_TIMER, window=context.window)

    def modal(self, context, event):
        st = self._state(context)
        if event.type == "ESC" or st.cancel_requested:
            return self._cancel_now(context)
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        try:
            self.check(context)
            if self._worker is not None:
                return self._poll_worker(context)
            return self._step_locally(context)
        except Exception as e:  # noqa: BLE001
            return self._fail(context, e)

    def _step_locally(self, context):
        ended, result = drive_until(self._gen, TICK_SECONDS, self._keep)
        if ended:
            self._gen = None
            return self._done(context, result)
        self._refresh(context)
        return {"RUNNING_MODAL"}

    def _poll_worker(self, context):
        if self._pacing is None:
            self._pacing = pacing.LivePacing(REMOTE_TIMER, minimum=LIVE_SECONDS)
        self._pacing.tick()
        w = self._worker
        for message in w.poll():
            outcome = self._handle(context, message)
            if outcome is not None:
                return outcome
            if self._worker is not w:          # fell back to this process
                break
        if self._worker is w and w.start_timed_out:
            self._fall_back(context, f"it did not start in {client.START_SECONDS:.0f} s")
        self._refresh(context)
        return {"RUNNING_MODAL"}

    def _handle(self, context, message):
        """Apply one worker message; a set of return flags when the job ended."""
        kind = message[0]
        if kind == "ready":
            return None
        if kind == "progress":
            self._keep(message[1:])
            return None
        if kind == "result":
            return self._done(context, message[1])
        if kind == "stopped":
            self._keep(message[1:])
            return None
        w = self._worker
        if not w.ready:                 # it never got going: run here instead
            detail = message[1] if kind == "error" else f"exit code {w.process.wait()}"
            self._fall_back(context, detail)
            return None
        if kind == "error":
            return self._fail(context, MomoError(message[1]))
        code = w.process.wait()
        return self._fail(context, MomoError(f"{self.bl_label}: the worker process ended unexpectedly "
                                             f"(exit code {code})"))

    def _cancel_now(self, context):
        if self._worker is not None:
            for message in self._worker.stop(STOP_SECONDS):
                if message[0] == "result":             # it had just finished
                    return self._done(context, message[1])
                if message[0] in ("progress", "stopped"):
                    self._keep(message[1:])
        try:
            kept = self.cancelled(context, _resolve(self._payload))
        except Exception as e:  # noqa: BLE001
            return self._fail(context, e)
        self._end(context)
        self.report({"WARNING"}, f"{self.bl_label} cancelled" + (": the best result so far is kept" if kept else ""))
        return {"FINISHED"} if kept else {"CANCELLED"}

    def cancel(self, context):
        """Blender ends the modal operator (a file is loaded, the window closes): no result."""
        try:
            self.failed(context)
        finally:
            self._end(context)


_VIEW_RESTORES = []     # what fast live views changed, until their jobs end


def stop_all_jobs():
    """Kill every worker process, put the viewport preferences back and clear the running
    flag (before a .blend is loaded: Blender drops running modal operators)."""
    client.stop_all()
    while _VIEW_RESTORES:
        _VIEW_RESTORES.pop()()
    for wm in bpy.data.window_managers:
        wm.momo_prt.is_running = False
        wm.momo_prt.cancel_requested = False


class MOMO_PRT_OT_cancel_job(bpy.types.Operator):
    """Cancel the running MoMo-PRT job (finished parts are kept)"""

    bl_idname = "momo_prt.cancel_job"
    bl_label = "Cancel"

    @classmethod
    def poll(cls, context):
        return context.window_manager.momo_prt.is_running

    def execute(self, context):
        context.window_manager.momo_prt.cancel_requested = True
        return {"FINISHED"}


classes = (MOMO_PRT_OT_cancel_job,)
