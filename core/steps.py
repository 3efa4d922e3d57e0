"""Long jobs as step generators, and the helpers that drive and relabel them.

A job's steps are a generator yielding ``(done, total, text, state)`` and returning the job's
result (plain data). Blender's modal operators, the CLI and the worker process all step them;
``state`` is a small snapshot (or a zero-argument function making one) for a live view.
"""
from __future__ import annotations


def run_steps(steps, report=None, urgent=lambda done, total: True):
    """Run a job's step generator to its return value, handing each step to ``report`` (a
    worker's, or None); ``urgent(done, total)`` says which steps must reach the parent (the
    others are coalesced)."""
    while True:
        try:
            done, total, text, state = next(steps)
        except StopIteration as stop:
            return stop.value
        if report is not None:
            report(done, total, text, state, urgent=urgent(done, total))


def with_text(steps, text):
    """``(done, total)`` progress steps as job steps ``(done, total, text, None)``; returns
    what ``steps`` returns (use ``result = yield from with_text(...)``)."""
    while True:
        try:
            done, total = next(steps)[:2]
        except StopIteration as stop:
            return stop.value
        yield done, total, text, None


def mapped(steps, fn):
    """Each step of the generator ``steps`` as ``fn(step)``; returns what ``steps`` returns (use
    ``result = yield from mapped(...)``)."""
    while True:
        try:
            step = next(steps)
        except StopIteration as stop:
            return stop.value
        yield fn(step)
