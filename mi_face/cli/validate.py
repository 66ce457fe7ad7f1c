"""`mi-face validate`: the validation study."""

from __future__ import annotations

from .common import print_json, progress_printer


def register(sub) -> None:
    v = sub.add_parser("validate", help="measure the simplified image formation against "
                       "path tracing (sphere, SH truncation, faces)")
    v.add_argument("-o", "--output", default="validation_out", help="folder for results.json, "
                   "summary.md, error maps and plots")
    v.add_argument("--quick", action="store_true", help="small sizes (under a minute)")
    v.add_argument("--json", action="store_true", help="print results.json to stdout")
    v.set_defaults(func=cmd_validate)


def cmd_validate(args) -> int:
    from ..validation import run

    res = run(args.output, quick=args.quick,
              progress=progress_printer(args.json))
    if args.json:
        print_json(res)
    return 0
