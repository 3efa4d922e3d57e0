"""The tasks a worker runs, by name: ``task(args, report) -> result`` (see the package).

Modules are named relative to ``core`` and imported only when the task is looked up, so a
worker imports what its task needs (numpy, scipy, h5py) before it reports ready.
"""
from __future__ import annotations

import importlib

TASKS = {
    "fit": ("..fitting.progress", "fit_task"),
    "quantitative": ("..experiments.tasks", "quantitative_task"),
    "qualitative": ("..experiments.tasks", "qualitative_task"),
    "transfer_model": ("..transfer_model", "build_task"),
    "selftest": (".selftest", "selftest_task"),
}


class Stopped(Exception):
    """Raised by ``report`` when the parent asked the worker to stop."""


def resolve(name: str):
    if name not in TASKS:
        raise KeyError(f"unknown worker task '{name}' (known: {', '.join(sorted(TASKS))})")
    module, function = TASKS[name]
    return getattr(importlib.import_module(module, __package__), function)


def run_steps(steps, report=None, urgent=lambda done, total: True):
    """Run a job's step generator — it yields ``(done, total, text, state)`` — to its return
    value, handing each step to ``report`` (a worker's, or None); ``urgent(done, total)``
    says which steps must reach the parent (the others are coalesced)."""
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
