"""Benchmark W1: a ball tunnels down, under and up through a 256 x 256-face,
32-layer ground over 240 frames (mud preset).

Run on purpose, not in the test suite::

    python benchmarks/bench_bake.py [--smoke] [--results DIR]

It prints the bake's wall time, ms per frame (split into collision, rules and
writing), peak resident memory, output bytes and time samples, then the
*writer floor* (the bake's own output replayed into a fresh layer and saved)
and the ratio of the bake to it, measured in the same run, and the same for
the *numpy floor* (that replay starting from numpy arrays, so it pays the
conversion into USD arrays that every computed value needs). It writes
``benchmarks/results/bench_bake.json``. ``bench_workloads.py`` runs W1 to W5.
``--smoke``: W1 at its smoke size (``workloads.SMOKE``), that the benchmark runs.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import workloads  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    args = workloads.parse(ap, argv)
    with tempfile.TemporaryDirectory() as d:
        r = workloads.measure("W1", Path(d), smoke=args.smoke)
    sp = r["ms_per_frame_split"]
    rows = [
        ("bake wall time", f"{r['wall_s']:.2f} s"),
        ("ms per frame", f"{r['ms_per_frame']:.1f}"),
        ("  collision", f"{sp['collision']:.1f} ms/frame"),
        ("  rules", f"{sp['rules']:.1f} ms/frame"),
        ("  writing", f"{sp['writing']:.1f} ms/frame"),
        ("peak RSS (bake)", f"{r['peak_rss_mib']:.0f} MiB"),
        ("output bytes", f"{r['output_bytes']:,}"),
        ("time samples", f"{r['samples']:,}"),
        ("writer floor", f"{r['floor_s']:.2f} s ({r['floor_bytes']:,} bytes)"),
        ("bake / floor", f"{r['bake_over_floor']:.2f}"),
        ("numpy floor", f"{r['numpy_floor_s']:.2f} s (the same replay from numpy arrays)"),
        ("bake / numpy floor", f"{r['bake_over_numpy_floor']:.2f}"),
    ]
    print(f"W1: {r['what']}")
    for k, v in rows:
        print(f"  {k:<18} {v}")
    workloads.write_result("bench_bake.json", r, workloads.results_dir(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
