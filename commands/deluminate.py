"""`cli.py deluminate`: the shadow-free (deluminated) colour model of a model and its transfer model."""
from __future__ import annotations

import os

from .common import progress_printer
from ..core.files import strict_json


def add_parser(sub):
    s = sub.add_parser("deluminate", help="build the shadow-free colour model from a model and its transfer model")
    s.add_argument("model", help="standard model (colours with baked-in ambient occlusion)")
    s.add_argument("--transfer-model", required=True, help="transfer model of this model's shape")
    s.add_argument("--out", required=True, help="output model HDF5 (shape and landmarks kept)")
    s.add_argument("--method", choices=("expected", "sampled"), default="expected",
                   help="divide by the expected shape's occlusion (exact, default) or by sampled shapes' occlusion")
    s.add_argument("--samples", type=int, default=None,
                   help="colour samples of --method sampled (default max(10·K, 200))")
    s.add_argument("--floor", type=float, default=0.05, help="lowest ambient occlusion divided by (default 0.05)")
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(func=run)


def run(args):
    from ..core.files import model_io
    from ..core.files.output_set import OutputFile
    from ..core.files import transfer_model_io
    from ..core.prt import delumination
    model = model_io.read_model(args.model)
    tm = transfer_model_io.read_transfer_model(args.transfer_model)
    with OutputFile(args.out):
        out = delumination.deluminate(model, tm, args.samples, args.seed, args.floor,
                                      progress=progress_printer("deluminate"), method=args.method)
        model_io.write_model(out, args.out)
    print(strict_json.dumps({"out": os.path.abspath(args.out), "color_components": out.color.rank,
                      "mean_albedo_change": float((out.color.mean / model.color.mean - 1).mean())}, "the result"))
    return 0
