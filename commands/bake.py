"""`cli.py bake`: bake the SH occlusion transfer of one shape, stored as a transfer model with K = 0."""
from __future__ import annotations

import os
import sys

from .common import bake_arguments, baker, fail, floats, progress_printer
from ..core.files import strict_json


def add_parser(sub):
    s = sub.add_parser("bake", help="bake the SH occlusion transfer of one shape (PRT)")
    s.add_argument("model")
    s.add_argument("--out", required=True, help="output transfer HDF5 (a transfer model with K = 0)")
    s.add_argument("--shape", type=floats, default=[], help="shape coefficients of the baked instance")
    bake_arguments(s, "processes for --ray-method loop (default 1)")
    s.add_argument("--bounces", type=int, default=0, help="light bounces (0 = occlusion only)")
    s.set_defaults(func=run)


def run(args):
    from ..core.files.output_set import OutputFile
    with OutputFile(args.out):          # locked and known writable before the bake
        return _bake(args)


def _bake(args):
    import numpy as np
    from ..core.files import model_io
    from ..core.model import mesh
    from ..core.files import transfer_model_io
    from ..core.model import transfer_model
    from ..core.prt import transfer
    transfer.check_bands(args.bands)
    transfer.check_samples(args.samples)
    if args.backend == "bvh" and args.ray_method != "loop" and args.jobs > 1:
        print(f"note: --jobs ignored with --ray-method {args.ray_method} (it uses all cores itself)", file=sys.stderr)
    bake = baker(args.backend, args.samples, args.bands, args.bounces, progress=progress_printer("bake"),
                 jobs=args.jobs, method=args.ray_method)
    model = model_io.read_model(args.model)
    if len(args.shape) > model.shape.rank:
        fail(f"{len(args.shape)} shape coefficients for a model with {model.shape.rank} shape components")
    pts = model.shape_points(args.shape or None)
    t = bake(pts, model.triangles, mesh.vertex_normals(pts, model.triangles))
    tm = transfer_model.LinearTransferModel(
        t.astype(np.float32), np.zeros((0,) + t.shape, np.float32), args.bands,
        transfer_model.model_fingerprint(model, 0), args.bounces, args.samples, args.backend, 1, 0, 0.0,
        os.path.abspath(args.model))
    transfer_model_io.write_transfer_model(tm, args.out)
    ao = transfer.ambient_occlusion(t)
    print(strict_json.dumps({"out": os.path.abspath(args.out), "vertices": model.n_vertices, "coefficients": t.shape[1],
                      "ambient_occlusion": {"min": float(ao.min()), "mean": float(ao.mean())}}, "the result"))
    return 0
