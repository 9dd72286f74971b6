"""The writer process against the in-process writer (``--writer process`` / ``inline``).

Run on purpose, not in the test suite::

    python benchmarks/bench_writer.py [--rounds N] [--layers L] [--smoke] [--results DIR] [W1 W4 ...]

For each workload (default W1): ``bake()`` timed alone, wall and CPU (this
process's and its children's: the writer process), each in a process of its
own, the two writers interleaved over N rounds (default 5); then the numpy
floor of the bake's own output (``workloads.child_floor``), median of the
rounds. Prints the medians and ``bake / numpy floor`` for both, and writes
``benchmarks/results/bench_writer.json``. ``--smoke``: W1 at its smoke size, once.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import workloads  # noqa: E402

CHILD = """
import json, os, resource, sys, time, warnings
warnings.simplefilter("ignore")
""" + workloads.IMPORT_BAKE + """
inp, out, layers, writer = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
p = ParamSources(above=[("bench", {"preset": "mud", "cell_size": 0.01, "layer_spacing": 0.01, "layer_count": layers})])
req = BakeRequest(inp, out, p, stage_params=False, overwrite=True, writer=writer)
def cpu():
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime
t0, c0 = time.perf_counter(), cpu()
report = bake(req)
wall = time.perf_counter() - t0
print(json.dumps({"wall_s": wall, "cpu_s": cpu() - c0, "frames": len(report.frames),
                  "writing_s": report.seconds["writing"], "bytes": os.path.getsize(out)}))
"""


def timed(inp: Path, out: Path, layers: int, writer: str) -> dict:
    out.unlink(missing_ok=True)
    res = subprocess.run([sys.executable, "-c", CHILD, str(inp), str(out), str(layers), writer],
                         capture_output=True, text=True, cwd=str(workloads.ROOT),
                         env=dict(os.environ, PYTHONPATH=str(workloads.ROOT)))
    if res.returncode:
        raise SystemExit(f"bake failed: {res.stderr.strip()[-400:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("workloads", nargs="*", default=["W1"])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--layers", type=int, default=32)
    a = workloads.parse(ap, argv)
    a.rounds = workloads.rounds(a)
    unknown = [n for n in a.workloads if n not in workloads.WORKLOADS]
    if unknown:
        ap.error(f"no workload {unknown[0]!r} (known: {', '.join(workloads.WORKLOADS)})")
    results = {}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        for name in a.workloads:
            desc = workloads.WORKLOADS[name][0] + (" [--smoke size]" if a.smoke else "")
            inp = d / f"{name}.usdc"
            workloads.build(name, inp, a.smoke)
            runs = {"inline": [], "process": []}
            floors = []
            for i in range(a.rounds):
                for writer in (("inline", "process") if i % 2 == 0 else ("process", "inline")):
                    runs[writer].append(timed(inp, d / f"{writer}.usdc", a.layers, writer))
                floors.append(workloads.run_child("floor", str(d / "inline.usdc"), str(d / "floor.usdc"))["numpy_wall_s"])
                (d / "floor.usdc").unlink(missing_ok=True)
            floor = statistics.median(floors)
            row = {"what": desc, "layers": a.layers, "rounds": a.rounds, "numpy_floor_s": floor}
            print(f"{name} ({a.layers} layers): {desc}; {a.rounds} interleaved rounds, medians")
            print(f"  numpy floor  {floor:.3f} s")
            for writer, rs in runs.items():
                wall = statistics.median(r["wall_s"] for r in rs)
                cpu = statistics.median(r["cpu_s"] for r in rs)
                row[writer] = {"wall_s": wall, "cpu_s": cpu, "walls_s": sorted(r["wall_s"] for r in rs),
                               "writing_s": statistics.median(r["writing_s"] for r in rs),
                               "bake_over_numpy_floor": wall / floor}
                each = ", ".join("%.2f" % r["wall_s"] for r in rs)
                print(f"  {writer:<8} bake {wall:.3f} s wall ({each}), "
                      f"{cpu:.3f} s CPU, bake / numpy floor {wall / floor:.2f}")
            row["process_over_inline"] = row["process"]["wall_s"] / row["inline"]["wall_s"]
            print(f"  process / inline wall {row['process_over_inline']:.2f}")
            results[name] = row
    workloads.write_result("bench_writer.json", results, workloads.results_dir(a))
    return 0


if __name__ == "__main__":
    sys.exit(main())
