"""Shared helpers for the benchmark scripts: import the repo as ``momo_prt``, time things."""
from __future__ import annotations

import os
import runpy
import statistics
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, "tools"))


def package():
    """The checkout as ``momo_prt``, by cli.py's bootstrap."""
    return runpy.run_path(os.path.join(REPO, "cli.py"))["load_package"]()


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
    from momo_prt.core.files.model_io import read_model, write_model
    with tempfile.TemporaryDirectory() as d:
        write_model(model, os.path.join(d, "model.h5"))
        return read_model(os.path.join(d, "model.h5"))


SHARED = os.path.join(os.path.dirname(REPO), "shared", "data")


def ict_folder():
    """ICT-FaceKit's test subset (../shared/data, MIT) unpacked into .cache/bench/ict/FaceXModel."""
    import tarfile
    out = os.path.join(cache_dir(), "ict")
    folder = os.path.join(out, "FaceXModel")
    if not os.path.isdir(folder):
        with tarfile.open(os.path.join(SHARED, "ict-facekit", "FaceXModel-subset.tar.xz")) as t:
            t.extractall(out)
    return folder


def ict_model():
    """That subset converted by ``cli.py convert`` (with its dense correspondence) into
    .cache/bench/ict-HASH.h5, once per version of the colour prior and the correspondence it is given
    (HASH: of the files that make them): the model the real-photo benchmarks fit by default."""
    import hashlib
    import subprocess
    digest = hashlib.sha256()
    for name in ("model/skin_tones.py", "model/smooth_color.py", "detection/correspondence.py"):
        with open(os.path.join(REPO, "core", name), "rb") as f:
            digest.update(f.read())
    path = os.path.join(cache_dir(), f"ict-{digest.hexdigest()[:8]}.h5")
    if not os.path.exists(path):
        subprocess.run([sys.executable, os.path.join(REPO, "cli.py"), "convert", ict_folder(), "--out", path],
                       check=True, stdout=subprocess.DEVNULL)
    return path
