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
