"""momo_prt command line: the same code as the Blender operators.

    blender -b -P cli.py -- COMMAND ...         (a real Blender)
    .venv/bin/python cli.py COMMAND ...         (the bpy wheel venv; ./run cli COMMAND ...)

This file only finds the add-on package (this folder, imported as ``momo_prt`` whatever it is
called) and hands over to ``commands.main``. :func:`load_package` is also the bootstrap of the
tests, the demo and the benchmarks (they load this file and call it).
"""
import importlib.util
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def load_package(name="momo_prt"):
    """The add-on package from this folder (already imported: that module)."""
    if __package__:                      # installed: bl_ext.<repo>.momo_prt.cli
        return sys.modules[__package__]
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, os.path.join(HERE, "__init__.py"),
                                                  submodule_search_locations=[HERE])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


if __name__ == "__main__":
    try:
        commands = importlib.import_module(load_package().__name__ + ".commands")
        code = commands.main()
    except KeyboardInterrupt:            # Ctrl-C while the modules load, before the command runs
        print("error: interrupted", file=sys.stderr)
        code = 130
    sys.stdout.flush()
    sys.stderr.flush()
    # multiprocessing (process pools: --jobs, --chains) registers this script's module again as
    # __mp_main__; Blender frees the script's namespace before it quits and then crashes (3.4)
    # looking at every module in sys.modules
    sys.modules.pop("__mp_main__", None)
    if code:
        sys.exit(code)
