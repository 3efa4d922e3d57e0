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


def as_loaded(model):
    """``model`` written to a scalismo-layout HDF5 file and read back: float32 bases, as
    every model the product renders comes from a file (in-memory synthetic models are
    float64 and slower to instantiate)."""
    import tempfile
    package()
    from momo_prt.core.model_io import read_model, write_model
    with tempfile.TemporaryDirectory() as d:
        write_model(model, os.path.join(d, "model.h5"))
        return read_model(os.path.join(d, "model.h5"))
