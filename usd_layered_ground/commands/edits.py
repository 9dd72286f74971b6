"""``usdlayer edits``: what an artist's edits layer changes in a bake."""

from __future__ import annotations

import argparse

from ..words import count
from . import HELP, args

EPILOG = """\
An edit is a time sample, in the edits layer's own specs, of a tile's
primvars:displayOpacity (any layer) or of the top layer's points whose value
differs from BAKED's at its frame; opacities compare as a bake stores them,
in steps of 1/255. One line per tile, frame and attribute:

  /LayeredGround/Layer_000/Tile_001_002.primvars:displayOpacity  frame 120  12 faces restored

'usdlayer bake IN BAKED --edits EDITS' re-bakes BAKED with them. An edit that
does not fit the output contract (a tile or layer BAKED lacks, a sample at no
baked frame, an array of the wrong length, an opacity outside [0, 1], a point
moved sideways, a default value) is refused with one line (exit 2). Other
attributes the layer authors on tiles (holeIndices, normals, extent) are not
read: the bake derives them.

example:
  usdlayer edits out.usdc edits.usda
"""


def add_parser(sub) -> None:
    p = args.reader(sub, "edits", help=HELP["edits"],
                    description="List, by tile, frame and attribute, the edits an artist's layer "
                                "over BAKED holds: what 'usdlayer bake IN BAKED --edits EDITS' "
                                "would make the state at those frames. A tile no collider reaches (under "
                                "a sparse bake's rest cover) has no mesh to edit: an edit of one is refused.",
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("edits", metavar="EDITS", help="the edits layer (.usda, .usdc, .usd)")
    p.epilog = EPILOG


def run(a: argparse.Namespace) -> int:
    import numpy as np

    from ..baking.edits_layer import read_edits
    from ..usd.contract import open_bake

    bake = open_bake(a.baked)
    lo, hi = bake.frame_range
    found = read_edits(a.edits, bake, [float(t) for t in np.arange(lo, hi + 0.5)])
    for e in found.entries:
        print(f"{e.path}  frame {e.frame:g}  {e.what}")
    if found.ignored:
        print(f"not read (the bake derives them): {count(len(found.ignored), 'attribute')}, "
              f"{', '.join(f'<{p}>' for p in found.ignored[:3])}{' ...' if len(found.ignored) > 3 else ''}")
    n = len(found.frames)
    first = f", the first at frame {found.first:g}" if n else ""
    print(f"@{a.edits}@: {count(len(found.entries), 'edit')} at {count(n, 'frame')}{first}")
    if (bake.param("refine") or 1) > 1 and found.entries:  # a refined bake
        print(f"note: @{a.baked}@ is a refined bake (refine > 1): 'usdlayer bake --edits' refuses to "
              f"re-bake it; bake the shot with --refine 1 to edit it")
    return 0
