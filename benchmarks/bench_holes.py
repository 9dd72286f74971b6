"""Bytes and bake time of the hole forms (--holes opacity, topology, both),
measured side by side in interleaved rounds, on W1 and on every sample.

    python benchmarks/bench_holes.py [--rounds N] [--no-w1]

Prints one row per shot: output bytes and median wall time of each form, and
the ratios to the opacity form. Writes ``benchmarks/results/holes.json``.
"""

from __future__ import annotations

import argparse
import json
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--no-w1", action="store_true", help="the samples only")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    import usd_layered_ground as lg
    import workloads

    shots: dict[str, tuple[Path, dict]] = {}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        if not args.no_w1:
            workloads.make_w1(d / "W1.usdc", size=256, frames=240)
            shots["W1"] = (d / "W1.usdc", {"preset": "mud", "cell_size": workloads.CELL,
                                            "layer_spacing": workloads.CELL, "layer_count": 32})
        for sample in sorted((ROOT / "samples").glob("*.usda")):
            shots[sample.stem] = (sample, {})
        rows = {}
        for name, (inp, params) in shots.items():
            walls: dict[str, list[float]] = {f: [] for f in FORMS}
            size = {}
            for _ in range(args.rounds):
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
    out = HERE / "results" / "holes.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rounds": args.rounds, "shots": rows}, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
