"""What refill and settling cost: W1 (256 x 256 faces, 32 layers, one ball
tunnelling over 240 frames) baked by the code before them and by this one with
them off, side by side in interleaved rounds, and by this one with each on.

    python benchmarks/bench_settle.py [--rounds N] [--before COMMIT] [--smoke] [--results DIR]

Each bake is its own process and is timed around ``bake()`` alone (start-up
and reading the input left out), so the figures are per-frame bake costs.
``--before`` names the commit of the code before refill and settling (default:
the parent of the commit that added ``core/settle.py``); it is checked out
into a temporary worktree. Prints medians in ms/frame and the ratios, and
writes ``benchmarks/results/settle.json``. ``--smoke``: W1 at its smoke size,
once, this tree on both sides, with both on alone.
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
    "refill 0.5": ("now", {"refill": 0.5}),
    "settling (34°, 12/s)": ("now", {"repose_angle": 34.0, "settle_rate": 12.0}),
    "both": ("now", {"refill": 0.5, "repose_angle": 34.0, "settle_rate": 12.0}),
}
SMOKE_CASES = ("before", "off", "both")


def main(argv: list[str] | None = None) -> int:
    import workloads

    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--before", default=None)
    args = workloads.parse(ap, argv)
    n_rounds = workloads.rounds(args)
    before = args.before or (None if args.smoke else workloads.before_adding("usd_layered_ground/core/settle.py"))
    # --smoke: "both" sets every parameter the two single cases do
    cases = {k: v for k, v in CASES.items() if not args.smoke or k in SMOKE_CASES}
    ms: dict[str, list[float]] = {k: [] for k in cases}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        with workloads.code_before(before, d / "before", args.smoke) as old:
            inp = d / "W1.usdc"
            workloads.build("W1", inp, args.smoke)
            for _ in range(n_rounds):
                for name, (which, extra) in cases.items():
                    code = old if which == "before" else ROOT
                    ms[name].append(workloads.timed_bake(code, inp, d / "out.usdc", {**BASE, **extra})["wall_ms"])
    med = {k: statistics.median(v) for k, v in ms.items()}
    out = {"rounds": n_rounds, "before": before or "this tree (--smoke)", "ms_per_frame": ms,
           "median_ms_per_frame": med,
           "off_over_before": med["off"] / med["before"],
           "added_ms_per_frame": {k: med[k] - med["off"] for k in ("refill 0.5", "settling (34°, 12/s)", "both")
                                  if k in med}}
    for k, v in med.items():
        print(f"  {k:22} {v:7.2f} ms/frame")
    print(f"  off / before: {out['off_over_before']:.3f}; added: "
          + ", ".join(f"{k} {v:+.2f} ms/frame" for k, v in out["added_ms_per_frame"].items()))
    workloads.write_result("settle.json", out, workloads.results_dir(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
