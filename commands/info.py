"""`cli.py info`: a Morphable Model file's summary as JSON."""
from __future__ import annotations

from ..core.files import strict_json



def add_parser(sub):
    s = sub.add_parser("info", help="summary of a Morphable Model file as JSON")
    s.add_argument("model", help="model HDF5 file (file.h5 or file.h5#/root)")
    s.set_defaults(func=run)


def run(args):
    from ..core.files import model_io
    model = model_io.read_model(args.model)
    print(strict_json.dumps(model_io.model_info(model), "the result"))
    return 0
