"""One long job, two drivers: ``execute()`` drains a step generator (scripts, ``blender -b``,
tests); ``invoke()`` + ``modal()`` step it on a window timer in ~30 ms slices so the UI
stays responsive, with progress in the status bar and the panel, and ESC to cancel.

A job is a generator that yields ``(done, total, text[, payload])`` and returns its result;
the operator's ``finish(context, result)`` writes it to the scene. ``live(context, payload)``
(optional) shows intermediate results, at most every ``LIVE_SECONDS``; ``cancelled(context,
payload)`` (optional) keeps what the last payload holds when the user cancels. Only one
job runs at a time (``WindowManager.momo_prt.is_running``).
"""
from __future__ import annotations

import time
import traceback

import bpy

from ..core.errors import MomoError

TICK_SECONDS = 0.03
LIVE_SECONDS = 0.1


class JobOperator:
    """Mixin for operators whose work is ``self.job(context)`` (a step generator)."""

    _gen = None
    _timer = None
    _payload = None
    _live_at = 0.0

    def live(self, context, payload):
        pass

    def cancelled(self, context, payload):
        """Keep what ``payload`` holds; return True if the scene was changed (then the
        operator ends FINISHED, so the kept result is an undo step)."""
        return False

    def failed(self, context):
        """Undo partial live updates after an error (optional)."""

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
        st = self._state(context)
        st.is_running, st.cancel_requested = False, False
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        self._gen = None

    def _update(self, context, done, total, text, payload=None, force_live=False):
        if payload is not None:
            self._payload = payload
            now = time.perf_counter()
            if force_live or now - self._live_at > LIVE_SECONDS:
                self._live_at = now
                self.live(context, payload)
        st = self._state(context)
        st.progress = done / total if total else 0.0
        st.status_text = f"{text} {done}/{total}"
        context.window_manager.progress_update(int(1000 * st.progress))
        if context.workspace is not None and not bpy.app.background:
            context.workspace.status_text_set(f"MoMo-PRT: {st.status_text} — ESC to cancel")
        for area in (context.screen.areas if context.screen else ()):
            if area.type in ("VIEW_3D", "PROPERTIES"):
                area.tag_redraw()

    def _fail(self, context, err):
        if not isinstance(err, MomoError):
            traceback.print_exc()
        try:
            self.failed(context)
        finally:
            self._end(context)
        self.report({"ERROR"}, str(err) or type(err).__name__)
        return {"CANCELLED"}

    # -- synchronous ------------------------------------------------------------------
    def execute(self, context):
        if not self._begin(context):
            return {"CANCELLED"}
        context.window_manager.progress_begin(0, 1000)
        try:
            gen = self.job(context)
            while True:
                try:
                    item = next(gen)
                except StopIteration as stop:
                    result = stop.value
                    break
                if not bpy.app.background or item[0] == item[1]:
                    self._update(context, *item)
                elif len(item) > 3:
                    self._payload = item[3]
        except Exception as e:  # noqa: BLE001  (reported, the job ends cleanly)
            return self._fail(context, e)
        self._end(context)
        return self.finish(context, result)

    # -- modal (UI only; in background INVOKE_DEFAULT calls execute) ------------------
    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        if not self._begin(context):
            return {"CANCELLED"}
        try:
            self._gen = self.job(context)
        except Exception as e:  # noqa: BLE001
            return self._fail(context, e)
        wm = context.window_manager
        wm.progress_begin(0, 1000)
        self._timer = wm.event_timer_add(0.05, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        st = self._state(context)
        if event.type == "ESC" or st.cancel_requested:
            self._gen.close()
            try:
                kept = self.cancelled(context, self._payload)
            finally:
                self._end(context)
            self.report({"WARNING"}, f"{self.bl_label} cancelled" + (": the best result so far is kept" if kept else ""))
            return {"FINISHED"} if kept else {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        deadline = time.perf_counter() + TICK_SECONDS
        try:
            while True:
                try:
                    item = next(self._gen)
                except StopIteration as stop:
                    self._end(context)
                    return self.finish(context, stop.value)
                if time.perf_counter() > deadline:
                    self._update(context, *item)
                    return {"RUNNING_MODAL"}
                if len(item) > 3:
                    self._payload = item[3]
        except Exception as e:  # noqa: BLE001
            return self._fail(context, e)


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
