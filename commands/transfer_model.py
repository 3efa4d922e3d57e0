"""`cli.py transfer-model`: learn the linear transfer model (shape and expression coefficients → transfer)."""
from __future__ import annotations

import os
import sys
import time

from ..core.files import strict_json
from .common import (bake_arguments, baker, close_client, cluster_arguments, cluster_client, cluster_progress, fail,
                     progress_printer)


def add_parser(sub):
    s = sub.add_parser("transfer-model", help="learn the linear transfer model (shape coefficients → transfer)")
    s.add_argument("model")
    s.add_argument("--out", required=True, help="output transfer model HDF5")
    s.add_argument("--components", type=int, default=50, help="shape components K (default 50)")
    s.add_argument("--expression-components", type=int, default=None,
                   help="expression components J the transfer depends on (default 5 of a PCA expression "
                        "model, every blendshape of a blendshape model; at most the model's; 0 without one)")
    s.add_argument("--shapes", type=int, default=None, help="sampled faces M (default 2(K+J))")
    bake_arguments(s, "parallel bake processes for --ray-method loop (default 1)")
    s.add_argument("--seed", type=int, default=0, help="seed of the sampled shapes")
    s.add_argument("--ridge", type=float, default=0.0, help="ridge penalty on the slopes")
    s.add_argument("--cache", help="per-shape bake cache folder (default: .transfer-cache next to --out)")
    cluster_arguments(s, "the bakes (one Embree bake per task)")
    s.set_defaults(func=run)


def run(args):
    from ..core.files import model_io
    from ..core.files.output_set import OutputFile
    from ..core.prt.transfer_model import estimated_bytes
    model = model_io.read_model(args.model)
    need = estimated_bytes(model, args.components, args.shapes, args.bands)
    with OutputFile(args.out, need_bytes=need):          # locked, writable and room for it before the bakes
        return _build(args, model)


def _build(args, model):
    from ..core.files import transfer_model_io
    from ..core.prt import transfer, transfer_model
    transfer.check_bands(args.bands)
    transfer.check_samples(args.samples)
    bake = baker(args.backend, args.samples, args.bands, 0, method=args.ray_method)
    K = args.components
    rank = model.expression.rank if model.has_expression else 0
    J = transfer_model.default_expression_components(model) if args.expression_components is None \
        else args.expression_components
    if J and not rank:
        print(f"note: {args.model} has no expression model: --expression-components ignored", file=sys.stderr)
        J = 0
    M = args.shapes if args.shapes is not None else 2 * (K + J)
    if args.backend == "cycles" and args.jobs > 1:
        print("note: --jobs ignored with the Cycles backend (Cycles uses all cores itself)", file=sys.stderr)
        args.jobs = 1
    cache = args.cache or os.path.join(os.path.dirname(os.path.abspath(args.out)), ".transfer-cache")
    t0 = time.perf_counter()
    extra = {}
    if args.scheduler or args.cluster:
        if args.backend != "bvh" or args.ray_method not in ("auto", "embree"):
            fail("--scheduler/--cluster bake with Embree on the workers: use --backend bvh with --ray-method "
                  "auto or embree")
        client = cluster_client(args)
        try:
            tm, sent = transfer_model.build_on_cluster(client, model, args.model, K, M, args.bands, args.samples,
                                                       args.backend, args.seed, args.ridge, cache,
                                                       os.path.abspath(args.model), J,
                                                       progress=cluster_progress("bakes"))
        finally:
            close_client(client)
        extra = {"tasks_sent": sent}
    else:
        tm = transfer_model.build(model, K, M, bake, args.bands, args.samples, args.backend, args.seed, args.ridge,
                        cache_dir=cache, progress=progress_printer("bakes"), jobs=args.jobs,
                        model_file=os.path.abspath(args.model), n_expression=J)
    transfer_model_io.write_transfer_model(tm, args.out)
    print(strict_json.dumps({"out": os.path.abspath(args.out), "components": K, "expression_components": J, "shapes": M,
                      "held_out": tm.held_out,
                      "seconds": round(time.perf_counter() - t0, 2), "cache": cache, **extra}, "the result"))
    return 0
