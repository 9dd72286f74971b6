"""``usdlayer maps``: per-frame float EXR maps of a bake, for game engines and compositors."""

from __future__ import annotations

import argparse
import sys

from ..words import count
from . import HELP, args

EPILOG = """\
files, per frame NNNN (whole frames, 4 digits), float32 EXR, no colour transform:
  height.NNNN.exr        per vertex, (nu+1) x (nv+1), 1 channel (Y): the top layer's
                         height above its rest surface, stage units
  normal.NNNN.exr        per vertex, 3 channels (R, G, B = ground x, y, up): the top
                         layer's baked normals, unit vectors
  mask.NNNN.exr          per face, nu x nv, 1 channel: the top layer's opacity
                         (1 opaque, 0 carved; on an outline 'contour' bake, a hole's
                         edge cells by the share of them its faces cover)
  depth_open.NNNN.exr    per face: k x spacing for the first opaque layer k seen from
                         above (layers x spacing where every layer is carved)
  depth_carved.NNNN.exr  per face: (k + 1) x spacing for the deepest carved layer k,
                         0 where nothing is carved; more than depth_open under tunnels

Image up is ground +y (stage +y on a Z-up stage, -z on a Y-up one; row 0 is the
last grid row), x to the right. Per vertex, a pixel's centre is a vertex; per face,
a face's centre. Depths are below the top layer's rest surface, in stage units. Every file's header says so
(usdlayer:registration, usdlayer:rowOrder, usdlayer:groundRect, usdlayer:frame, ...):
see docs/maps.md.

examples:
  usdlayer maps out.usdc -o maps                  every baked frame into maps/
  usdlayer maps out.usdc --frames 10:20 -o maps   frames 10 to 20 only
  usdlayer maps out.usdc -o maps --overwrite      replace maps written before
"""


def add_parser(sub) -> None:
    m = args.reader(sub, "maps", help=HELP["maps"],
                    description="Write float EXR maps of the top layer and of the carving at each\n"
                                "baked frame, with OpenImageIO, for game engines and compositors.",
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    m.epilog = EPILOG
    m.add_argument("-o", "--output", required=True, metavar="DIR",
                   help="folder to write into (made if missing; its parent must exist)")
    m.add_argument("--frames", type=args.frames, metavar="A:B",
                   help="whole frames A to B, both included (default: every baked frame)")
    m.add_argument("--overwrite", action="store_true", help="replace map files that exist")
    m.add_argument("-q", "--quiet", action="count", default=0, help="no progress lines (the summary line stays)")


def run(a: argparse.Namespace) -> int:
    from ..tools.maps import MAPS, write_maps

    a.console.desc = "maps"
    written = write_maps(a.baked, a.output, frames=a.frames, overwrite=a.overwrite,
                         progress=a.console)
    a.console.close()
    frames = len(written) // len(MAPS)
    print(f"usdlayer: wrote {count(len(written), 'map')} ({count(frames, 'frame')}) "
          f"in @{a.output}@", file=sys.stderr)
    return 0
