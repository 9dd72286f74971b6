"""Benchmark W1: a ball tunnels down, under and up through a 256 x 256-face,
32-layer ground over 240 frames (mud preset).

Run on purpose, not in the test suite::

    python benchmarks/bench_bake.py [--frames 240] [--size 256] [--layers 32]

It prints a table and writes ``benchmarks/results/bench_bake.json``:

- the bake's wall time, ms per frame, and its split into collision, rules and
  writing; peak resident memory; output bytes; time samples written;
- the *writer floor*: the bake's own output replayed into a fresh layer
  (every prim, attribute and time sample authored again, then saved), which is
  what authoring and saving the same data costs with nothing computed;
- the ratio of the bake's time to that floor, measured in the same run.

Each measurement runs in its own process so peak memory is its own.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def make_input(path: Path, size: int, frames: int) -> None:
    from usd_layered_ground.usdio import authoring as A

    cell = 0.01
    st = A.new_stage(str(path), up="Z", start=1, end=frames)
    A.add_ground(st, "/World/Ground", size=(size * cell, size * cell))
    half = size * cell / 2
    a, b = int(frames * 0.25), int(frames * 0.75)
    keys = [(1, (-0.7 * half, 0.0, 0.15)), (a, (-0.45 * half, 0.0, -0.15)),
            (b, (0.45 * half, 0.0, -0.15)), (frames, (0.7 * half, 0.0, 0.15))]
    A.add_sphere(st, "/World/Ball", 0.08, keys)
    st.Save()


def _peak_rss() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def run_bake(inp: str, out: str, layers: int) -> dict:
    from usd_layered_ground.bake import BakeRequest, bake
    from usd_layered_ground.params import merge

    p = merge(("benchmark", {"preset": "mud", "cell": 0.01, "spacing": 0.01, "layers": layers}))
    t0 = time.perf_counter()
    report = bake(BakeRequest(inp, out, p, overwrite=True))
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "frames": len(report.frames), "split_s": report.seconds,
            "samples": report.samples_written, "peak_rss": _peak_rss(),
            "bytes": os.path.getsize(out)}


def run_floor(baked: str, out: str) -> dict:
    """Replay every spec and sample of the bake's own layer into a fresh one."""
    from pxr import Sdf

    src = Sdf.Layer.FindOrOpen(baked)
    specs = []  # (path, kind, info, samples): read before the clock starts

    def visit(path):
        spec = src.GetObjectAtPath(path)
        if path == Sdf.Path.absoluteRootPath or path.IsPrimVariantSelectionPath():
            return
        if isinstance(spec, Sdf.PrimSpec):
            specs.append((path, "prim", (spec.specifier, spec.typeName), None))
        elif isinstance(spec, Sdf.AttributeSpec):
            samples = [(t, src.QueryTimeSample(path, t)) for t in src.ListTimeSamplesForPath(path)]
            specs.append((path, "attr", (spec.typeName, spec.variability, spec.default,
                                         spec.GetInfo("interpolation") if spec.HasInfo("interpolation") else None),
                          samples))

    src.Traverse(Sdf.Path.absoluteRootPath, visit)
    specs.sort(key=lambda s: (s[0].pathElementCount, str(s[0])))
    n_samples = sum(len(s[3]) for s in specs if s[1] == "attr")
    t0 = time.perf_counter()
    dst = Sdf.Layer.CreateNew(out)
    with Sdf.ChangeBlock():
        for path, kind, info, samples in specs:
            if kind == "prim":
                parent = dst.GetPrimAtPath(path.GetParentPath()) if path.GetParentPath() != Sdf.Path.absoluteRootPath else dst
                Sdf.PrimSpec(parent, path.name, info[0], info[1])
            else:
                prim = dst.GetPrimAtPath(path.GetPrimPath())
                a = Sdf.AttributeSpec(prim, path.name, info[0], info[1])
                if info[2] is not None:
                    a.default = info[2]
                if info[3]:
                    a.SetInfo("interpolation", info[3])
                for t, v in samples:
                    dst.SetTimeSample(path, t, v)
    dst.Save()
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "samples": n_samples, "bytes": os.path.getsize(out), "peak_rss": _peak_rss()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--layers", type=int, default=32)
    ap.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "bench_bake.json"))
    ap.add_argument("--_child", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._child:
        kind, a, b = args._child
        res = run_bake(a, b, args.layers) if kind == "bake" else run_floor(a, b)
        print(json.dumps(res))
        return 0
    with tempfile.TemporaryDirectory() as d:
        inp, out, floor = (os.path.join(d, n) for n in ("w1.usda", "w1.usdc", "floor.usdc"))
        make_input(Path(inp), args.size, args.frames)

        def child(kind, a, b):
            cmd = [sys.executable, __file__, "--layers", str(args.layers), "--_child", kind, a, b]
            return json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)

        bake = child("bake", inp, out)
        fl = child("floor", out, floor)
    ms = 1000 * bake["wall_s"] / bake["frames"]
    result = {
        "workload": f"W1: ball tunnel, {args.size}x{args.size} faces, {args.layers} layers, "
                    f"{args.frames} frames, mud preset",
        "bake": bake, "floor": fl, "ms_per_frame": ms,
        "ratio_bake_to_floor": bake["wall_s"] / fl["wall_s"],
    }
    s = bake["split_s"]
    rows = [
        ("bake wall time", f"{bake['wall_s']:.2f} s"),
        ("ms per frame", f"{ms:.1f}"),
        ("  collision", f"{1000 * s['collision'] / bake['frames']:.1f} ms/frame"),
        ("  rules", f"{1000 * s['rules'] / bake['frames']:.1f} ms/frame"),
        ("  writing", f"{1000 * s['writing'] / bake['frames']:.1f} ms/frame"),
        ("peak RSS (bake)", f"{bake['peak_rss'] / 2**20:.0f} MiB"),
        ("output bytes", f"{bake['bytes']:,}"),
        ("time samples", f"{bake['samples']:,}"),
        ("writer floor", f"{fl['wall_s']:.2f} s ({fl['samples']:,} samples, {fl['bytes']:,} bytes)"),
        ("bake / floor", f"{result['ratio_bake_to_floor']:.2f}"),
    ]
    print(result["workload"])
    for k, v in rows:
        print(f"  {k:<18} {v}")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=2))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
