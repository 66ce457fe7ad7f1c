"""The `mi-face` command line: one module per command, each with its parser next to its
handler; they parse arguments, call the API and print, with no logic of their own.

Every user mistake raises a `MiFaceError`, printed here as one line with a non-zero exit code.
"""

from __future__ import annotations

import argparse
import os
import sys

from ..errors import MiFaceError
from . import (
    bench,
    corpus,
    demo,
    detect,
    doctor,
    edit,
    fit,
    mesh_ae,
    model,
    render,
    train,
    validate,
)

COMMANDS = (doctor, model, render, detect, fit, bench, corpus, train, mesh_ae, validate, edit,
            demo)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mi-face", description="mi_face: face reconstruction "
                                "by inverse rendering with Mitsuba 3 and Dr.Jit")
    sub = p.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.register(sub)
    return p


def run_reporting_errors(func, prog: str = "mi-face") -> int:
    """func()'s exit code, with a user's mistake (`MiFaceError`) or Ctrl-C printed as one
    line under the program's name instead of a traceback: for `mi-face` and the scripts in
    benchmarks/ alike. SIGTERM (a batch system's stop, `kill`) stops a command as Ctrl-C does,
    so its temporary output folder and lock are cleaned up the same way."""
    from ..fileio import sigterm_interrupts

    try:
        with sigterm_interrupts():
            return func()
    except MiFaceError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into a reader that stopped (e.g. `| head`)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors(lambda: args.func(args))
