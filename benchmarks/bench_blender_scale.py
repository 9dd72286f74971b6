"""A large bake in Blender: import time, peak memory and scrub time per frame. Run on purpose.

    python benchmarks/bench_blender_scale.py [--size 500] [--frames 240] [--tiles 32] [--modes plain,tiles-full,merged,merged-full]
                                             [--smoke] [--results DIR]

Bakes W1's path on a size x size-face, 32-layer ground (1 cm faces; ``--layers``) at each
tile size, then, for each bake and each import mode, in a fresh headless bpy
5.0.1 process (``benchmarks/.venv-blender``, as ``bench_blender.py`` installs
it): the import's wall time, the process's peak resident memory, and the mean
wall time of ``scene.frame_set(f)`` + ``evaluated_depsgraph_get()`` over 24
consecutive frames in the middle of the shot (the scrub). Modes:

* ``plain``: ``bpy.ops.wm.usd_import`` as a user runs it (default options);
* ``tiles``: ``import_bake(..., layout="tiles")`` of usd_layered_ground/dcc/blender.py:
  every tile an object, as Blender's own import, named and sorted;
* ``merged``: ``import_bake`` as it defaults: only the tiles that change are
  imported, as animated meshes, each layer's other tiles are one static mesh,
  and the cache modifiers read only what changes (``lean``);
* ``tiles-full``, ``merged-full``: the same with ``lean=False`` (the cache
  modifiers read everything, as Blender alone sets them).

There is no GPU here: this measures bpy's evaluation, not a viewport's drawing.
``--smoke``: a 32 x 32-face, 12-layer ground (its deepest layers reached) in 16-face tiles over 8 frames, a
scrub of 4, two modes (``tiles-full``, ``merged``), with the bpy already there. Writes ``benchmarks/results/blender_scale.json`` (``blender_scale_HOLES.json`` for ``--holes``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
import workloads  # noqa: E402
from bench_blender import ensure_bpy  # noqa: E402

ADDON = ROOT / "usd_layered_ground" / "dcc" / "blender.py"

JOB = textwrap.dedent("""
    import importlib.util, json, resource, sys, time
    import bpy
    addon_path, bake, mode, f0, n = json.loads(sys.argv[-1])
    spec = importlib.util.spec_from_file_location("usdlayer_blender", addon_path)
    addon = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(addon)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    t0 = time.perf_counter()
    if mode == "plain":
        bpy.ops.wm.usd_import(filepath=bake)
        summary = {}
    else:
        summary = addon.import_bake(bake, layout=mode.split("-")[0], lean=not mode.endswith("-full"))
    t_import = time.perf_counter() - t0
    scene.frame_set(f0 - 1)
    bpy.context.evaluated_depsgraph_get()
    walls = []
    for f in range(f0, f0 + n):
        t = time.perf_counter()
        scene.frame_set(f)
        bpy.context.evaluated_depsgraph_get()
        walls.append(time.perf_counter() - t)
    objs = [o for o in bpy.data.objects if o.type == "MESH"]
    animated = sum(1 for o in objs if any(m.type == "MESH_SEQUENCE_CACHE" for m in o.modifiers))
    print("RESULT " + json.dumps({
        "import_s": t_import, "scrub_ms": 1000 * sum(walls) / len(walls), "scrub_max_ms": 1000 * max(walls),
        "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "mesh_objects": len(objs), "animated": animated, "meshes": len(bpy.data.meshes),
        "summary": {k: summary.get(k) for k in ("layers", "tiles", "animated_tiles", "static_meshes", "form")}}))
""")


def run(py: Path, bake: Path, mode: str, f0: int, n: int) -> dict:
    res = subprocess.run([str(py), "-c", JOB, json.dumps([str(ADDON), str(bake), mode, f0, n])],
                         capture_output=True, text=True)
    line = next((ln for ln in res.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        raise RuntimeError(f"Blender failed: {(res.stderr or res.stdout).strip()[-2000:]}")
    return json.loads(line[7:])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, default=500)
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--tiles", default="32")
    ap.add_argument("--modes", default=None, help="default plain,tiles-full,merged,merged-full "
                                                   "(with --smoke tiles-full,merged: both layouts, lean and not)")
    ap.add_argument("--layers", type=int, default=32)
    ap.add_argument("--holes", default="opacity", help="the bake's --holes")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each mode, interleaved")
    ap.add_argument("--workdir", help="keep the bakes here (default: a temporary folder)")
    workloads.bench_options(ap)
    args = workloads.parse(ap)
    if args.smoke:
        args.size, args.frames, args.tiles, args.layers = 32, 8, "16", 12
    args.modes = args.modes or ("tiles-full,merged" if args.smoke else "plain,tiles-full,merged,merged-full")
    py = ensure_bpy(install=not args.smoke)
    out = {"size": args.size, "frames": args.frames, "layers": args.layers, "smoke": args.smoke, "runs": []}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(args.workdir or tmp)
        d.mkdir(parents=True, exist_ok=True)
        inp = d / f"w1_{args.size}.usda"
        if not inp.exists():
            workloads.make_w1(inp, size=args.size, frames=args.frames)
        f0, n = (2, 4) if args.smoke else (args.frames // 2 - 12, 24)
        for tile in (int(t) for t in args.tiles.split(",")):
            bake = d / f"w1_{args.size}x{args.layers}_t{tile}_{args.holes}.usdc"
            if not bake.exists():
                t = time.perf_counter()
                subprocess.run([sys.executable, "-m", "usd_layered_ground", "bake", str(inp), str(bake), "-q",
                                "--cell-size", str(workloads.CELL), "--layer-count", str(args.layers), "--tile-size", str(tile),
                                "--holes", args.holes],
                               check=True, cwd=ROOT)
                print(f"baked tile {tile} in {time.perf_counter() - t:.1f} s: {bake.stat().st_size / 1e6:.0f} MB",
                      flush=True)
            for mode in [m for _ in range(args.repeat) for m in args.modes.split(",")]:
                r = run(py, bake, mode, f0, n)
                r.update(tile=tile, mode=mode, holes=args.holes, bytes=bake.stat().st_size)
                out["runs"].append(r)
                print(f"{args.size}x{args.size}x{args.layers}, {args.holes}, tile {tile:4d}, {mode:11s}: "
                      f"import {r['import_s']:6.2f} s, "
                      f"peak {r['peak_mib']:6.0f} MiB, scrub {r['scrub_ms']:7.1f} ms/frame "
                      f"(max {r['scrub_max_ms']:.0f}), {r['mesh_objects']} mesh objects, "
                      f"{r['animated']} animated, {r['meshes']} meshes", flush=True)
    workloads.write_result("blender_scale.json" if args.holes == "opacity" else f"blender_scale_{args.holes}.json",
                           out, workloads.results_dir(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
