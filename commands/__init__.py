"""The command line of momo_prt: the same code as the Blender operators (cli.py starts it).

One module per command, each with ``add_parser(sub)`` and ``run(args)``; :data:`COMMANDS` joins
them in the order ``--help`` lists them. Every start builds every command's parser, so a command
imports the modules it works with when it runs (at the top of ``run``): with them all at the top,
``cli.py info`` would start in 1.1 s instead of 0.06 s (numpy, scipy, h5py for every command).

Exit status: 0 success, 2 bad arguments (with usage), 1 on an error, reported as one line
``error: ...`` on stderr (a traceback only with --debug), 130 when interrupted.
"""
from __future__ import annotations

import argparse
import signal
import sys
import warnings

from ..core.errors import MomoError
from . import (bake, convert, deluminate, experiment, fit, info, instance, landmarks, params, render, synth, texture,
               transfer_model)
from .common import CliError, end_progress_line

COMMANDS = (info, convert, synth, instance, render, bake, transfer_model, deluminate, fit, experiment, landmarks, texture,
            params)


# the commands that load Blender's Python module (images, ray casting, Cycles)
BLENDER_COMMANDS = {"render", "bake", "transfer-model", "fit", "experiment", "landmarks", "texture"}


def _start_blender() -> bool:
    """Import bpy (the bpy wheel; in a real Blender it is there) with Ctrl-C held back: an
    interrupt inside bpy's start-up crashes it (SIGSEGV and a traceback). False if one came."""
    if "bpy" in sys.modules:
        return True
    from .common import deferred_interrupt
    with deferred_interrupt() as interrupted:
        try:
            import bpy  # noqa: F401
        except ImportError:         # the command says what it needs, as without this
            pass
    return not interrupted()


def build_parser():
    p = argparse.ArgumentParser(prog="cli.py", description="momo_prt: Morphable Models with self-shadowing")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for command in COMMANDS:
        command.add_parser(sub)
    return p


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:   # argparse: usage already printed
        return int(e.code or 0)
    # the core's notes (e.g. landmarks the model does not know) as one line each
    warnings.showwarning = lambda message, *a, **k: print(f"note: {message}", file=sys.stderr)
    # numpy's floating-point warnings are no notes for users ("overflow encountered in cast"): every
    # result a command writes is checked finite where it is written, and fails naming the field
    warnings.filterwarnings("ignore", category=RuntimeWarning,
                            message=r"(overflow|invalid value|divide by zero|underflow) encountered")
    inherited = signal.getsignal(signal.SIGINT)      # SIG_IGN for a job started in the background
    try:
        if args.command in BLENDER_COMMANDS and not _start_blender():
            print("error: interrupted", file=sys.stderr)
            return 130
        # Ctrl-C as KeyboardInterrupt in every command: some bpy wheels (4.2) leave SIGINT at its
        # default action after their start-up, which kills the process without a word
        signal.signal(signal.SIGINT, signal.SIG_IGN if inherited == signal.SIG_IGN else signal.default_int_handler)
        return args.func(args)
    except KeyboardInterrupt:
        end_progress_line()
        print("error: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001  (one line for users, traceback with --debug)
        end_progress_line()
        if args.debug:
            raise
        print(f"error: {one_line(e)}", file=sys.stderr)
        return 1


def one_line(e: Exception) -> str:
    """The error line of an exception — one line, whatever a library's message holds: our own
    errors as they are, a file error with its file."""
    if isinstance(e, (CliError, MomoError)):
        text = str(e)
    elif isinstance(e, OSError) and e.filename:    # e.g. "/proc/nope: No such file or directory"
        text = f"{e.filename}: {e.strerror or e}"
    else:
        text = f"{type(e).__name__}: {e}"
    return " ".join(text.split())
