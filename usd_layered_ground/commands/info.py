"""``usdlayer info``: summarize a bake."""

from __future__ import annotations

import argparse

from . import args


def add_parser(sub) -> None:
    i = sub.add_parser("info", help="summarize a bake",
                       description="Print layers, tiles, frames, faces carved per frame and file size.")
    args.add_verbose(i)
    i.add_argument("baked", metavar="BAKED")


def run(a: argparse.Namespace) -> int:
    from ..info import info_text

    print(info_text(a.baked))
    return 0
