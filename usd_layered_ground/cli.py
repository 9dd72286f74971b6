"""``usdlayer``: bake, inspect, compare, validate and preview layered grounds.

Exit codes: 0 success, 1 the work failed, 2 usage error. Progress and
messages go to stderr, data to stdout.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import traceback
import warnings

from . import __version__
from .errors import Interrupted, LayeredGroundError
from .params import SPECS, load_params_file, preset_names

log = logging.getLogger("usdlayer")

EPILOG_BAKE = """\
examples:
  usdlayer bake samples/ball_drop.usda out.usdc
  usdlayer bake shot.usda out.usdc --ground /World/Mud --collider /World/Ball --frames 1:120
  usdlayer bake shot.usda out.usdc --preset snow --layers 24 --spacing 1cm --cell 1cm

Without --ground, the one static mesh lying flat across the up axis is the
ground. Without --collider, every gprim that moves, or that reaches into the
layer volume, collides. Lengths take stage units or a unit suffix (2cm, 0.5m).
The output sublayers the input; the input is never modified. OUT is written
beside itself as OUT's stem + '.partial' and moved into place when complete.

Faults: SIGINT or SIGTERM stops the bake after the current frame and keeps
the partial file (exit 130 or 143; a second signal stops at once). After a
stop, a crash or a kill, the same command with --resume continues from the
last saved frame (every save_every frames, or sooner once save_mib MiB are
unsaved) and gives the same OUT as a bake that was never interrupted. While
it runs, a bake holds OUT's name + '.lock' beside OUT; a second bake to the
same OUT refuses.

Frames before 0: write --frames=-5:30 (with '='), or the shell's option
parser takes -5:30 for a flag.
"""


def _frames(text: str) -> tuple[float, float]:
    try:
        a, b = text.split(":")
        return float(a), float(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected A:B, for example 1:120") from None


def _tolerance(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number >= 0, for example 1e-6")
    return v


def _count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number >= 0")
    return v


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2
        self.exit(2, f"usdlayer: error: {message} (see {self.prog} --help)\n")


EPILOG_SCHEMA = """
The stage can carry the parameters: without --ground, the prim carrying
LayeredGroundAPI is the ground; without --collider, a gprim whose
layeredGround:enabled (LayeredGroundColliderAPI) is true collides even where
detection would miss it, and one whose value is false is left out.
Parameters come from, weakest first: the defaults, the preset, the --params
file, the layeredGround:* attributes authored on the input's ground prim
(usdlayer init writes them all), and the flags.
"""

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
"""


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="usdlayer", description=(
        "Bake footprints, trails and tunnels into a layered ground, as time-sampled USD."),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"usdlayer {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    b = sub.add_parser("bake", help="bake a layered ground from an animated collider",
                       description="Read an animated collider from IN, carve and deform a stack of "
                                   "ground layers at every timecode, and write them to OUT as "
                                   "time-sampled UsdGeom.Mesh tiles.",
                       epilog=EPILOG_BAKE, formatter_class=argparse.RawDescriptionHelpFormatter)
    b.add_argument("input", metavar="IN", help="input stage (.usda, .usdc, .usd)")
    b.add_argument("output", metavar="OUT", help="output stage; its extension picks the format "
                                                  "(.usdc or .usd: crate, .usda: text)")
    b.add_argument("--ground", metavar="PRIM", help="path of the ground mesh, e.g. /World/Ground")
    b.add_argument("--collider", metavar="PRIM", action="append",
                   help="path of a collider gprim (Sphere, Cube, Capsule, Cylinder, Mesh); repeatable")
    b.add_argument("--frames", metavar="A:B", type=_frames,
                   help="timecodes to bake, both ends included (default: the stage's start:end)")
    b.add_argument("--preset", metavar="NAME", help=f"material preset: {', '.join(preset_names())} "
                                                    f"(default mud, the thesis's values)")
    b.add_argument("--params", metavar="FILE.toml", help="parameter file; keys as in the table below")
    flags = {"layers": ("N", int), "spacing": ("S", str), "cell": ("SIZE", str), "tile": ("N", int)}
    for name, (metavar, typ) in flags.items():
        spec = next(s for s in SPECS if s.name == name)
        b.add_argument(f"--{name}", metavar=metavar, type=typ, help=spec.doc)
    b.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    b.add_argument("--report", metavar="FILE.json",
                   help="write per-frame figures: faces carved, volume carved and displaced "
                        "(the mass balance), motion case per collider")
    b.add_argument("--resume", action="store_true",
                   help="continue an interrupted bake from the last frame its partial file saved; "
                        "IN and every parameter must be those of the interrupted bake (with no "
                        "partial file, bake from the first frame)")
    b.add_argument("--skip-bad-frames", action="store_true",
                   help="ignore a collider, with a warning, at the frames where its transform, points "
                        "or size are not finite, instead of failing")
    verb = b.add_mutually_exclusive_group()
    verb.add_argument("-v", "--verbose", action="store_true", help="more detail; tracebacks on failure")
    verb.add_argument("-q", "--quiet", action="store_true", help="no progress bar, warnings only")
    b.epilog = EPILOG_BAKE + EPILOG_SCHEMA + "\nparameters (TOML key, USD attribute: meaning):\n" + "\n".join(
        f"  {s.name}, {s.usd}:\n      {s.doc}" for s in SPECS)

    n = sub.add_parser("init", help="write a stage whose ground carries every parameter",
                       description="Write OUT, a stage that sublayers IN and applies the "
                                   "LayeredGroundAPI schema, with every parameter authored, to the "
                                   "ground prim, and LayeredGroundColliderAPI to the colliders a "
                                   "bake would detect.",
                       epilog=EPILOG_INIT, formatter_class=argparse.RawDescriptionHelpFormatter)
    n.add_argument("input", metavar="IN", help="input stage (.usda, .usdc, .usd)")
    n.add_argument("output", metavar="OUT", help="stage to write (.usda for editing by hand)")
    n.add_argument("--ground", metavar="PRIM", help="path of the ground mesh, e.g. /World/Ground "
                                                    "(default: found as bake finds it)")
    n.add_argument("--preset", metavar="NAME", help=f"material preset whose values are authored: "
                                                    f"{', '.join(preset_names())} (default mud)")
    n.add_argument("--params", metavar="FILE.toml", help="parameter file whose values are authored "
                                                         "(over the preset's, as in bake)")
    n.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")

    d = sub.add_parser("diff", help="compare two bakes sample by sample",
                       description="Compare two bakes attribute by attribute and time sample by "
                                   "time sample. Exit 0 when equal within tolerance, 1 when they "
                                   "differ, 2 on error.")
    d.add_argument("-v", "--verbose", action="store_true", help="tracebacks on failure")
    d.add_argument("a", metavar="A")
    d.add_argument("b", metavar="B")
    d.add_argument("--rtol", type=_tolerance, default=1e-6, help="relative tolerance (default 1e-6)")
    d.add_argument("--atol", type=_tolerance, default=1e-6, help="absolute tolerance (default 1e-6)")
    d.add_argument("--max", type=_count, default=10, help="differences to print (default 10)")

    v = sub.add_parser("validate", help="check a bake against the output contract",
                       description="Run the project's validators (primvar lengths, hole indices, "
                                   "extents, unit normals, opacity range, first-frame samples) with "
                                   "USD's built-in validators. Exit 0 valid, 1 problems, 2 error.")
    v.add_argument("-v", "--verbose", action="store_true", help="tracebacks on failure")
    v.add_argument("baked", metavar="BAKED")

    i = sub.add_parser("info", help="summarize a bake",
                       description="Print layers, tiles, frames, faces carved per frame and file size.")
    i.add_argument("-v", "--verbose", action="store_true", help="tracebacks on failure")
    i.add_argument("baked", metavar="BAKED")

    pv = sub.add_parser("preview", help="render a slice or a top view of a bake to an image",
                        description="Write an image of a baked frame with OpenImageIO: a cross-"
                                    "section through every layer (--slice) or a top-down height "
                                    "map with holes marked (--top).")
    pv.add_argument("-v", "--verbose", action="store_true", help="tracebacks on failure")
    pv.add_argument("baked", metavar="BAKED")
    pv.add_argument("--frame", type=float, required=True, metavar="F", help="the timecode to draw")
    g = pv.add_mutually_exclusive_group(required=True)
    g.add_argument("--slice", metavar="AXIS=VALUE",
                   help="vertical section at a stage-axis coordinate, e.g. x=0.5 (stage units)")
    g.add_argument("--top", action="store_true",
                   help="top-down height map: dark low, light high, holes red, tunnels under an intact "
                        "top blue")
    pv.add_argument("-o", "--output", required=True, metavar="IMAGE", help="image file (.png, .exr, ...); an existing one is replaced")
    pv.add_argument("--width", type=int, default=800, help="image width in pixels (default 800)")
    return p


class _Progress:
    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.bar = None

    def start(self, total: int) -> None:
        """Show the bar at once: a large ground spends seconds defining its
        rest tiles before the first frame is done."""
        if self.quiet or self.bar is not None:
            return
        from tqdm import tqdm

        self.bar = tqdm(total=total, unit="frame", file=sys.stderr, desc="baking",
                        dynamic_ncols=True, leave=True)

    def __call__(self, done: int, total: int, t: float) -> None:
        if self.quiet:
            return
        self.start(total)
        self.bar.set_postfix_str(f"t={t:g}", refresh=False)
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class _StopSignals:
    """SIGINT and SIGTERM during a bake: the first asks it to stop after the
    current frame (saving a checkpoint), a second one stops it at once. Before
    and after the frame loop, a signal stops the command at once."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.baker = None
        self._old = {}

    def __enter__(self):
        try:
            self._old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        except ValueError:  # not the main thread: leave signals alone
            self._old = {}
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        self.baker = None
        return False

    def _handle(self, signum, frame):
        baker = self.baker
        if baker is not None and baker.running and baker.stop_requested is None:
            baker.request_stop(signum)
            return
        raise Interrupted(f"stopped by {signal.Signals(signum).name}", signum=signum)


_STOPS = _StopSignals()


def _cmd_bake(args: argparse.Namespace) -> int:
    from .bake import Baker, BakeRequest

    from .params import ParamSources

    # The stage's own attributes go between the parameter file and the flags;
    # the Baker merges them once it has found the ground prim.
    below = []
    if args.params:
        below.append((f"parameter file @{args.params}@", load_params_file(args.params)))
    flags = {k: getattr(args, k) for k in ("preset", "layers", "spacing", "cell", "tile")}
    above = [(f"flag --{k}", {k: v}) for k, v in flags.items() if v is not None]
    params = ParamSources(below, above)
    request = BakeRequest(args.input, args.output, params, ground=args.ground,
                          colliders=args.collider, frames=args.frames, overwrite=args.overwrite)
    baker = Baker(request)
    request.resume, request.skip_bad_frames = args.resume, args.skip_bad_frames
    _STOPS.baker = baker
    g = baker.grid
    if not args.quiet:
        print(f"usdlayer: ground <{baker.scene.ground.path}>: {g.nu} x {g.nv} faces of "
              f"{g.du:.4g} x {g.dv:.4g}, {g.layers} layers {g.spacing:.4g} apart; colliders: "
              f"{', '.join(f'<{c.path}>' for c in baker.colliders)}; frames "
              f"{baker.frames[0]:g}:{baker.frames[-1]:g}", file=sys.stderr)
    progress = _Progress(args.quiet)
    progress.start(len(baker.frames))
    try:
        report = baker.run(progress)
    finally:
        progress.close()
    for w in report.warnings:
        if w.startswith("substeps:"):
            print(f"usdlayer: warning: collider <{w[9:]}> moved faster than "
                  f"{baker.params.max_substeps} sub-steps cover; its tunnel may have gaps "
                  f"(raise max_substeps)", file=sys.stderr)
    if args.report:
        _write_report(args.report, report)
    if not args.quiet:
        s = report.seconds
        total = sum(s.values())
        resumed = f" (resumed at frame {baker.frames[report.resumed_at]:g})" if report.resumed_at else ""
        print(f"usdlayer: wrote @{args.output}@{resumed}: {len(report.frames)} frames, "
              f"{report.carved_faces} faces carved, {report.samples_written} samples, "
              f"volume carved {report.carved_volume:.4g}, displaced {report.displaced_volume:.4g} "
              f"(stage units^3), "
              f"{1000 * total / max(1, len(report.frames)):.1f} ms/frame (collision "
              f"{s['collision']:.2f} s, rules {s['rules']:.2f} s, writing {s['writing']:.2f} s)",
              file=sys.stderr)
    return 0


def _write_report(path: str, report) -> None:
    """Write the JSON report, streaming the frames: a long bake's list is never built in RAM."""
    import json
    import os

    head = {
        "output": report.output, "colliders": report.colliders,
        "grid": {"nu": report.grid.nu, "nv": report.grid.nv, "du": report.grid.du,
                 "dv": report.grid.dv, "layers": report.grid.layers, "spacing": report.grid.spacing},
        "carved_volume": report.carved_volume, "displaced_volume": report.displaced_volume,
        "seconds": report.seconds, "samples_written": report.samples_written,
    }
    tmp = f"{path}.tmp"
    with open(tmp, "w") as fh:
        fh.write(json.dumps(head, indent=1)[:-2] + ',\n "frames": [')
        for n, f in enumerate(report.frames):
            fh.write(("," if n else "") + "\n  " + json.dumps(
                {"time": f.time, "carved_faces": f.carved, "carved_volume": f.carved_volume,
                 "displaced_volume": f.displaced_volume, "cases": f.cases,
                 "substeps": {k: len(v) for k, v in f.samples.items()}}))
        fh.write("\n ]\n}\n")
    os.replace(tmp, path)


def _cmd_diff(args: argparse.Namespace) -> int:
    from .diff import diff_files
    from .errors import InputError

    try:
        diffs = diff_files(args.a, args.b, rtol=args.rtol, atol=args.atol, limit=args.max)
    except InputError as exc:  # exit 2: neither "same" nor "different"
        print(f"usdlayer: error: {exc}", file=sys.stderr)
        return 2
    for line in diffs.lines:
        print(line)
    if diffs.count:
        more = diffs.count - len(diffs.lines)
        print(f"{diffs.count} difference(s)" + (f" ({more} not shown)" if more > 0 else ""))
        return 1
    print(f"usdlayer: @{args.a}@ and @{args.b}@ match (rtol {args.rtol:g}, atol {args.atol:g})",
          file=sys.stderr)
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from .errors import InputError
    from .validate import validate_file

    try:
        problems = validate_file(args.baked)
    except InputError as exc:  # exit 2: could not validate at all
        print(f"usdlayer: error: {exc}", file=sys.stderr)
        return 2
    for p in problems:
        print(p)
    if problems:
        print(f"{len(problems)} problem(s) in @{args.baked}@")
        return 1
    print(f"@{args.baked}@ is valid")
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from .info import info_text

    print(info_text(args.baked))
    return 0


def _cmd_preview(args: argparse.Namespace) -> int:
    from .preview import preview

    preview(args.baked, frame=args.frame, slice_spec=args.slice, top=args.top,
            output=args.output, width=args.width)
    print(f"usdlayer: wrote @{args.output}@", file=sys.stderr)
    return 0


def _cmd_init(args: argparse.Namespace) -> int:
    from .init import init_stage
    from .params import ParamSources

    below = [(f"parameter file @{args.params}@", load_params_file(args.params))] if args.params else []
    above = [("flag --preset", {"preset": args.preset})] if args.preset else []
    result = init_stage(args.input, args.output, ParamSources(below, above), ground=args.ground,
                        overwrite=args.overwrite)
    colliders = ", ".join(f"<{c}>" for c in result.colliders) or "none"
    print(f"usdlayer: wrote @{args.output}@: LayeredGroundAPI on <{result.ground}> (preset "
          f"{result.params.preset}); LayeredGroundColliderAPI on {colliders}", file=sys.stderr)
    return 0


COMMANDS = {"bake": _cmd_bake, "diff": _cmd_diff, "validate": _cmd_validate, "info": _cmd_info,
            "preview": _cmd_preview, "init": _cmd_init}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    verbose = getattr(args, "verbose", False)
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING,
                        format="usdlayer: %(message)s")

    def show_warning(message, category, filename, lineno, file=None, line=None):
        print(f"usdlayer: warning: {message}", file=sys.stderr)

    warnings.showwarning = show_warning
    try:
        if args.command == "bake":
            with _STOPS:
                return COMMANDS[args.command](args)
        return COMMANDS[args.command](args)
    except Interrupted as exc:
        print(f"usdlayer: {exc}", file=sys.stderr)
        return exc.exit_code
    except LayeredGroundError as exc:
        if verbose:
            traceback.print_exc()
        print(f"usdlayer: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("usdlayer: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        if verbose:
            traceback.print_exc()
        print(f"usdlayer: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return 1
    except Exception as exc:  # a bug: say so in one line, full detail with -v
        if verbose:
            traceback.print_exc()
        print(f"usdlayer: internal error: {type(exc).__name__}: {exc} (run with -v for the traceback)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
