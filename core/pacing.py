"""When a running job's newest state is shown: the live view's pacing, without Blender.

Showing a state (mesh, colours, camera, world) costs the UI loop a viewport redraw — a few ms on
a GPU, 0.1–0.4 s under software OpenGL — and that time is taken from input handling and from
the worker's CPU. :class:`LivePacing` counts the UI loop's busy time (timer gaps beyond the
timer's interval) and, after each shown state, sets the wait before the next one so that what
showing costs stays near ``share`` of the time, between ``minimum`` and ``maximum`` seconds.
The choice of the defaults is measured in docs/results.md (Live view).
"""
from __future__ import annotations

import time

LIVE_SECONDS = 0.4          # the newest state at most 2.5 times a second …
LIVE_SECONDS_MAX = 3.0      # … and at least every 3 s, however slow the viewport draws
LIVE_SHARE = 0.4            # the share of the UI loop's time that showing states may cost


class LivePacing:
    """The live view's pacing (module docstring). ``timer``: the UI timer's interval (s);
    ``clock``: seconds (monotonic)."""

    def __init__(self, timer: float, minimum: float = LIVE_SECONDS, maximum: float = LIVE_SECONDS_MAX,
                 share: float = LIVE_SHARE, clock=time.perf_counter):
        self.timer, self.minimum, self.maximum, self.share, self.clock = timer, minimum, maximum, share, clock
        self.interval = minimum          # the wait after the last shown state
        self.cost = None                 # smoothed busy time per shown state (s)
        self._busy = 0.0
        self._tick_at = None
        self._shown_at = -float("inf")
        self._shown_once = False

    def tick(self) -> None:
        """A timer event of the UI loop: the time since the last one beyond the timer's interval
        was the loop's busy time (drawing, mostly)."""
        now = self.clock()
        if self._tick_at is not None:
            self._busy += max(now - self._tick_at - self.timer, 0.0)
        self._tick_at = now

    def due(self) -> bool:
        """Whether a new state may be shown now."""
        return self.clock() - self._shown_at >= self.interval

    def shown(self, adapt: bool = True) -> None:
        """A state is being shown now. With ``adapt`` (a worker computes beside the UI loop) the
        wait before the next one follows what the last one cost: interval = cost / share, between
        ``minimum`` and ``maximum``; the first shown state has no cost to go by yet."""
        if adapt and self._shown_once:
            cost, self._busy = self._busy, 0.0
            self.cost = cost if self.cost is None else 0.5 * self.cost + 0.5 * cost
            self.interval = min(max(self.cost / self.share, self.minimum), self.maximum)
        self._shown_at, self._shown_once = self.clock(), True


__all__ = ["LIVE_SECONDS", "LIVE_SECONDS_MAX", "LIVE_SHARE", "LivePacing"]
