"""``usdlayer validate``: check a bake against the output contract."""

from __future__ import annotations

import argparse
import sys

from . import args


def add_parser(sub) -> None:
    args.reader(sub, "validate", help="check a bake against the output contract",
                description="Run the project's validators (primvar lengths, hole indices, extents, "
                            "unit normals, opacity range, first-frame samples) with USD's built-in "
                            "validators. Exit 0 valid, 1 problems, 2 error.")


def run(a: argparse.Namespace) -> int:
    from ..errors import InputError
    from ..validate import validate_file

    try:
        problems = validate_file(a.baked)
    except InputError as exc:  # exit 2: could not validate at all
        print(f"usdlayer: error: {exc}", file=sys.stderr)
        return 2
    for p in problems:
        print(p)
    if problems:
        print(f"{len(problems)} problem(s) in @{a.baked}@")
        return 1
    print(f"usdlayer: @{a.baked}@ is valid", file=sys.stderr)  # a message, as diff's "match"
    return 0
