"""`cli.py params`: render parameter files: any version printed as pretty V4 JSON."""
from __future__ import annotations

import sys



def add_parser(sub):
    s = sub.add_parser("params", help="render parameter files")
    s.add_argument("--show", required=True, metavar="P.rps", help="print any version as pretty V4 JSON")
    s.set_defaults(func=run)


def run(args):
    from ..core.files import params_io
    sys.stdout.write(params_io.dumps(params_io.read_rps(args.show), pretty=True))
    return 0
