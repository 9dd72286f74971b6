"""``usdlayer info``: summarize a bake."""

from __future__ import annotations

import argparse

from . import HELP, args

#: USD is called from this thread alone (one layer read): its diagnostics are gathered by a
#: trap of this thread's, without importing pxr.UsdUtils (:mod:`..usd.diagnostics`)
USD_THREADS = False


def add_parser(sub) -> None:
    args.reader(sub, "info", help=HELP["info"],
                description="Print layers, tiles (of a sparse bake: how many a collider reaches, and "
                            "the rest cover's blocks over the others), frames, the faces open at each "
                            "frame (carved, and not refilled or settled back since; all layers) and the "
                            "file size.")


def run(a: argparse.Namespace) -> int:
    from ..tools.info import info_text

    print(info_text(a.baked))
    return 0
