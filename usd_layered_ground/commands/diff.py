"""``usdlayer diff``: compare two bakes sample by sample."""

from __future__ import annotations

import argparse
import sys

from . import HELP, args


def add_parser(sub) -> None:
    d = sub.add_parser("diff", help=HELP["diff"],
                       description="Compare two bakes attribute by attribute and time sample by "
                                   "time sample. Exit 0 when equal within tolerance, 1 when they "
                                   "differ, 2 on error.")
    args.add_verbose(d)
    d.add_argument("a", metavar="A", help="a bake written by usdlayer bake")
    d.add_argument("b", metavar="B", help="another bake, compared with A")
    d.add_argument("--rtol", type=args.tolerance, default=1e-6, help="relative tolerance (default 1e-6)")
    d.add_argument("--atol", type=args.tolerance, default=1e-6, help="absolute tolerance (default 1e-6)")
    d.add_argument("--max", type=args.count, default=10, help="differences to print (default 10)")


def run(a: argparse.Namespace) -> int:
    from ..errors import InputError
    from ..tools.diff import diff_files
    from ..usd.contract import open_bake

    try:
        for path in (a.a, a.b):
            open_bake(path)  # two bakes, or one line saying which is none
        diffs = diff_files(a.a, a.b, rtol=a.rtol, atol=a.atol, limit=a.max)
    except InputError as exc:  # exit 2: neither "same" nor "different"
        print(f"usdlayer: error: {exc}", file=sys.stderr)
        return 2
    for line in diffs.lines:
        print(line)
    if diffs.count:
        more = diffs.count - len(diffs.lines)
        print(f"{diffs.count} difference(s)" + (f" ({more} not shown)" if more > 0 else ""))
        return 1
    print(f"usdlayer: @{a.a}@ and @{a.b}@ match (rtol {a.rtol:g}, atol {a.atol:g})",
          file=sys.stderr)
    return 0
