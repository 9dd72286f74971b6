"""Whole bakes with ``--outline contour`` against ``--outline cells``, side by side: CPU, wall and bytes.

    python benchmarks/bench_outline.py [--rounds N] [W1 W6 ...] [--smoke] [--results DIR]

Each workload's input (benchmarks/workloads.py) is built once; then N rounds,
each running ``usdlayer bake IN OUT --preset mud --cell-size 0.01
--layer-spacing 0.01 --layer-count 32 --outline X --report R.json`` as a
process of its own for three sides in rotating order: cells, contour, and
cells again (the A/A control: on a shared machine, the noise any other ratio
must be read against). Each run's CPU (user + sys of the child, from the
kernel's accounting) and wall are taken, with its report's in-bake seconds
(posing, collision, rules, writing). Printed: the medians per side, their
ratios to cells, and the median and min-max of the rounds' own ratios. Then
the bytes: both outputs' sizes, and the contour bake's lower-layer tile points
samples (every ``/LayeredGround/Layer_NNN/Tile_*.points``, NNN > 0, its time
samples, at 12 bytes a vertex), and the check ``contour <= 1.1 x cells + those
bytes``. Writes ``benchmarks/results/bench_outline.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from benchmarks import workloads

SIDES = {"cells": "cells", "contour": "contour", "cells A/A": "cells"}
KEYS = ("cpu", "wall", "posing", "collision", "rules", "writing")


def bake(inp: Path, out: Path, outline: str) -> dict:
    """One bake in a process of its own: its CPU (user + sys), wall, and report's seconds."""
    rep = out.with_suffix(".json")
    cmd = [sys.executable, "-m", "usd_layered_ground", "bake", str(inp), str(out), "--preset", "mud",
           "--cell-size", "0.01", "--layer-spacing", "0.01", "--layer-count", "32", "--outline", outline,
           "--overwrite", "--report", str(rep)]
    r0, w0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    run = subprocess.run(cmd, check=False, capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    w1, r1 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    if run.returncode:
        raise SystemExit(f"the bake failed: {run.stderr.strip()[-600:]}")
    sec = json.loads(rep.read_text())["seconds"]
    return {"cpu": r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime, "wall": w1 - w0,
            **{k: float(sec.get(k, 0.0)) for k in KEYS[2:]}, "bytes": out.stat().st_size}


def lower_points(path: Path) -> dict:
    """The lower layers' (Layer_NNN, NNN > 0) tile points samples in a bake, and their bytes."""
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(path))
    tiles = samples = nbytes = 0
    for lay in layer.GetPrimAtPath("/LayeredGround").nameChildren:
        if not lay.name.startswith("Layer_") or int(lay.name[6:]) == 0:
            continue
        for tile in lay.nameChildren:
            p = tile.path.AppendProperty("points")
            n = layer.GetNumTimeSamplesForPath(p) if tile.name.startswith("Tile_") else 0
            if n:
                tiles, samples = tiles + 1, samples + n
                nbytes += 12 * len(layer.QueryTimeSample(p, layer.ListTimeSamplesForPath(p)[0])) * n
    return {"tiles": tiles, "samples": samples, "bytes": nbytes}


def main(argv: list[str] | None = None) -> int:
    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("workloads", nargs="*", default=["W1", "W6"], help="W1 to W6 (default W1 W6)")
    ap.add_argument("--rounds", type=int, default=5)
    a = workloads.parse(ap, argv)
    a.rounds = workloads.rounds(a)
    result = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.workloads:
            inp = Path(tmp) / f"{name}_in.usda"
            workloads.build(name, inp, a.smoke)
            got: dict[str, list[dict]] = {s: [] for s in SIDES}
            for r in range(a.rounds):
                order = list(SIDES)[r % 3:] + list(SIDES)[:r % 3]
                for s in order if r % 2 == 0 else order[::-1]:
                    got[s].append(bake(inp, Path(tmp) / f"{name}_{s.replace(' A/A', '_aa')}.usdc", SIDES[s]))
                print(f"{name} round {r + 1}: " + "  ".join(f"{s} cpu {got[s][-1]['cpu']:.2f}" for s in SIDES),
                      flush=True)
            med = {s: {k: statistics.median(x[k] for x in got[s]) for k in KEYS} for s in SIDES}
            print(f"{name + ' median s':<18}" + "".join(f"{k:>10}" for k in KEYS))
            for s in SIDES:
                print(f"{s:<18}" + "".join(f"{med[s][k]:>10.3f}" for k in KEYS))
            ratios = {}
            for s in list(SIDES)[1:]:
                per = {k: [x[k] / y[k] for x, y in zip(got[s], got["cells"])] for k in ("cpu", "wall")}
                ratios[s] = {k: (statistics.median(v), min(v), max(v)) for k, v in per.items()}
                print(f"{s + ' / cells':<18}"
                      + "".join(f"{med[s][k] / med['cells'][k] if med['cells'][k] else 0:>10.3f}" for k in KEYS)
                      + "".join(f"   {k}: rounds' median {m:.3f} ({lo:.3f}-{hi:.3f})"
                                for k, (m, lo, hi) in ratios[s].items()))
            pts = lower_points(Path(tmp) / f"{name}_contour.usdc")
            cells_b, contour_b = got["cells"][-1]["bytes"], got["contour"][-1]["bytes"]
            bound = 1.1 * cells_b + pts["bytes"]
            print(f"{name} bytes: cells {cells_b:,}  contour {contour_b:,} ({contour_b / cells_b:.3f}x); lower-layer "
                  f"points: {pts['tiles']} tiles, {pts['samples']:,} samples, {pts['bytes']:,} bytes; "
                  f"1.1 x cells + those = {bound:,.0f}: {'met' if contour_b <= bound else 'NOT met'}", flush=True)
            result[name] = {"runs": got, "medians": med, "ratios": ratios, "lower_points": pts,
                            "bytes": {"cells": cells_b, "contour": contour_b, "bound": bound}}
    print(f"({a.rounds} interleaved rounds of cells, contour, cells A/A per workload)")
    workloads.write_result("bench_outline.json", {"smoke": a.smoke, "rounds": a.rounds, "workloads": result},
                           workloads.results_dir(a))
    return 0


if __name__ == "__main__":
    sys.exit(main())
