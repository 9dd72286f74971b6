"""``usdlayer preview``: render a slice or a top view of a bake."""

from __future__ import annotations

import argparse
import sys

from . import HELP, args


def add_parser(sub) -> None:
    pv = args.reader(sub, "preview", help=HELP["preview"],
                     description="Write an image of a baked frame with OpenImageIO: a cross-section "
                                 "through every layer (--slice) or a top-down height map with holes "
                                 "marked (--top).")
    pv.add_argument("--frame", type=float, required=True, metavar="F", help="the timecode to draw")
    g = pv.add_mutually_exclusive_group(required=True)
    g.add_argument("--slice", metavar="AXIS=VALUE",
                   help="vertical section at a stage-axis coordinate, e.g. x=0.5 (stage units)")
    g.add_argument("--top", action="store_true",
                   help="top-down height map: dark low, light high, holes red, tunnels under an intact "
                        "top blue")
    pv.add_argument("-o", "--output", required=True, metavar="IMAGE", help="image file (.png, .exr, ...); an existing one is replaced")
    pv.add_argument("--width", type=int, default=800, help="image width in pixels (default 800)")


def run(a: argparse.Namespace) -> int:
    from ..tools.preview import preview

    preview(a.baked, frame=a.frame, slice_spec=a.slice, top=a.top,
            output=a.output, width=a.width)
    print(f"usdlayer: wrote @{a.output}@", file=sys.stderr)
    return 0
