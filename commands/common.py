"""What the commands share: one-line errors, argument types, the progress line, the ray-casting
and Dask flags."""
from __future__ import annotations

import argparse
import contextlib
import importlib
import math
import signal
import sys

from ..blender import baking
from ..core.worker import cluster

class CliError(Exception):
    """An error reported as one line, exit status 1."""


def fail(message):
    raise CliError(message)


def floats(text: str):
    """Argument type: comma-separated numbers ("" → [])."""
    if text is None or text == "":
        return []
    try:
        values = [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got '{text}'") from None
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected finite numbers, got '{text}'")
    from ..core.files.limits import MAX_MAGNITUDE
    if any(abs(v) > MAX_MAGNITUDE for v in values):
        raise argparse.ArgumentTypeError(f"expected numbers within ±{MAX_MAGNITUDE:.0e}, got '{text}'")
    return values


def size(text: str):
    """Argument type: WIDTHxHEIGHT in pixels."""
    from ..core.files.image_header import max_pixels
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 128x128, got '{text}'") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive width and height, got '{text}'")
    if w * h > max_pixels():
        raise argparse.ArgumentTypeError(f"'{text}' is {w * h:,} pixels, above the limit of {max_pixels():,} "
                                         "(MOMO_PRT_MAX_IMAGE_PIXELS)")
    return w, h


def blender_images(what):
    """``blender/images.py`` (Blender's image API: PNG/JPEG), imported when a command reads or
    writes images, so that the commands without images run in a Python without Blender."""
    try:
        return importlib.import_module("..blender.images", __package__)
    except ImportError:
        fail(f"{what} needs Blender's image API: run it with blender -b -P cli.py or the bpy venv")


_PROGRESS_LINE_OPEN = [False]


def progress_printer(label):
    """report(done, total): a one-line percentage on stderr, rewritten in place."""
    state = {"last": -1}

    def report(done, total):
        pct = int(100 * done / max(total, 1))
        if pct != state["last"]:
            state["last"] = pct
            print(f"\r{label}: {done}/{total} ({pct}%)", end="" if done < total else "\n", file=sys.stderr,
                  flush=True)
            _PROGRESS_LINE_OPEN[0] = done < total
    return report


def end_progress_line():
    """End a progress line left open (a run stopped in the middle), so that the next line — an
    error, a note — starts on its own."""
    if _PROGRESS_LINE_OPEN[0]:
        print(file=sys.stderr, flush=True)
        _PROGRESS_LINE_OPEN[0] = False


def bake_arguments(s, jobs_help):
    """The ray-casting flags that bake and transfer-model share."""
    s.add_argument("--samples", type=int, default=900, help="ray directions per vertex (default 900)")
    s.add_argument("--bands", type=int, default=3, help="SH bands 1–5 (default 3 = 9 coefficients)")
    s.add_argument("--backend", choices=("bvh", "cycles"), default="bvh", help="ray caster (default bvh)")
    s.add_argument("--jobs", type=int, default=1, help=jobs_help)
    s.add_argument("--ray-method", choices=("auto", "embree", "batch", "loop"), default="auto",
                   help="bvh backend kernel: embree (embreex wheel), batch (Blender's BVH via Geometry Nodes), "
                        "loop (BVHTree.ray_cast per ray); auto = embree if installed, else batch")


def baker(backend, samples, bands, bounces, progress=None, jobs=1, method="auto"):
    """bake(points, triangles, normals) -> transfer for the chosen backend (blender.baking)."""
    baking.check(backend, bounces)
    baking.require_ray_casting()
    return baking.bake_function(backend, samples, bands, bounces, method=method, jobs=jobs, progress=progress)


def cluster_arguments(s, what):
    s.add_argument("--scheduler", metavar="ADDRESS",
                   help=f"run {what} on a running Dask scheduler (e.g. tcp://host:8786; needs dask and distributed)")
    s.add_argument("--cluster", metavar="local[:N]", help=f"run {what} on a local Dask cluster of N worker processes")


def cluster_client(args):
    """The Dask client of --scheduler or --cluster (a local cluster is started)."""
    if args.scheduler and args.cluster:
        fail("give --scheduler or --cluster, not both")
    return cluster.connect(scheduler=args.scheduler, cluster=args.cluster)


def close_client(client):
    local = getattr(client, "cluster", None)
    client.close()
    if local is not None:
        local.close()


def cluster_progress(label):
    line = cluster.progress_line(label)

    def report(done, total, per_worker):
        line(done, total, per_worker)
        _PROGRESS_LINE_OPEN[0] = done < total
    return report


@contextlib.contextmanager
def deferred_interrupt():
    """While inside, Ctrl-C (SIGINT) is remembered instead of raised — for the few seconds in
    which an output set is written and put in place, so that it is written whole; yields a
    function telling whether it came. Main thread only. An ignored SIGINT (a job started in the
    background) stays ignored."""
    came = []
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        yield lambda: False
        return
    old = signal.signal(signal.SIGINT, lambda signum, frame: came.append(signum))
    try:
        yield lambda: bool(came)
    finally:
        # inside `blender -b` the old handler is Blender's C handler (None to Python)
        signal.signal(signal.SIGINT, old if old is not None else signal.default_int_handler)
