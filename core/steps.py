"""Generators of steps, and the helpers that drive and relabel them — the one place a generator
is stepped by hand.

A long job's steps are a generator yielding ``(done, total, text, state)`` and returning the job's
result (plain data). Blender's modal operators, the CLI and the worker process all step them;
``state`` is a small snapshot (or a zero-argument function making one) for a live view. The fit's
stages, the pose initialisation and the ray casts are generators of their own steps, driven by
:func:`drive` and relabelled by :func:`mapped`.
"""
from __future__ import annotations

import time


def drive(steps, on_step=None, check=None):
    """Run the generator ``steps`` to its return value, calling ``on_step(step)`` on each step.
    ``check()`` runs before each step: an exception it raises (e.g. "cancelled") closes the
    generator and propagates."""
    while True:
        if check is not None:
            try:
                check()
            except BaseException:
                steps.close()
                raise
        try:
            step = next(steps)
        except StopIteration as stop:
            return stop.value
        if on_step is not None:
            on_step(step)


def drive_until(steps, seconds, on_step=None, clock=time.perf_counter):
    """Step the generator ``steps`` for about ``seconds`` (at least one step), calling
    ``on_step(step)`` on each; returns (True, its return value) when it ended, else (False, None)."""
    deadline = clock() + seconds
    while True:
        try:
            step = next(steps)
        except StopIteration as stop:
            return True, stop.value
        if on_step is not None:
            on_step(step)
        if clock() >= deadline:
            return False, None


def run_steps(steps, report=None, urgent=lambda done, total: True):
    """Run a job's step generator to its return value, handing each step to ``report`` (a
    worker's, or None); ``urgent(done, total)`` says which steps must reach the parent (the
    others are coalesced)."""
    if report is None:
        return drive(steps)
    return drive(steps, lambda step: report(*step, urgent=urgent(step[0], step[1])))


def mapped(steps, fn):
    """Each step of the generator ``steps`` as ``fn(step)``; returns what ``steps`` returns (use
    ``result = yield from mapped(...)``)."""
    while True:
        try:
            step = next(steps)
        except StopIteration as stop:
            return stop.value
        yield fn(step)


def collected(steps):
    """(every step of the generator ``steps`` in a list, its return value): a job's steps run
    where they cannot be shown as they come (e.g. in a forked child, :mod:`core.forked`), to be
    replayed in order after."""
    out = []
    while True:
        try:
            out.append(next(steps))
        except StopIteration as stop:
            return out, stop.value


def until_stopped(steps, stopped):
    """The steps of the generator ``steps`` until ``stopped()`` (asked before each step) is true:
    then ``steps`` is closed. Returns (whether it was stopped, its return value or None)."""
    while True:
        if stopped():
            steps.close()
            return True, None
        try:
            step = next(steps)
        except StopIteration as stop:
            return False, stop.value
        yield step


def with_text(steps, text):
    """``(done, total)`` progress steps as job steps ``(done, total, text, None)``; returns
    what ``steps`` returns (use ``result = yield from with_text(...)``)."""
    return (yield from mapped(steps, lambda step: (step[0], step[1], text, None)))
