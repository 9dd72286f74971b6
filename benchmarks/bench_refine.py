"""What refinement of the stretched top layer costs: W1 (256 x 256 faces, 32
layers, one ball tunnelling over 240 frames) baked by the code before it and by
this one with it off, side by side in interleaved rounds, and by this one with
refine 2 and 4 on (bench_settle.py's method).

    python benchmarks/bench_refine.py [--rounds N] [--before COMMIT] [--off-only] [--smoke] [--results DIR]

Each bake is its own process and is timed around ``bake()`` alone (start-up
and reading the input left out), so the figures are per-frame bake costs.
``--before`` names the commit of the code before refinement (default: the
parent of the commit that added ``core/refine.py``); it is checked out into a
temporary worktree. Prints medians in ms/frame, the ratio off / before and the
bytes of each, and writes ``benchmarks/results/refine.json``. ``--smoke``: W1 at
its smoke size, once, this tree on both sides, without refine 4.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

BASE = {"preset": "mud", "cell_size": 0.01, "layer_spacing": 0.01, "layer_count": 32}
CASES = {
    "before": ("before", {}),
    "off": ("now", {}),
    "refine 2": ("now", {"refine": 2}),
    "refine 4": ("now", {"refine": 4}),
}
ON = ("refine 2", "refine 4")


def main(argv: list[str] | None = None) -> int:
    import workloads

    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--before", default=None)
    ap.add_argument("--off-only", action="store_true", help="only the code before and this one with it off")
    args = workloads.parse(ap, argv)
    n_rounds = workloads.rounds(args)
    cases = {k: v for k, v in CASES.items()
             if not (args.off_only and k in ON) and not (args.smoke and k == "refine 4")}
    before = args.before or (None if args.smoke else workloads.before_adding("usd_layered_ground/core/refine.py"))
    ms: dict[str, list[float]] = {k: [] for k in cases}
    size: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        with workloads.code_before(before, d / "before", args.smoke) as old:
            inp = d / "W1.usdc"
            workloads.build("W1", inp, args.smoke)
            for _ in range(n_rounds):
                for name, (which, extra) in cases.items():
                    code = old if which == "before" else ROOT
                    got = workloads.timed_bake(code, inp, d / "out.usdc", {**BASE, **extra})
                    ms[name].append(got["wall_ms"])
                    size[name] = got["bytes"]
    med = {k: statistics.median(v) for k, v in ms.items()}
    out = {"rounds": n_rounds, "before": before or "this tree (--smoke)", "ms_per_frame": ms,
           "median_ms_per_frame": med,
           "off_over_before": med["off"] / med["before"], "bytes": size,
           "added_ms_per_frame": {k: med[k] - med["off"] for k in ON if k in med}}
    for k, v in med.items():
        print(f"  {k:22} {v:7.2f} ms/frame  {size[k] / 1e6:8.2f} MB")
    print(f"  off / before: {out['off_over_before']:.3f}; added: "
          + ", ".join(f"{k} {v:+.2f} ms/frame" for k, v in out["added_ms_per_frame"].items()))
    workloads.write_result("refine_off.json" if args.off_only else "refine.json", out, workloads.results_dir(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
