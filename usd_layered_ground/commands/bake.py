"""``usdlayer bake``: bake a layered ground from an animated collider."""

from __future__ import annotations

import argparse
import contextlib
import os
import time
from typing import TYPE_CHECKING

from ..errors import Interrupted, UsageError
from ..params import (RENAMED, SPEC_BY_NAME, SPECS, ParamSources, preset_names, read_params_file,
                      warn_renamed)
from ..params.lengths import unit_names
from ..shot.purpose import PURPOSE_RULES
from ..words import count
from . import HELP, args
from .console import LOG_EVERY
from .workers import forked_workers

if TYPE_CHECKING:
    from ..baking.baker import BakeReport, BakeRequest

# The bake's own modules are imported when it runs: every other subcommand
# (merge, info, diff, ...) builds this parser too, and starts faster without them.

EPILOG_BAKE = """\
examples:
  usdlayer bake samples/ball_drop.usda out.usdc
  usdlayer bake shot.usda out.usdc --ground /World/Mud --collider /World/Ball --frames 1:120
  usdlayer bake shot.usda out.usdc --preset snow --layer-count 24 --layer-spacing 1cm \\
      --cell-size 1cm
  usdlayer bake shot.usda out.usdc --edits edits.usda   # re-bake with an artist's edits over OUT

Without --ground, the one static mesh lying flat across the up axis is the
ground. Without --collider, every gprim that moves, or that reaches into the
layer volume, collides. Lengths take stage units or a unit suffix (2cm, 0.5m).
The output sublayers the input; the input is never modified. OUT is written
beside itself as OUT's stem + '.partial' + its extension (out.partial.usdc) and
moved into place when complete.

Faults: SIGINT or SIGTERM stops the bake after the current frame and keeps
the partial file (exit 130 or 143; a second signal stops at once). After a
stop, a crash or a kill, the same command again continues from the last
saved frame (every save_every frames, or sooner once save_mib MiB are
unsaved) and gives the same OUT as a bake that was never interrupted;
--restart bakes from the first frame instead, and a partial file of another
bake is refused (exit 2) and kept. --overwrite concerns OUT only. While
it runs, a bake holds OUT's name + '.lock' beside OUT; a second bake to the
same OUT refuses.

Frames before 0: --frames -5:30 (or --frames=-5:30).
"""


EPILOG_SCHEMA = """
The stage can carry the parameters: without --ground, the prim carrying
LayeredGroundAPI is the ground; without --collider, a gprim whose
layeredGround:enabled (LayeredGroundColliderAPI) is true collides even where
detection would miss it, and one whose value is false is left out.
Parameters come from, weakest first: the defaults, the preset, the --params
file, the layeredGround:* attributes authored on the input's ground prim
(usdlayer init writes them all), and the flags.

Art direction (docs/parameters.md, Art direction): the ground mesh's float
primvar primvars:layeredGround:softness (0 rigid, 1 as without it) or the
image softness_field paints where the ground yields; ringHeights,
displacementScale, displacementMax, blendFraction, compression and conserve
authored on a collider with LayeredGroundColliderAPI are that collider's own,
over the ground's whatever set it; accumulation_rate fills trails back in.
"""


#: The parameters with a flag of their own (SPECS names each flag: --layer-count), their
#: metavars and types; the others come from a --params file or the stage.
FLAGS = {"layer_count": ("N", int), "layer_spacing": ("S", str), "cell_size": ("SIZE", str),
         "tile_size": ("N", int), "refine": ("F", int)}

#: What the parameter flags are called: each parameter's flag is its TOML key with dashes.
EPILOG_RENAMED = """
Each parameter flag is its TOML key with dashes, the attribute's name in snake_case
(layeredGround:layerCount: layer_count, --layer-count). Deprecated spellings, still
accepted with a warning (docs/names.md):
  """ + ", ".join(f"--{old} (--{new.replace('_', '-')})" for old, new in RENAMED.items() if new in FLAGS) + "."


def add_parser(sub) -> None:
    b = sub.add_parser("bake", help=HELP["bake"],
                       description="Read an animated collider from IN, carve and deform a stack of "
                                   "ground layers at every timecode, and write them to OUT as "
                                   "time-sampled UsdGeom.Mesh tiles.",
                       epilog=EPILOG_BAKE, formatter_class=argparse.RawDescriptionHelpFormatter)
    b.add_argument("input", metavar="IN", help="input stage (.usda, .usdc, .usd, .usdz)")
    b.add_argument("output", metavar="OUT", help="output stage; its extension picks the format "
                                                  "(.usdc or .usd: crate, .usda: text)")
    b.add_argument("--ground", metavar="PRIM", help="path of the ground mesh, e.g. /World/Ground")
    b.add_argument("--collider", metavar="PRIM", action="append",
                   help="path of a collider gprim (Sphere, Cube, Capsule, Cylinder, Mesh, a skinned "
                        "Mesh), or of a group standing for every collidable gprim under it (a "
                        "SkelRoot, an Xform, an asset's root, an instanceable prim, a "
                        "PointInstancer); repeatable")
    b.add_argument("--frames", metavar="A:B", type=args.frames,
                   help="timecodes to bake, both ends included (default: the stage's start:end)")
    b.add_argument("--frames-outside", action="store_true",
                   help="bake --frames even where they lie wholly outside the stage's time range "
                        "(the colliders then hold their first or last pose)")
    b.add_argument("--preset", metavar="NAME", help=f"material preset: {', '.join(preset_names())} "
                                                    f"(default mud, the thesis's values)")
    b.add_argument("--params", metavar="FILE.toml", help="parameter file; keys as in the table below")
    for name, (metavar, typ) in FLAGS.items():
        spec = SPEC_BY_NAME[name]
        default = "auto" if spec.default is None else spec.default  # None: worked out from the ground
        b.add_argument(spec.flag, dest=name, metavar=metavar, type=typ, help=f"{spec.doc} Default: {default}.")
    for old, name in RENAMED.items():  # deprecated spellings: they work, with a warning
        if name in FLAGS:
            metavar, typ = FLAGS[name]
            b.add_argument(f"--{old}", dest=f"old_{old}", metavar=metavar, type=typ, help=argparse.SUPPRESS)
    holes = SPEC_BY_NAME["holes"]
    b.add_argument("--holes", choices=holes.choices, help=holes.text + " Default: opacity.")
    outline = SPEC_BY_NAME["outline"]
    b.add_argument("--outline", choices=outline.choices, help=outline.text + " Default: cells.")
    b.add_argument("--no-uvs", dest="uvs", action="store_const", const=False,
                   help="leave the ground-wide texture coordinates (primvars:st) out of the tiles "
                        "and the rest cover (parameter uvs = false; 8.7 KB a reached 32-face tile)")
    b.add_argument("--collider-purpose", choices=PURPOSE_RULES, default="proxy-if-present",
                   help="which of a model's gprims collide: 'proxy-if-present' (default: its proxy "
                        "geometry when it ships any, else its render geometry) or 'render'; guide "
                        "geometry never collides")
    b.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    b.add_argument("--report", metavar="FILE.json",
                   help="write per-frame figures (faces and volume carved, volume displaced: the "
                        "mass balance; each collider's motion case and cost) as JSON, schema in "
                        "docs/output.md; an existing file is replaced, never IN, OUT or OUT's partial or lock")
    again = b.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue the partial file an interrupted run of this bake left (the "
                            "default whenever its input, parameters and frames match); with none, "
                            "warn and bake from the first frame")
    again.add_argument("--restart", action="store_true",
                       help="discard the partial file an interrupted bake left and bake from the "
                            "first frame (without it, a partial file of another bake is refused, "
                            "exit 2, and kept)")
    split = b.add_mutually_exclusive_group()
    split.add_argument("--region", metavar="K/N", type=_region,
                       help="bake region K of an N-region split of the ground into a region file "
                            "beside OUT: OUT's name with .regionKofN before its extension "
                            "(out.region2of4.usdc for out.usdc), as one task of a farm job (every task computes the same "
                            "split); 'usdlayer merge OUT' then puts the N regions together into "
                            "OUT, identical to a bake of the whole")
    split.add_argument("--workers", metavar="N", type=int,
                       help="run the regions on a local Dask cluster of N worker processes and "
                            "merge them into OUT")
    split.add_argument("--scheduler", metavar="ADDRESS",
                       help="run the regions on the Dask cluster at ADDRESS (tcp://host:8786); its "
                            "workers must see OUT's folder on a shared filesystem")
    b.add_argument("--regions", metavar="N", type=int,
                   help="regions of the split with --workers or --scheduler (default: one a worker "
                        "with --workers, twice this machine's cores with --scheduler)")
    b.add_argument("--edits", metavar="EDITS.usda",
                   help="re-bake OUT (which must exist) with an artist's edits layer over it: the "
                        "layer's samples of tiles' primvars:displayOpacity and the top layer's points "
                        "that differ from OUT's at their frames. Frames before the first edit are "
                        "kept from OUT, each edited frame is the edited state, later frames continue "
                        "from it; the edits layer is never written ('usdlayer edits OUT EDITS' lists "
                        "what it changes). OUT is replaced without --overwrite. A conserve-mode or "
                        "settling bake (sand) computes its frames before the edit again, unwritten")
    b.add_argument("--skip-bad-frames", action="store_true",
                   help="ignore a collider, with a warning, at the frames where its transform, points "
                        "or size are not finite, instead of failing")
    b.add_argument("--writer", choices=("inline", "process"), default="inline",
                   help="who authors and saves the samples: 'inline' (default), the bake's own "
                        "process; 'process', a second Python process beside it, which writes and "
                        "saves one frame while the bake computes the next. The output is the same "
                        "either way. 'process' pays only on a long bake with a free second core: "
                        "it costs about 0.4 s of CPU to start and copies every frame's arrays "
                        "(measured with the second core free: 240 frames of a 256 x 256 x 32 "
                        "ground 1.2x slower, 2,400 frames 6%% faster). A Dask worker, a DCC's "
                        "embedded Python, --edits and --region write in-process whatever this says")
    verb = b.add_mutually_exclusive_group()
    verb.add_argument("-v", "--verbose", action="store_true", help="more detail; tracebacks on failure")
    verb.add_argument("-q", "--quiet", action="count", default=0,
                      help="-q: no progress, only warnings and the final summary line; -qq: "
                           "warnings only")
    b.add_argument("--progress-every", metavar="SECONDS", type=args.seconds, default=LOG_EVERY,
                   help=f"when stderr is not a terminal (a farm's log), one progress line every "
                        f"SECONDS (default {LOG_EVERY:g}): 'usdlayer: progress: frame 120/240 "
                        f"(50%%), 35.2 frames/s, ETA 3.4 s'")
    old = {new: f"{o}" for o, new in RENAMED.items()}
    b.epilog = EPILOG_BAKE + EPILOG_SCHEMA + EPILOG_RENAMED + (
        "\n\nparameters (TOML key [its deprecated spelling], USD attribute: meaning):\n"
    ) + "\n".join(
        f"  {s.name}{f' [{old[s.name]}]' if s.name in old else ''}, {s.usd}:\n      {s.doc}"
        for s in SPECS)


def params_file_source(path: str):
    """The source ``--params FILE`` gives, with a warning for each deprecated key in it."""
    origin = f"parameter file @{path}@"
    values, old = read_params_file(path)
    warn_renamed(old, origin)
    return origin, values


def _renamed_flags(a: argparse.Namespace) -> list:
    """The sources the deprecated flags given give (``--layers 4``), each with a warning
    naming its new flag; refused beside the new flag of the same parameter."""
    out = []
    for old, name in RENAMED.items():
        value = getattr(a, f"old_{old}", None)
        if value is None:
            continue
        flag = SPEC_BY_NAME[name].flag
        if getattr(a, name) is not None:
            raise UsageError(f"{flag} and --{old} are the same parameter ({SPEC_BY_NAME[name].usd}); "
                             f"give {flag} (--{old} is its deprecated spelling)")
        warn_renamed([old], "", flags=True)
        out.append((f"flag --{old}", {name: value}))
    return out


def _region(text: str) -> tuple[int, int]:
    try:
        from ..baking import plan as region_plan

        return region_plan.parse_region(text)
    except UsageError as exc:
        raise argparse.ArgumentTypeError(str(exc).split(": ", 1)[-1]) from None


def run(a: argparse.Namespace) -> int:
    from ..baking import plan as region_plan
    from ..baking.baker import Baker, BakeRequest
    from ..baking.report import check_report_path, write_region_report, write_report
    from ..baking.with_edits import note as rebake_note

    # The stage's own attributes go between the parameter file and the flags;
    # the bake merges them once it has found the ground prim.
    below = [params_file_source(a.params)] if a.params else []
    above = [(f"flag {SPEC_BY_NAME[k].flag}", {k: getattr(a, k)})
             for k in ("preset", *FLAGS, "holes", "outline") if getattr(a, k) is not None]
    if a.uvs is not None:
        above.append(("flag --no-uvs", {"uvs": a.uvs}))
    above += _renamed_flags(a)
    if a.report:
        check_report_path(a.report, input=a.input, output=a.output)
    output = a.output if a.region is None else str(region_plan.region_path(a.output, *a.region))
    request = BakeRequest(a.input, output, ParamSources(below, above), ground=a.ground,
                          colliders=a.collider, frames=a.frames, frames_outside=a.frames_outside,
                          overwrite=a.overwrite,
                          resume=a.resume, restart=a.restart, skip_bad_frames=a.skip_bad_frames,
                          collider_purpose=a.collider_purpose, region=a.region, edits=a.edits,
                          writer=a.writer)
    if a.workers is not None or a.scheduler is not None:
        if a.edits is not None:
            raise UsageError("--edits re-bakes in one process; it does not go with --workers or "
                             "--scheduler")
        return _run_on_dask(a, request)
    if a.regions is not None:
        raise UsageError("--regions goes with --workers or --scheduler (a farm task names its own "
                         "region with --region K/N)")
    if a.region is not None and not a.overwrite and os.path.isfile(output) and \
            _kept_finished_region(a, request, output):
        return 0
    baker = Baker(request)
    a.stops.check()  # a Ctrl-C while the input was read: USD may have swallowed its Interrupted
    a.stops.baker = baker
    a.flush_usd()  # what USD said reading the input, before the progress starts
    console = a.console
    g = baker.grid
    if not a.quiet:
        console.say(f"usdlayer: ground <{baker.scene.ground.path}>: {g.nu} x {g.nv} faces of "
                    f"{g.du:.4g} x {g.dv:.4g}, {count(g.layers, 'layer')} {g.spacing:.4g} apart; colliders: "
                    f"{', '.join(f'<{c.path}>' for c in baker.colliders) or _no_group(a.region)}; frames "
                    f"{baker.frames[0]:g}:{baker.frames[-1]:g}")
    console.start(len(baker.frames))
    try:
        report = baker.run(console)
    finally:
        console.close()
    if baker.stop_requested is not None:  # it came during the last frame: nothing was left to stop
        console.say("usdlayer: the stop came during the last frame: the bake is complete")
    for w in report.warnings:
        if w.startswith("substeps:"):
            console.say(f"usdlayer: warning: collider <{w[9:]}> moved faster than "
                        f"{baker.params.max_substeps} sub-steps cover; its tunnel may have gaps "
                        f"(raise max_substeps)")
    if a.report:
        write_report(a.report, report)
    if a.region is not None:  # for 'usdlayer merge --report'
        write_region_report(baker, report)
    if a.quiet < 2:
        console.say(summary(output, report, baker.frames))
    if report.edits is not None and report.edits.frames and a.quiet < 2:
        console.say(f"usdlayer: note: {rebake_note(report.edits, output)}")
    return 0


def _kept_finished_region(a: argparse.Namespace, request: BakeRequest, output: str) -> bool:
    """A region task whose region file is there already: kept (True) when it is this very
    task's finished bake (a farm's retry of a task that completed), else refused as any
    existing OUT."""
    import dataclasses

    from ..baking.baker import Baker
    from ..baking.output_checks import check_output
    from ..regions.kept import finished_region

    if finished_region(Baker(dataclasses.replace(request, overwrite=True))) is None:
        check_output(output, input=request.input, overwrite=False)  # its "exists" line
        return False  # (gone meanwhile: baked)
    k, n = a.region
    if a.quiet < 2:
        a.console.say(f"usdlayer: region {k}/{n} is baked already: @{output}@ holds it, from the same "
                      f"input, parameters and split, so it is kept (pass --overwrite to bake it again)")
    return True


def _run_on_dask(a: argparse.Namespace, request: BakeRequest) -> int:
    from ..regions import dask as farm

    if a.workers is not None and a.workers < 1:
        raise UsageError(f"--workers {a.workers}: give at least 1")
    n = a.regions if a.regions is not None else farm.default_regions(a.workers)
    if n < 1:
        raise UsageError(f"--regions {n}: give at least 1")
    say = a.console.say if not a.quiet else (lambda line: None)
    t0 = time.perf_counter()
    seconds: dict = {}
    a.stops.check()
    stop = a.stops.baker = farm.StopRequest()  # a first SIGINT or SIGTERM: every region checkpoints
    # A local cluster's workers: forks of a server that imports the bake's modules now, while
    # the client reads and plans (.workers), rather than fresh processes that each import them.
    forking = forked_workers(farm.WORKER_ENV, a.stops.ignored) if a.scheduler is None else contextlib.nullcontext()
    try:
        with forking:
            done = farm.bake_on_dask(request, n, workers=a.workers, scheduler=a.scheduler, say=say,
                                     report=a.report, seconds=seconds, starting=a.stops.ignored, stop=stop)
    except Interrupted as exc:  # (the region tasks stop with their workers; what they saved stays)
        if not getattr(exc, "regions_began", False):
            raise Interrupted(f"{exc}, before any region began: this run baked nothing (what earlier runs "
                              f"left beside @{a.output}@ stays)", signum=exc.signum) from None
        raise Interrupted(f"{exc}; what the region tasks saved beside @{a.output}@ is kept (the regions "
                          f"finished, the others' checkpoints): the same command again keeps the finished "
                          f"regions and continues the others", signum=exc.signum) from None
    if a.quiet < 2:
        carved = sum(d["carved_faces"] for d in done)
        a.console.say(f"usdlayer: wrote @{a.output}@ from {count(n, 'region')} on Dask: "
                      f"{count(carved, 'face')} carved, {time.perf_counter() - t0:.1f} s (cluster {seconds['cluster']:.1f} s, "
                      f"regions {seconds['regions']:.1f} s, merge {seconds['merge']:.1f} s)")
    if a.verbose and not a.quiet:  # every step's time, for benchmarks/bench_workers.py
        steps = {"total": time.perf_counter() - t0, **{k: v for k, v in seconds.items() if k != "steps"},
                 **seconds.get("steps", {})}
        a.console.say("usdlayer: steps, s: " + ", ".join(
            f"{name}{'.' + sub if sub else ''} {v:.3f}" for name, got in steps.items()
            for sub, v in (got.items() if isinstance(got, dict) else [("", got)])))
    return 0


def _no_group(region) -> str:
    k, n = region or (1, 1)
    return (f"none (region {k} of {n} holds no collider group: it merges to nothing; colliders that "
            f"meet bake in one region, so a split pays off for crowds)")


def summary(output: str, report: BakeReport, frames: list[float]) -> str:
    """The line a bake ends with: what it wrote, carved and displaced, and where the time went."""
    s = report.seconds
    total = sum(v for k, v in s.items() if k != "skinning")  # skinning is part of posing
    _, volume = unit_names(report.meters_per_unit)
    n = len(report.frames)
    carved = f"{count(report.carved_faces, 'face')} carved, volume carved {report.carved_volume:.4g} {volume}"
    refilled, settled = report.frames.refilled_volume, report.frames.settled_volume
    if refilled or settled:  # matter that moved back (refill, settling)
        carved += f", refilled {refilled:.4g} {volume}, settled {settled:.4g} {volume}"
    if report.frames.accumulated_volume:  # fresh matter (accumulationRate)
        carved += f", fresh matter {report.frames.accumulated_volume:.4g} {volume} (holes filled, less rims settled)"
    whole = (f"{count(report.samples_written, 'sample')}, volume displaced {report.displaced_volume:.4g} "
             f"{volume}")
    if report.edits is not None:  # a re-bake: what it kept, and what it baked again
        first = min(report.edits.frames) if report.edits.frames else None
        kept = frames.index(first) if first is not None else len(frames)
        again = report.resumed_at > kept + 1  # it continued a stopped run of this re-bake
        what = (f"re-baked with the edits of @{report.edits.path}@ at "
                f"{_frames(len(report.edits.frames))}, {_frames(kept)} kept from OUT, the edited frame "
                f"{first:g} written and "
                + (f"the stopped re-bake continued after frame {frames[report.resumed_at - 1]:g}, "
                   f"{_frames(n)} this run" if again else f"{_frames(n)} after it baked again")
                + f", {carved} in them; in all the bake, {whole}") if report.edits.frames else \
            f"the edits layer @{report.edits.path}@ changes nothing: OUT is as it was"
    elif report.resumed_at:  # what this run baked, and what the whole bake holds
        what = (f"resumed at frame {frames[report.resumed_at]:g}, {_frames(n)} this run, {carved} in "
                f"them; in all the bake, {whole}")
    else:
        what = f"{_frames(n)}, {carved}, {whole}"
    skin = f" of which skinning {s['skinning']:.2f} s" if s.get("skinning") else ""
    return (f"usdlayer: wrote @{output}@: {what}, "
            f"{1000 * total / max(1, n):.1f} ms/frame (posing {s['posing']:.2f} s{skin}, "
            f"collision {s['collision']:.2f} s, rules {s['rules']:.2f} s, writing {s['writing']:.2f} s)")


def _frames(n: int) -> str:
    return count(n, "frame")
