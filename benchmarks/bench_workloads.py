"""Benchmarks W1-W6, W6c, W6i, W8 and W9 of the scale and speed issues, measured side by side in one run.

    python benchmarks/bench_workloads.py            # every workload
    python benchmarks/bench_workloads.py W1 W3      # some
    python benchmarks/bench_workloads.py --repeat 5 W1  # W1, W2 and W3 in 5 rounds each (default 3)
    python benchmarks/bench_workloads.py --smoke        # W3 and W6 at their smoke sizes, once

Prints the table and the target ratios, and writes
``benchmarks/results/workloads.json``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import workloads  # noqa: E402

TARGETS = [
    ("W1 bake / writer floor", lambda r: r["W1"]["bake_over_floor"], 1.5),
    ("W2 / W1 time", lambda r: r["W2"]["wall_s"] / r["W1"]["wall_s"], 1.2),
    ("W2 / W1 bytes", lambda r: r["W2"]["output_bytes"] / r["W1"]["output_bytes"], 1.2),
    ("W4 peak memory / W1 peak memory", lambda r: r["W4"]["peak_rss_mib"] / r["W1"]["peak_rss_mib"], 1.1),
    ("W3 ms/frame - W1 ms/frame", lambda r: r["W3"]["ms_per_frame"] - r["W1"]["ms_per_frame"], 40.0),
    ("W8 ms/frame / walkers / W6 ms/frame",
     lambda r: r["W8"]["ms_per_frame"] / r["W8"]["walkers"] / r["W6"]["ms_per_frame"], 1.0),
    ("W6i ms/frame / W6 ms/frame", lambda r: r["W6i"]["ms_per_frame"] / r["W6"]["ms_per_frame"], 1.3),
]

#: Workloads measured only when named (none now: W6i's flipped faces are turned before its
#: inside test, so it bakes at W6's speed; benchmarks/README.md, "The crowd (W8) and the production body (W6i)")
NAMED_ONLY: set[str] = set()


#: the workloads --smoke measures unless named: both builders, W3's mesh and W6's walker
#: (bench_bake.py --smoke measures W1)
SMOKE_NAMES = ["W3", "W6"]


def main(argv: list[str]) -> int:
    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--repeat", type=int, default=3, help="rounds of W1, W2 and W3 (default 3)")
    ap.add_argument("names", nargs="*", help=f"workloads (default: all; with --smoke {' '.join(SMOKE_NAMES)})")
    args = workloads.parse(ap, argv)
    unknown = [n for n in args.names if n not in workloads.WORKLOADS]
    if unknown:
        ap.error(f"no workload {unknown[0]!r} (known: {', '.join(workloads.WORKLOADS)})")
    names = args.names or (SMOKE_NAMES if args.smoke else [n for n in workloads.WORKLOADS if n not in NAMED_ONLY])
    repeat = workloads.rounds(args, "repeat")
    results = {}
    with tempfile.TemporaryDirectory() as d:
        for name in names:
            # W1, W2 and W3 carry the timed targets: repeated rounds, medians; the rest once
            results[name] = workloads.measure(name, Path(d), repeat if name in ("W1", "W2", "W3") else 1,
                                              smoke=args.smoke)
            print(f"{name}: {results[name]['what']}: {results[name]['ms_per_frame']:.2f} ms/frame", flush=True)
    print()
    print(workloads.table(list(results.values())))
    print()
    checks = []
    for label, fn, target in TARGETS:
        try:
            value = fn(results)
        except KeyError:
            continue
        checks.append({"figure": label, "value": value, "target": target, "met": value <= target})
        print(f"  {label:<34} {value:8.2f}   target <= {target:g}   {'met' if value <= target else 'MISSED'}")
    print()
    workloads.write_result("workloads.json", {"results": results, "targets": checks}, workloads.results_dir(args))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
