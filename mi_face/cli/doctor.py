"""`mi-face doctor`: versions, LLVM, variant, threads, caches, shared data."""

from __future__ import annotations

from .common import print_json


def register(sub) -> None:

    d = sub.add_parser("doctor", help="report versions, LLVM, variant, threads, data")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_doctor)


def cmd_doctor(args) -> int:
    from ..doctor import format_report, report

    r = report()
    print_json(r) if args.json else print(format_report(r))
    return 0 if r["ok"] else 3
