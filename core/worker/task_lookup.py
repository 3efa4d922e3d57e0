"""Looking up a worker's task by name in the registry the worker was started with.

The registry ({name: ``task(args, report) -> result``}) is made above this package
(:mod:`core.task_registry`), so the worker names none of the modules whose functions it runs.
"""
from __future__ import annotations


class Stopped(Exception):
    """Raised by ``report`` when the parent asked the worker to stop."""


def resolve(name: str, tasks: dict):
    """The task called ``name`` in ``tasks``; a KeyError naming the known ones otherwise."""
    if name not in tasks:
        raise KeyError(f"unknown worker task '{name}' (known: {', '.join(sorted(tasks))})")
    return tasks[name]
