"""W7: a studio-size ground against a small one, side by side in interleaved rounds.

    python benchmarks/bench_w7.py [--rounds N] [--no-st-run] [--heightfield] [--blender]
                                  [--smoke] [--results DIR]

A 0.2 m ball (radius 0.1 m) goes down into, along under and up out of a
32-layer, 1 cm ground, crossing 2 m over 48 frames, on a 4096 x 4096-face
ground (16,384 tiles) and on a 256 x 256-face one (the same ball, path, layers
and frames). Each bake runs in a child process of its own (its peak resident
memory is its own); each round bakes the small ground, the big one, and the big
one with ``uvs = false`` (no ``primvars:st``), and times a bare child (the
imports alone: its peak is what the bake's peak is measured above). Each output
is opened in a child of its own (``Usd.Stage.Open`` + a traversal, its prims
counted). ``--heightfield``: the same pair again on a height-field ground (a
gentle hill: a rest surface that is not flat, whose cover is written in full).
``--blender``: the add-on's import (its default layout) of the small and big
bakes, once each, with the bpy of ``bench_blender.py``. Prints each round, the
medians and the ratios against the targets (big / small: whole process <= 1.4,
bake() <= 1.5, bytes <= 1.3, peak above the bare process <= 1.3, prims <= 1.5,
open + traverse <= 1.5, Blender's import <= 2), and writes
``benchmarks/results/w7.json``. ``--smoke``: 32 x 32 faces against 128 x 128 (16
tiles) over 8 frames, once.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

RADIUS = 0.1  #: the ball: 0.2 m across
SPAN = 2.0  #: metres crossed, entry to exit
FRAMES = 48
LAYERS = 32
SMALL, BIG = 256, 4096
SMOKE = (32, 128, 8)  #: --smoke's small and big grounds, and frames


def make_w7(path: Path, size: int, frames: int = FRAMES) -> None:
    """The W7 shot on a ``size`` x ``size``-face, 1 cm ground: W1's down, under and up
    path, scaled to cross SPAN metres, with a ball of RADIUS."""
    import workloads

    from samples import authoring as A

    st = A.new_stage(str(path), up="Z", start=1, end=frames)
    A.add_ground(st, "/World/Ground", size=(size * workloads.CELL, size * workloads.CELL))
    half = SPAN / 2 / 0.7  # tunnel_path spans 1.4 x half
    A.add_sphere(st, "/World/Ball", RADIUS, workloads.tunnel_path(half, frames))
    st.Save()


def make_w7_hill(path: Path, size: int, frames: int = FRAMES) -> None:
    """W7 on a height-field ground: a 2 cm hill over the whole ground (``hill.exr`` beside
    the stage), the ball's path lifted by it."""
    import numpy as np
    import OpenImageIO as oiio
    import workloads

    from samples import authoring as A
    from usd_layered_ground.usd.parameters import author_ground_params

    n = 129
    u = np.linspace(-1.0, 1.0, n)
    xx, yy = np.meshgrid(u, u)
    hill = (0.02 * np.exp(-(xx ** 2 + yy ** 2) / 0.5)).astype(np.float32)
    image = path.with_suffix(".exr")
    out = oiio.ImageOutput.create(str(image))
    out.open(str(image), oiio.ImageSpec(n, n, 1, oiio.FLOAT))
    out.write_image(hill[::-1].copy())
    out.close()
    st = A.new_stage(str(path), up="Z", start=1, end=frames)
    A.add_ground(st, "/World/Ground", size=(size * workloads.CELL, size * workloads.CELL))
    author_ground_params(st.GetPrimAtPath("/World/Ground"), {"rest_surface": "heightField",
                                                            "rest_height_field": image.name})
    half = SPAN / 2 / 0.7
    A.add_sphere(st, "/World/Ball", RADIUS, workloads.tunnel_path(half, frames))
    st.Save()


def child_bare() -> dict:
    """The imports of a bake alone, in this (child) process: the floor of a bake's peak."""
    import workloads

    import usd_layered_ground.baking.baker  # noqa: F401

    return {"peak_rss_mib": workloads._peak_rss() / 2 ** 20}


def child_open(path: str) -> dict:
    """``Usd.Stage.Open`` and a traversal of a bake, in this (child) process: its prims."""
    import time

    from pxr import Usd

    t0 = time.perf_counter()
    stage = Usd.Stage.Open(path)
    t1 = time.perf_counter()
    prims = sum(1 for _ in stage.Traverse())
    return {"open_s": t1 - t0, "traverse_s": time.perf_counter() - t1, "prims": prims}


def run_code(call: str, *args: str) -> dict:
    code = ("import json, sys; sys.path[:0] = [%r, %r]; import bench_w7 as b; "
            "print(json.dumps(b.%s(*sys.argv[1:])))" % (str(HERE), str(ROOT), call))
    res = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True)
    if res.returncode:
        raise SystemExit(f"{call}{args} failed: {res.stderr.strip()[-600:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def child(inp: str, out: str, extra: str) -> dict:
    """One bake in this (child) process: wall time, peak RSS and bytes."""
    import os
    import time

    import workloads

    from usd_layered_ground.baking.baker import BakeRequest, bake
    from usd_layered_ground.params import ParamSources

    values = {"preset": "mud", "cell_size": workloads.CELL, "layer_spacing": workloads.CELL, "layer_count": LAYERS,
              **json.loads(extra)}
    t0 = time.perf_counter()
    report = bake(BakeRequest(inp, out, ParamSources(above=[("benchmark", values)]), stage_params=False,
                              overwrite=True))
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "frames": len(report.frames), "split_s": report.seconds,
            "peak_rss_mib": workloads._peak_rss() / 2 ** 20, "bytes": os.path.getsize(out)}


def run_child(inp: Path, out: Path, extra: dict, keep: bool = False) -> dict:
    code = ("import json, sys; sys.path[:0] = [%r, %r]; import bench_w7 as b; "
            "print(json.dumps(b.child(*sys.argv[1:4])))" % (str(HERE), str(ROOT)))
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", code, str(inp), str(out), json.dumps(extra)],
                         capture_output=True, text=True)
    process = time.perf_counter() - t0
    if res.returncode:
        raise SystemExit(f"bake of {inp.name} failed: {res.stderr.strip()[-600:]}")
    got = {**json.loads(res.stdout.strip().splitlines()[-1]), "process_s": process, **run_code("child_open", str(out))}
    if not keep:
        out.unlink()
    return got


def main(argv: list[str] | None = None) -> int:
    import workloads

    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--no-st-run", action="store_true", help="skip the big bake without st")
    ap.add_argument("--heightfield", action="store_true", help="the pair on a height-field ground too")
    ap.add_argument("--blender", action="store_true", help="time the add-on's import of each bake once")
    args = workloads.parse(ap, argv)
    n_small, n_big, frames = SMOKE if args.smoke else (SMALL, BIG, FRAMES)
    runs: dict[str, list[dict]] = {"small": [], "big": [], "big, no st": [], "hill small": [], "hill big": [],
                                   "bare": []}
    blender = {}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        inputs = {"small": d / "w7_small.usdc", "big": d / "w7_big.usdc"}
        make_w7(inputs["small"], n_small, frames)
        make_w7(inputs["big"], n_big, frames)
        if args.heightfield:
            inputs["hill small"], inputs["hill big"] = d / "w7_hill_small.usdc", d / "w7_hill_big.usdc"
            make_w7_hill(inputs["hill small"], n_small, frames)
            make_w7_hill(inputs["hill big"], n_big, frames)
        for i in range(workloads.rounds(args)):
            last = i == workloads.rounds(args) - 1
            runs["bare"].append(run_code("child_bare"))
            for name in ("small", "big", "hill small", "hill big"):
                if name in inputs:
                    hill = {"rest_surface": "heightField", "rest_height_field": str(inputs[name].with_suffix(".exr"))} \
                        if name.startswith("hill") else {}  # (the bake reads no stage parameters)
                    runs[name].append(run_child(inputs[name], d / f"out_{name.replace(' ', '_')}.usdc", hill,
                                                keep=last and args.blender))
            if not args.no_st_run:
                runs["big, no st"].append(run_child(inputs["big"], d / "out_big_nost.usdc", {"uvs": False}))
            print(f"round {i + 1}: bare {runs['bare'][-1]['peak_rss_mib']:.0f} MiB; " + "; ".join(
                f"{k} {v[-1]['process_s']:.2f} s ({v[-1]['wall_s']:.2f} s in bake) {v[-1]['bytes'] / 1e6:.1f} MB "
                f"{v[-1]['peak_rss_mib']:.0f} MiB {v[-1]['prims']} prims open {v[-1]['open_s'] + v[-1]['traverse_s']:.2f} s"
                for k, v in runs.items() if v and k != "bare"), flush=True)
        if args.blender:
            from bench_blender import ensure_bpy
            from bench_blender_scale import run as blender_run

            py = ensure_bpy()
            for name in ("small", "big"):
                blender[name] = blender_run(py, d / f"out_{name}.usdc", "merged", 2, 3)
                print(f"blender import of {name}: {blender[name]['import_s']:.2f} s, "
                      f"{blender[name]['mesh_objects']} mesh objects", flush=True)
    fields = ("wall_s", "process_s", "bytes", "peak_rss_mib", "open_s", "traverse_s", "prims")
    med = {k: {f: statistics.median(r[f] for r in v) for f in fields if f in v[0]} for k, v in runs.items() if v}
    bare = med["bare"]["peak_rss_mib"]
    tiles = (n_big // 32) ** 2
    st_bytes = tiles * 33 * 33 * 8  # one float2 per tile vertex: what a dense layout's st array costs

    def paired(a: str, b: str, f) -> float:
        return statistics.median(f(y) / f(x) for x, y in zip(runs[a], runs[b]))

    checks = []
    for small, big, tag in (("small", "big", ""), ("hill small", "hill big", "height field: ")):
        if not runs[big]:
            continue
        checks += [
            (f"{tag}whole process, big / small", paired(small, big, lambda r: r["process_s"]), 1.4),
            (f"{tag}bake() alone, big / small", paired(small, big, lambda r: r["wall_s"]), 1.5),
            (f"{tag}bytes (st on), big / small", med[big]["bytes"] / med[small]["bytes"], 1.3),
            (f"{tag}peak above the bare process", (med[big]["peak_rss_mib"] - bare)
             / max(med[small]["peak_rss_mib"] - bare, 1e-9), 1.3),
            (f"{tag}prims, big / small", med[big]["prims"] / med[small]["prims"], 1.5),
            (f"{tag}Stage.Open + traverse, big / small", paired(small, big, lambda r: r["open_s"] + r["traverse_s"]), 1.5),
        ]
    if blender:
        checks.append(("Blender import (add-on), big / small", blender["big"]["import_s"] / blender["small"]["import_s"], 2.0))
    print()
    print(f"  bare process (the imports alone): peak {bare:.0f} MiB")
    for k, m in med.items():
        if k == "bare":
            continue
        print(f"  {k:<11} process {m['process_s']:6.2f} s   bake() {m['wall_s']:6.2f} s   {m['bytes'] / 1e6:7.1f} MB   "
              f"peak {m['peak_rss_mib']:6.0f} MiB   {m['prims']:.0f} prims   open {m['open_s']:.3f} + {m['traverse_s']:.3f} s")
    print(f"  a dense layout's st array on the big ground: {st_bytes / 1e6:.1f} MB ({tiles} tiles x 33 x 33 float2)")
    for label, value, target in checks:
        print(f"  {label:<40} {value:7.2f}   target <= {target:g}   {'met' if value <= target else 'MISSED'}")
    print()
    workloads.write_result("w7.json", {"sizes": [n_small, n_big], "frames": frames, "runs": runs, "medians": med,
                                       "blender": blender, "st_bytes": st_bytes,
                                       "targets": [{"figure": a, "value": b, "target": c, "met": b <= c}
                                                   for a, b, c in checks]}, workloads.results_dir(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
