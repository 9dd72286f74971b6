"""Bytes and bake time of the hole forms (--holes opacity, topology, both),
measured side by side in interleaved rounds, on W1 and on every sample.

    python benchmarks/bench_holes.py [--rounds N] [--no-w1] [--smoke] [--results DIR]

Prints one row per shot: output bytes and median wall time of each form, and
the ratios to the opacity form. Writes ``benchmarks/results/holes.json``.
``--smoke``: W1 at its smoke size and ``samples/ball_drop.usda`` alone, once.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

FORMS = ("opacity", "topology", "both")
SMOKE_SAMPLES = ("ball_drop",)


def main(argv: list[str] | None = None) -> int:
    import workloads

    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--no-w1", action="store_true", help="the samples only")
    args = workloads.parse(ap, argv)
    n_rounds = workloads.rounds(args)
    warnings.simplefilter("ignore")
    import usd_layered_ground as lg

    shots: dict[str, tuple[Path, dict]] = {}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        if not args.no_w1:
            workloads.build("W1", d / "W1.usdc", args.smoke)
            shots["W1"] = (d / "W1.usdc", {"preset": "mud", "cell_size": workloads.CELL,
                                            "layer_spacing": workloads.CELL, "layer_count": 32})
        for sample in sorted((ROOT / "samples").glob("*.usda")):
            if not args.smoke or sample.stem in SMOKE_SAMPLES:
                shots[sample.stem] = (sample, {})
        rows = {}
        for name, (inp, params) in shots.items():
            walls: dict[str, list[float]] = {f: [] for f in FORMS}
            size = {}
            for _ in range(n_rounds):
                for form in FORMS:
                    out = d / f"{name}_{form}.usdc"
                    t0 = time.perf_counter()
                    lg.bake(inp, out, holes=form, overwrite=True, **params)
                    walls[form].append(time.perf_counter() - t0)
                    size[form] = os.path.getsize(out)
            med = {f: statistics.median(w) for f, w in walls.items()}
            rows[name] = {"bytes": size, "wall_s": med,
                          "bytes_ratio": {f: size[f] / size["opacity"] for f in FORMS},
                          "time_ratio": {f: med[f] / med["opacity"] for f in FORMS}}
            r = rows[name]
            print(f"{name:13} bytes MB " + " ".join(f"{f} {size[f] / 1e6:7.2f}" for f in FORMS)
                  + f"   x{r['bytes_ratio']['topology']:.3f} x{r['bytes_ratio']['both']:.3f}"
                  + "   time s " + " ".join(f"{f} {med[f]:6.2f}" for f in FORMS)
                  + f"   x{r['time_ratio']['topology']:.2f} x{r['time_ratio']['both']:.2f}", flush=True)
    workloads.write_result("holes.json", {"rounds": n_rounds, "smoke": args.smoke, "shots": rows},
                           workloads.results_dir(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
