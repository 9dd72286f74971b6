"""W7: a studio-size ground against a small one, side by side in interleaved rounds.

    python benchmarks/bench_w7.py [--rounds N] [--no-st-run] [--smoke] [--results DIR]

A 0.2 m ball (radius 0.1 m) goes down into, along under and up out of a
32-layer, 1 cm ground, crossing 2 m over 48 frames, on a 4096 x 4096-face
ground (16,384 tiles) and on a 256 x 256-face one (the same ball, path, layers
and frames). Each bake runs in a child process of its own (its peak resident
memory is its own); each round bakes the small ground, the big one, and the big
one with ``uvs = false`` (no ``primvars:st``), which measures the bytes the
ground-wide st array costs. Prints each round and the medians, the ratios
against the targets (big / small wall <= 1.2; big bytes <= 1.2 x small bytes +
the big st array's; big peak <= 1 GiB), and writes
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


def run_child(inp: Path, out: Path, extra: dict) -> dict:
    code = ("import json, sys; sys.path[:0] = [%r, %r]; import bench_w7 as b; "
            "print(json.dumps(b.child(*sys.argv[1:4])))" % (str(HERE), str(ROOT)))
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", code, str(inp), str(out), json.dumps(extra)],
                         capture_output=True, text=True)
    process = time.perf_counter() - t0
    if res.returncode:
        raise SystemExit(f"bake of {inp.name} failed: {res.stderr.strip()[-600:]}")
    out.unlink()
    return {**json.loads(res.stdout.strip().splitlines()[-1]), "process_s": process}


def main(argv: list[str] | None = None) -> int:
    import workloads

    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--no-st-run", action="store_true", help="skip the big bake without st")
    args = workloads.parse(ap, argv)
    n_small, n_big, frames = SMOKE if args.smoke else (SMALL, BIG, FRAMES)
    runs: dict[str, list[dict]] = {"small": [], "big": [], "big, no st": []}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        small, big = d / "w7_small.usdc", d / "w7_big.usdc"
        make_w7(small, n_small, frames)
        make_w7(big, n_big, frames)
        for i in range(workloads.rounds(args)):
            runs["small"].append(run_child(small, d / "out_small.usdc", {}))
            runs["big"].append(run_child(big, d / "out_big.usdc", {}))
            if not args.no_st_run:
                runs["big, no st"].append(run_child(big, d / "out_big_nost.usdc", {"uvs": False}))
            print(f"round {i + 1}: " + "; ".join(
                f"{k} {v[-1]['process_s']:.2f} s ({v[-1]['wall_s']:.2f} s in bake) {v[-1]['bytes'] / 1e6:.1f} MB {v[-1]['peak_rss_mib']:.0f} MiB"
                for k, v in runs.items() if v), flush=True)
    med = {k: {f: statistics.median(r[f] for r in v) for f in ("wall_s", "process_s", "bytes", "peak_rss_mib")}
           for k, v in runs.items() if v}
    tiles = (n_big // 32) ** 2
    st_bytes = tiles * 33 * 33 * 8  # one float2 per tile vertex: the ground-wide st array
    wall_ratio = [b["wall_s"] / s["wall_s"] for s, b in zip(runs["small"], runs["big"])]
    process_ratio = [b["process_s"] / s["process_s"] for s, b in zip(runs["small"], runs["big"])]
    checks = [
        ("big / small wall, whole process", statistics.median(process_ratio), 1.2),
        ("big / small wall, bake() alone", statistics.median(wall_ratio), 1.2),
        ("big bytes / (1.2 x small + st)", med["big"]["bytes"] / (1.2 * med["small"]["bytes"] + st_bytes), 1.0),
        ("big peak, GiB", med["big"]["peak_rss_mib"] / 1024, 1.0),
    ]
    if "big, no st" in med:
        checks.append(("big no-st bytes / small bytes", med["big, no st"]["bytes"] / med["small"]["bytes"], 1.2))
    print()
    for k, m in med.items():
        print(f"  {k:<11} process {m['process_s']:6.2f} s   bake() {m['wall_s']:6.2f} s   {m['bytes'] / 1e6:7.1f} MB   peak {m['peak_rss_mib']:6.0f} MiB")
    print(f"  the big st array: {st_bytes / 1e6:.1f} MB ({tiles} tiles x 33 x 33 float2)")
    for label, value, target in checks:
        print(f"  {label:<32} {value:7.2f}   target <= {target:g}   {'met' if value <= target else 'MISSED'}")
    print()
    workloads.write_result("w7.json", {"sizes": [n_small, n_big], "frames": frames, "runs": runs, "medians": med,
                                       "st_bytes": st_bytes, "wall_ratios": wall_ratio,
                                       "process_ratios": process_ratio,
                                       "targets": [{"figure": a, "value": b, "target": c, "met": b <= c}
                                                   for a, b, c in checks]}, workloads.results_dir(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
