"""Shared helpers for the benchmark scripts: import the repo as ``momo_prt``, time things."""
from __future__ import annotations

import importlib.util
import os
import statistics
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, "tools"))


def package():
    if "momo_prt" not in sys.modules:
        spec = importlib.util.spec_from_file_location("momo_prt", os.path.join(REPO, "__init__.py"),
                                                      submodule_search_locations=[REPO])
        mod = importlib.util.module_from_spec(spec)
        sys.modules["momo_prt"] = mod
        spec.loader.exec_module(mod)
    return sys.modules["momo_prt"]


def median_time(fn, repeat=5, warmup=1):
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), times


def cache_dir():
    d = os.path.join(REPO, ".cache", "bench")
    os.makedirs(d, exist_ok=True)
    return d
