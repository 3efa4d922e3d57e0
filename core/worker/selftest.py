"""A task for the worker's own tests: counts, sleeps, fails or dies on request."""
from __future__ import annotations

import os
import time

from ..errors import MomoError


def selftest_task(args, report):
    """``args``: steps, sleep (seconds per step), fail_at (step: MomoError), crash_at (step:
    ``os._exit(7)``), echo (returned with the count)."""
    n = int(args.get("steps", 10))
    for i in range(1, n + 1):
        if i == args.get("fail_at"):
            raise MomoError(f"selftest failed at step {i}")
        if i == args.get("crash_at"):
            os._exit(7)
        time.sleep(float(args.get("sleep", 0.0)))
        report(i, n, "counting", lambda i=i: {"count": i, "pid": os.getpid()}, urgent=i == n)
    return {"count": n, "echo": args.get("echo"), "pid": os.getpid()}
