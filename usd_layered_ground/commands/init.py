"""``usdlayer init``: write a stage whose ground carries every parameter."""

from __future__ import annotations

import argparse
import sys

from ..params import ParamSources, preset_names
from . import HELP, args
from .bake import params_file_source

EPILOG_INIT = """\
examples:
  usdlayer init shot.usda shot_ground.usda --ground /World/Mud --preset snow
  usdlayer bake shot_ground.usda out.usdc

OUT sublayers IN (which is never modified) and holds overs: LayeredGroundAPI on
the ground prim with every parameter authored (0 for auto lengths), and
LayeredGroundColliderAPI (layeredGround:enabled = true) on each collider that a
bake would detect. Edit the values in a DCC, then bake OUT with no flags. Since
every value is authored, a preset given to that bake only warns: choose the
preset here.

Art direction: init leaves a softness primvar painted on the ground mesh
(primvars:layeredGround:softness) and a collider's own rule parameters as IN
has them, and authors none; accumulationRate and softnessField are parameters,
authored with the others (0 and empty, off, unless IN or --params set them).
"""



def add_parser(sub) -> None:
    n = sub.add_parser("init", help=HELP["init"],
                       description="Write OUT, a stage that sublayers IN and applies the "
                                   "LayeredGroundAPI schema, with every parameter authored, to the "
                                   "ground prim, and LayeredGroundColliderAPI to the colliders a "
                                   "bake would detect.",
                       epilog=EPILOG_INIT, formatter_class=argparse.RawDescriptionHelpFormatter)
    n.add_argument("input", metavar="IN", help="input stage (.usda, .usdc, .usd, .usdz)")
    n.add_argument("output", metavar="OUT", help="stage to write (.usda for editing by hand)")
    n.add_argument("--ground", metavar="PRIM", help="path of the ground mesh, e.g. /World/Ground "
                                                    "(default: found as bake finds it)")
    n.add_argument("--preset", metavar="NAME", help=f"material preset whose values are authored: "
                                                    f"{', '.join(preset_names())} (default mud)")
    n.add_argument("--params", metavar="FILE.toml", help="parameter file whose values are authored "
                                                         "(over the preset's, as in bake)")
    n.add_argument("--frames", metavar="A:B", type=args.frames,
                   help="timecodes over which colliders are found moving (default: the stage's "
                        "start:end)")
    n.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    n.add_argument("-v", "--verbose", action="store_true", help="tracebacks on failure")


def run(a: argparse.Namespace) -> int:
    below = [params_file_source(a.params)] if a.params else []
    above = [("flag --preset", {"preset": a.preset})] if a.preset else []
    from ..baking.init_stage import init_stage

    result = init_stage(a.input, a.output, ParamSources(below, above), ground=a.ground,
                        overwrite=a.overwrite, frames=a.frames)
    colliders = ", ".join(f"<{c}>" for c in result.colliders) or "none"
    print(f"usdlayer: wrote @{a.output}@: LayeredGroundAPI on <{result.ground}> (preset "
          f"{result.params.preset}); LayeredGroundColliderAPI on {colliders}", file=sys.stderr)
    return 0


