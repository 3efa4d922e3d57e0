"""momo_prt command line: the same code as the Blender operators.

    blender -b -P cli.py -- COMMAND ...         (a real Blender)
    .venv/bin/python cli.py COMMAND ...         (the bpy wheel venv; ./run cli COMMAND ...)

Commands: info, synth, instance. Exit status: 0 success, 2 bad arguments (with
usage), 1 on an error, reported as one line ``error: ...`` on stderr (a traceback
only with --debug).
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def _package():
    """The add-on package, imported from this folder as ``momo_prt`` (whatever it is called)."""
    if __package__:
        return sys.modules[__package__]
    name = "momo_prt"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, os.path.join(HERE, "__init__.py"),
                                                  submodule_search_locations=[HERE])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def _floats(text: str):
    if text is None or text == "":
        return []
    try:
        return [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got '{text}'") from None


def cmd_info(args, pkg):
    io = importlib.import_module(pkg.__name__ + ".core.model_io")
    model = io.read_model(args.model)
    print(json.dumps(io.model_info(model)))
    return 0


def cmd_synth(args, pkg):
    synthetic = importlib.import_module(pkg.__name__ + ".core.synthetic")
    try:
        raycast = importlib.import_module(pkg.__name__ + ".blender.raycast")
        raycast._mathutils()
    except ImportError:
        _fail("synth needs Blender's mathutils for ray casting: run it with blender -b -P cli.py or the bpy venv")
    t0 = time.perf_counter()
    paths = synthetic.write_synthetic(args.out, args.level, args.seed, raycast.ambient_occlusion)
    print(json.dumps({**paths, "level": args.level, "seed": args.seed,
                      "seconds": round(time.perf_counter() - t0, 3)}))
    return 0


def cmd_instance(args, pkg):
    io = importlib.import_module(pkg.__name__ + ".core.model_io")
    ply = importlib.import_module(pkg.__name__ + ".core.ply")
    model = io.read_model(args.model)
    expression = args.expression if model.has_expression else None
    if args.expression and not model.has_expression:
        _fail(f"{args.model}: the model has no expression model (--expression given)")
    inst = model.instance(args.shape or None, args.color or None, expression or None)
    ply.write_ply(args.out, inst.points, inst.triangles, inst.colors)
    print(json.dumps({"out": os.path.abspath(args.out), "vertices": model.n_vertices,
                      "triangles": model.n_triangles}))
    return 0


class CliError(Exception):
    """An error reported as one line, exit status 1."""


def _fail(message):
    raise CliError(message)


def build_parser():
    p = argparse.ArgumentParser(prog="cli.py", description="momo_prt: Morphable Models with self-shadowing")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    s = sub.add_parser("info", help="summary of a Morphable Model file as JSON")
    s.add_argument("model", help="model HDF5 file (file.h5 or file.h5#/root)")
    s.set_defaults(func=cmd_info)

    s = sub.add_parser("synth", help="write the built-in synthetic face (face.h5, face_deluminated.h5)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--level", choices=("low", "medium", "high"), default="medium",
                   help="mesh resolution: ~1.5k, ~6k or ~24k vertices (default medium)")
    s.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    s.set_defaults(func=cmd_synth)

    s = sub.add_parser("instance", help="write a model instance as a PLY mesh with vertex colours")
    s.add_argument("model")
    s.add_argument("--shape", type=_floats, default=[], help="shape coefficients a,b,... (std devs)")
    s.add_argument("--color", type=_floats, default=[], help="colour coefficients a,b,...")
    s.add_argument("--expression", type=_floats, default=[], help="expression coefficients a,b,...")
    s.add_argument("--out", required=True, help="output .ply")
    s.set_defaults(func=cmd_instance)
    return p


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:   # argparse: usage already printed
        return int(e.code or 0)
    pkg = _package()
    known_errors = (CliError, importlib.import_module(pkg.__name__ + ".core.errors").MomoError)
    try:
        return args.func(args, pkg)
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001  (one line for users, traceback with --debug)
        if args.debug:
            raise
        msg = str(e) if isinstance(e, known_errors) else f"{type(e).__name__}: {e}"
        print(f"error: {msg}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    if code:
        sys.exit(code)
