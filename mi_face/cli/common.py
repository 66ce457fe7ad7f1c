"""What several commands share: printing JSON, metrics and progress; the face to show."""

from __future__ import annotations

import json
import sys


def print_json(obj) -> None:
    print(json.dumps(obj, indent=1))


def print_metrics(res: dict, as_json: bool) -> None:
    if as_json:
        print_json(res)
        return
    for k, v in res.items():
        print(f"{k:>18}: {v:.4f}" if isinstance(v, float) else f"{k:>18}: {v}")


def progress_printer(as_json: bool):
    """Progress goes to stderr when stdout carries JSON."""
    return (lambda m: print(m, file=sys.stderr)) if as_json else print


def code_for(model, args):
    """The face of `--code` (default: the mean face) with `--yaw` degrees added."""
    import numpy as np

    layout = model.layout()
    code = layout.load(args.code) if args.code else layout.default()
    if args.yaw is not None:
        code.rotation = code.rotation + np.radians([0.0, args.yaw, 0.0])
    return code
