"""The live view's pacing (core/pacing.py), on a clock the test moves."""
from __future__ import annotations

import pytest

from momo_prt.core.pacing import LivePacing


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_the_first_state_is_shown_at_once_then_not_before_the_shortest_wait():
    clock = Clock()
    p = LivePacing(0.05, minimum=0.4, clock=clock)
    assert p.due()
    p.shown()
    clock.t += 0.39
    assert not p.due()
    clock.t += 0.02
    assert p.due()


def test_the_wait_follows_what_showing_cost_within_its_bounds():
    """Timer events 0.05 s apart cost nothing; a gap of 0.45 s is 0.4 s of drawing: with a share of
    0.4 the next wait is 1 s; a huge cost is held at the maximum; without a worker (adapt False) the
    wait stays the shortest."""
    clock = Clock()
    p = LivePacing(0.05, minimum=0.4, maximum=3.0, share=0.4, clock=clock)
    p.tick()
    p.shown()
    for _ in range(4):                    # idle ticks: no busy time
        clock.t += 0.05
        p.tick()
    clock.t += 0.45                       # one redraw of 0.4 s
    p.tick()
    p.shown()
    assert p.cost == pytest.approx(0.4) and p.interval == pytest.approx(1.0)
    clock.t += 0.05 + 10.0                # a 10 s stall: smoothed cost 5.2 s → the maximum
    p.tick()
    p.shown()
    assert p.interval == 3.0
    q = LivePacing(0.05, minimum=0.4, clock=clock)
    q.shown(adapt=False)
    clock.t += 5.0
    q.tick()
    q.shown(adapt=False)
    assert q.interval == 0.4 and q.cost is None
