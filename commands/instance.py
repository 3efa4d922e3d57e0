"""`cli.py instance`: a model instance as a binary PLY with vertex colours."""
from __future__ import annotations

import os

from .common import fail, floats
from ..core.files import strict_json


def add_parser(sub):
    s = sub.add_parser("instance", help="write a model instance as a PLY mesh with vertex colours")
    s.add_argument("model")
    s.add_argument("--shape", type=floats, default=[], help="shape coefficients a,b,... (std devs)")
    s.add_argument("--color", type=floats, default=[], help="colour coefficients a,b,...")
    s.add_argument("--expression", type=floats, default=[], help="expression coefficients a,b,...")
    s.add_argument("--out", required=True, help="output .ply")
    s.set_defaults(func=run)


def run(args):
    from ..core.files import model_io, ply
    model = model_io.read_model(args.model)
    expression = args.expression if model.has_expression else None
    if args.expression and not model.has_expression:
        fail(f"{args.model}: the model has no expression model (--expression given)")
    inst = model.instance(args.shape or None, args.color or None, expression or None)
    ply.write_ply(args.out, inst.points, inst.triangles, inst.colors)
    print(strict_json.dumps({"out": os.path.abspath(args.out), "vertices": model.n_vertices,
                      "triangles": model.n_triangles}, "the result"))
    return 0
