"""The peer: Blender's Dynamic Paint against our bake, on W1's grid and path.

    python benchmarks/bench_blender.py [--frames 240] [--repeat 3] [--before DIR] [--smoke] [--results DIR]

Blender runs from PyPI's ``bpy==5.0.1`` (Python 3.11), which this script
installs into ``benchmarks/.venv-blender`` (or ``$USDLAYER_BPY_VENV``, as the
tests find it; ``$USDLAYER_BPY_WHEEL`` may name a local wheel) the first time,
unless ``--smoke``: a 32 x 32-face grid over 8 frames, once, with the bpy
already there (none is installed). Its canvas is a
256 x 256-face grid with a Dynamic Paint *Displace* surface in vertex format,
and its brush a sphere of W1's radius on W1's path. The .blend is saved
before baking, or the point cache stays empty. Our bake runs the same grid
and path with 1 layer and with 32, in the same run.

Compared symmetrically, both ways:

- *in memory*: Blender's point-cache bake (its cache held in memory) against
  our frame loop (posing, collision, rules and the samples authored into the
  in-memory Sdf layer), the saves of the partial file (``Author.save``) and the
  waits for their commits (``Author.sync``) left out, and its final move;
- *on disk*: Blender's bake plus the save of the .blend that then holds the
  cache, against our whole ``bake()`` (reading the input, the layout, every
  frame, the saves and the final move).

Each side's scene set-up (Blender's grid, modifiers and keys; our input
stage) is left out of both. Targets (:data:`TARGETS`), 32 layers in memory: CPU time
within 1.2x Blender's, wall time within 2x; the on-disk rows are reported. Writes
``benchmarks/results/blender.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import workloads  # noqa: E402

VENV = Path(os.environ.get("USDLAYER_BPY_VENV") or HERE / ".venv-blender")
BPY = "bpy==5.0.1"
SIZE = 256  #: faces a side: W1's grid
#: ours / Blender bounds, 32 layers, outputs in memory (our frame loop against Blender's bake):
#: CPU time within 1.2x, wall time within 2x (Blender spends about 2 cores' time a frame)
TARGETS = {"in_memory_cpu": 1.2, "in_memory": 2.0}

BLENDER_JOB = textwrap.dedent("""
    import json, sys, time
    import bpy
    size, frames, radius, keys, blend = json.loads(sys.argv[-1])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, frames
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=size + 1, y_subdivisions=size + 1, size=size * 0.01)
    canvas = bpy.context.active_object
    mod = canvas.modifiers.new("paint", "DYNAMIC_PAINT")
    mod.ui_type = "CANVAS"
    with bpy.context.temp_override(object=canvas, active_object=canvas):
        bpy.ops.dpaint.type_toggle(type="CANVAS")
    surface = mod.canvas_settings.canvas_surfaces[0]
    surface.surface_format = "VERTEX"
    surface.surface_type = "DISPLACE"
    surface.frame_start, surface.frame_end = 1, frames
    bpy.ops.mesh.primitive_uv_sphere_add(radius=radius)
    brush = bpy.context.active_object
    bmod = brush.modifiers.new("paint", "DYNAMIC_PAINT")
    bmod.ui_type = "BRUSH"
    with bpy.context.temp_override(object=brush, active_object=brush):
        bpy.ops.dpaint.type_toggle(type="BRUSH")
    for t, (x, y, h) in keys:
        brush.location = (x, y, h)
        brush.keyframe_insert("location", frame=t)
    for fc in brush.animation_data.action.fcurves if hasattr(brush.animation_data.action, "fcurves") else []:
        for kp in fc.keyframe_points:
            kp.interpolation = "LINEAR"
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    cache = surface.point_cache
    t0, c0 = time.perf_counter(), time.process_time()
    with bpy.context.temp_override(scene=scene, point_cache=cache, object=canvas, active_object=canvas):
        bpy.ops.ptcache.bake(bake=True)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    bpy.ops.wm.save_mainfile(filepath=blend)  # the baked cache goes into the .blend
    save, save_cpu = time.perf_counter() - t0, time.process_time() - c0
    print("RESULT " + json.dumps({"wall_s": wall, "save_s": save, "cpu_s": cpu, "save_cpu_s": save_cpu,
                                  "frames": frames, "baked": bool(cache.is_baked)}))
""")


def bpy_python() -> Path | None:
    """The python of the bpy venv (:data:`VENV`) when it imports bpy, else None."""
    py = VENV / "bin" / "python"
    if py.exists() and subprocess.run([str(py), "-c", "import bpy"], capture_output=True).returncode == 0:
        return py
    return None


def ensure_bpy(install: bool = True) -> Path:
    """The venv python that imports bpy 5.0.1; unless there, with ``install`` it is installed
    (about 1 GB, once), else this exits saying so."""
    py = bpy_python()
    if py is not None:
        return py
    if not install:
        raise SystemExit(f"no bpy in {VENV}: run a Blender benchmark once without --smoke to install "
                         f"{BPY} there, or name a venv that has it in USDLAYER_BPY_VENV")
    base = sys.executable if sys.version_info[:2] == (3, 11) else shutil.which("python3.11")
    if base is None:
        raise SystemExit(f"{BPY} needs Python 3.11, and there is none here")
    py = VENV / "bin" / "python"
    if not py.exists():
        subprocess.run([base, "-m", "venv", str(VENV)], check=True)
    wheel = os.environ.get("USDLAYER_BPY_WHEEL") or BPY
    print(f"installing {wheel} into {VENV} (once, about 1 GB) ...", flush=True)
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", wheel], check=True)
    return py


def run_blender(py: Path, frames: int, workdir: Path, size: int = SIZE) -> dict:
    keys = workloads.tunnel_path(256 * workloads.CELL / 2, frames)
    job = workdir / "job.py"
    job.write_text(BLENDER_JOB)
    arg = json.dumps([size, frames, workloads.RADIUS, keys, str(workdir / "canvas.blend")])
    res = subprocess.run([str(py), str(job), arg], capture_output=True, text=True)
    line = next((ln for ln in res.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        raise RuntimeError(f"Blender failed: {(res.stderr or res.stdout).strip()[-2000:]}")
    return json.loads(line[7:])


#: Our bake, timed around bake(), and its frame loop: from the first frame's posing to the
#: final save, less the checkpoint saves of the partial file in between (wall and CPU). The
#: inline writer's author saves (``Author.save``: the journal, the crate save) and waits for
#: a save's commit (``Author.sync``; the commit's fsync runs in a thread of its own meanwhile)
#: in the bake's thread: both count as saves, a sync inside a save once.
OURS = """
import json, sys, time, warnings
warnings.simplefilter("ignore")
from usd_layered_ground.baking.baker import BakeRequest, Baker, bake
from usd_layered_ground.params import ParamSources
from usd_layered_ground.output import authoring, writer
inp, out, layers = sys.argv[1], sys.argv[2], int(sys.argv[3])
clock = lambda: (time.perf_counter(), time.process_time())
marks = {"saves": [0.0, 0.0]}
depth = [0]
def saves(f):
    def g(*a, **k):
        depth[0] += 1
        t0 = clock()
        try:
            return f(*a, **k)
        finally:
            t1 = clock()
            depth[0] -= 1
            if not depth[0]:
                marks["saves"] = [marks["saves"][i] + t1[i] - t0[i] for i in (0, 1)]
    return g
def mark(name, f):
    def g(*a, **k):
        marks.setdefault(name, (clock(), list(marks["saves"])))
        return f(*a, **k)
    return g
authoring.Author.save = saves(authoring.Author.save)
authoring.Author.sync = saves(authoring.Author.sync)
writer.Writer.finish = mark("finish", writer.Writer.finish)
Baker._pose_all = mark("first", Baker._pose_all)
p = ParamSources(above=[("benchmark", {"preset": "mud", "cell_size": 0.01, "layer_spacing": 0.01, "layer_count": layers})])
t0 = clock()
report = bake(BakeRequest(inp, out, p, stage_params=False, overwrite=True, writer="inline"))
t1 = clock()
(f0, s0), (f1, s1) = marks["first"], marks["finish"]
loop = [f1[i] - f0[i] - (s1[i] - s0[i]) for i in (0, 1)]
print(json.dumps({"wall_s": t1[0] - t0[0], "cpu_s": t1[1] - t0[1], "loop_s": loop[0], "loop_cpu_s": loop[1],
                  "saves_s": marks["saves"][0], "frames": len(report.frames)}))
"""


def run_ours(inp: Path, out: Path, layers: int, code: Path = HERE.parent) -> dict:
    """Our bake with ``layers`` layers by the code of checkout ``code`` (default: this one)."""
    if out.exists():
        out.unlink()  # replacing an earlier output would time its unlink too
    res = subprocess.run([sys.executable, "-c", OURS, str(inp), str(out), str(layers)], capture_output=True,
                         text=True, env=dict(os.environ, PYTHONPATH=str(code)))
    if res.returncode:
        raise RuntimeError(f"our bake failed: {res.stderr.strip()[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--repeat", type=int, default=3, help="interleaved rounds (default 3)")
    ap.add_argument("--before", type=Path, help="a checkout of the code before: its 32-layer bake too, "
                                                "in the same rounds (a column of its own)")
    args = workloads.parse(ap, argv)
    size, frames = (32, 8) if args.smoke else (SIZE, args.frames)
    repeat = workloads.rounds(args, "repeat")
    py = ensure_bpy(install=not args.smoke)
    runs: dict[str, list[dict]] = {"blender": [], "1": [], "32": []}
    ours = ["1", "32"] + (["before"] if args.before else [])
    if args.before:
        runs["before"] = []
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        inp = d / "w1.usdc"
        workloads.make_w1(inp, size=size, frames=frames)
        # Interleaved rounds, medians compared: this machine's speed drifts over
        # tens of seconds, and each round sees every contender at about the same speed.
        for _ in range(repeat):
            blender = run_blender(py, frames, d, size)
            if not blender["baked"]:
                raise RuntimeError("Blender's point cache stayed empty")
            runs["blender"].append(blender)
            for n in (1, 32):
                runs[str(n)].append(run_ours(inp, d / f"o{n}.usdc", n))
            if args.before:
                runs["before"].append(run_ours(inp, d / "before.usdc", 32, args.before.resolve()))

    def med(who: str, *keys: str) -> float:  # ms/frame
        return 1000 * statistics.median(sum(r[k] for k in keys) for r in runs[who]) / frames

    out = {"size": size, "frames": frames, "repeat": repeat, "smoke": args.smoke, "runs": runs}
    ways = {"in_memory": (("wall_s",), ("loop_s",)), "on_disk": (("wall_s", "save_s"), ("wall_s",)),
            "in_memory_cpu": (("cpu_s",), ("loop_cpu_s",)), "on_disk_cpu": (("cpu_s", "save_cpu_s"), ("cpu_s",))}
    for way, (theirs, mine) in ways.items():
        b = med("blender", *theirs)
        out[f"blender_{way}_ms_per_frame"] = b
        for n in ours:
            m = med(n, *mine)
            name = f"ours_{n}_layers" if n != "before" else "before_32_layers"
            out.setdefault(name, {})[f"{way}_ms_per_frame"] = m
            out[name][f"{way}_over_blender"] = m / b
    print(f"Blender Dynamic Paint ({size} x {size} faces, vertex displace, {frames} frames) against ours, "
          f"medians of {repeat} interleaved rounds, ms/frame (ratio ours / Blender):")
    names = [f"ours_{n}_layers" if n != "before" else "before_32_layers" for n in ours]
    print(f"  {'':44} {'Blender':>8} {'1 layer':>15} {'32 layers':>15}" + (f" {'32, before':>15}" if args.before else ""))
    labels = {"in_memory": "in memory: bake / our frame loop", "on_disk": "on disk: bake + save / our bake()",
              "in_memory_cpu": "in memory, CPU time", "on_disk_cpu": "on disk, CPU time"}
    for way, label in labels.items():
        row = [f"{out[n][f'{way}_ms_per_frame']:6.2f} ({out[n][f'{way}_over_blender']:.2f})" for n in names]
        print(f"  {label:44} {out[f'blender_{way}_ms_per_frame']:8.2f}" + "".join(f" {x:>15}" for x in row))
    for way, bound in TARGETS.items():
        r = out["ours_32_layers"][f"{way}_over_blender"]
        out.setdefault("targets", {})[way] = {"bound": bound, "met": r <= bound}
        print(f"target (32 layers, {labels[way]}): ours / Blender = {r:.2f} <= {bound}: "
              f"{'met' if r <= bound else 'MISSED'}")
    print("(on disk: reported, no target)")
    workloads.write_result("blender.json", out, workloads.results_dir(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
