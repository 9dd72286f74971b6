"""``usdlayer validate``: check a bake against the output contract."""

from __future__ import annotations

import argparse
import sys

from . import HELP, args


def add_parser(sub) -> None:
    p = args.reader(sub, "validate", help=HELP["validate"],
                    description="Run the project's validators (primvar lengths, hole indices, extents, "
                                "unit normals, opacity range, first-frame samples; a sparse bake's rest "
                                "cover: exactly the untouched faces, at rest, no seam vertex moving) "
                                "with USD's built-in "
                                "validators on what the bake's own layer authors. The input it sublayers "
                                "is validated on its own: its problems are a warning naming the file, "
                                "not the bake's. Exit 0 valid, 1 problems, 2 error.")
    p.add_argument("--strict", action="store_true",
                   help="count the input's own problems too: exit 1 when the input has any")


def run(a: argparse.Namespace) -> int:
    from ..errors import InputError
    from ..tools.validate import validate_file

    try:
        problems = validate_file(a.baked, strict=a.strict)
    except InputError as exc:  # exit 2: could not validate at all
        print(f"usdlayer: error: {exc}", file=sys.stderr)
        return 2
    for p in problems:
        print(p)
    if problems:
        theirs = sum(p.startswith("the input @") for p in problems)
        where = f" ({theirs} of them its input's, --strict)" if theirs else ""
        print(f"{len(problems)} problem(s) in @{a.baked}@{where}")
        return 1
    print(f"usdlayer: @{a.baked}@ is valid", file=sys.stderr)  # a message, as diff's "match"
    return 0
