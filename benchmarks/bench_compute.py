"""A workload's ``Baker.run()`` by the code of two checkouts, side by side: CPU and wall time.

    python benchmarks/bench_compute.py --before DIR [--after DIR] [--also DIR ...] [--aa]
                                       [--rounds N] [--bakes B] [--workload W1] [--results DIR]
    python benchmarks/bench_compute.py --smoke     # this tree on both sides, W1 small, 1 round of 1 bake

Each round runs one child process per checkout, in rotating order; a child
bakes the workload (W1 to W6, benchmarks/workloads.py; its input built once
per side by this checkout's builder) once to warm up (imports, caches), then
B times more, timing each ``Baker.run()`` (``time.process_time`` and
``time.perf_counter``) and the phases of its report. ``--aa`` adds the
before checkout a second time as a side of its own, the A/A control: its
ratio to before, and the spread of its rounds' ratios, are the noise any
other ratio of the run must be read against. The medians (and the CPU minimum) over every round's timed
bakes are compared, and the median of the rounds' own after/before CPU ratios:
on a shared machine whose speed drifts, only interleaved rounds are fair.
Writes ``benchmarks/results/bench_compute_W.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from benchmarks import workloads  # noqa: E402

CHILD = r"""
import json, sys, time
from pathlib import Path
sys.path.insert(0, sys.argv[1])
sys.path.insert(1, sys.argv[2])
""" + workloads.IMPORT_BAKE + r"""
d, name, smoke = Path(sys.argv[3]), sys.argv[5], sys.argv[6] == "smoke"; inp = d / f"{name}_in.usda"
if not inp.exists():
    sys.path.insert(0, sys.argv[2])  # the builder of the checkout that runs the benchmark
    from benchmarks import workloads as W
    W.build(name, inp, smoke)
    sys.path.pop(0)
vals = {"preset": "mud", "cell_size": 0.01, "layer_spacing": 0.01, "layer_count": 32}
out = []
for n in range(int(sys.argv[4]) + 1):
    req = BakeRequest(inp, d / f"out_{n % 2}.usdc", ParamSources(above=[("b", vals)]), stage_params=False,
                      overwrite=True)
    c0, w0 = time.process_time(), time.perf_counter()
    rep = Baker(req).run()
    c1, w1 = time.process_time(), time.perf_counter()
    if n:
        out.append({"cpu": c1 - c0, "wall": w1 - w0, **{k: float(v) for k, v in rep.seconds.items()}})
print(json.dumps(out))
"""


def child(code: Path, work: Path, bakes: int, workload: str, smoke: bool = False) -> list[dict]:
    run = subprocess.run([sys.executable, "-c", CHILD, str(code), str(ROOT), str(work), str(bakes), workload,
                          "smoke" if smoke else "full"],
                         capture_output=True, text=True, env={"PATH": "/usr/bin:/bin"})
    if run.returncode:
        raise SystemExit(f"the bake by {code} failed: {run.stderr.strip()[-600:]}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--before", type=Path, help="a checkout of the code before (with --smoke: this one)")
    ap.add_argument("--after", default=ROOT, type=Path, help="a checkout of the code after (default: this one)")
    ap.add_argument("--also", type=Path, action="append", default=[], help="more checkouts, compared the same way")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--bakes", type=int, default=2, help="timed bakes per child, after one warm-up")
    ap.add_argument("--workload", default="W1", help="W1 to W6 (default W1)")
    ap.add_argument("--aa", action="store_true", help="add the before checkout again: the A/A control")
    a = workloads.parse(ap, argv)
    if a.before is None and not a.smoke:
        ap.error("--before DIR is needed (a checkout of the code before; --smoke compares this one with itself)")
    if a.smoke:
        a.before, a.rounds, a.bakes = a.before or ROOT, 1, 1
    if a.workload not in workloads.WORKLOADS:
        ap.error(f"no workload {a.workload!r} (known: {', '.join(workloads.WORKLOADS)})")
    sides = {"before": a.before.resolve(), "after": a.after.resolve()}
    if a.aa:
        sides["A/A"] = a.before.resolve()
    sides.update({f"also{n + 1}": p.resolve() for n, p in enumerate(a.also)})
    got: dict[str, list[dict]] = {s: [] for s in sides}
    with tempfile.TemporaryDirectory() as tmp:
        for s in sides:
            (Path(tmp) / s.replace("/", "")).mkdir()
        for r in range(a.rounds):
            order = list(sides)[r % len(sides):] + list(sides)[:r % len(sides)]
            order = order if r % 2 == 0 else order[::-1]
            for s in order:
                got[s].append(child(sides[s], Path(tmp) / s.replace("/", ""), a.bakes, a.workload, a.smoke))
            print(f"round {r + 1}: " + "  ".join(
                f"{s} cpu {statistics.median(x['cpu'] for x in got[s][-1]):.3f}" for s in sides), flush=True)
    rounds = {s: [statistics.median(x["cpu"] for x in bakes) for bakes in got[s]] for s in sides}
    got = {s: [x for bakes in got[s] for x in bakes] for s in sides}
    keys = list(got["before"][0])
    print(f"{'median s':<12}" + "".join(f"{k:>11}" for k in keys))
    med = {s: {k: statistics.median(x[k] for x in got[s]) for k in keys} for s in sides}
    for s in sides:
        print(f"{s:<12}" + "".join(f"{med[s][k]:>11.3f}" for k in keys) + f"   cpu min {min(x['cpu'] for x in got[s]):.3f}")
    for s in list(sides)[1:]:
        ratios = [x / y for x, y in zip(rounds[s], rounds["before"])]
        print(f"{s + '/before':<12}" + "".join(f"{med[s][k] / med['before'][k] if med['before'][k] else 0:>11.3f}"
                                               for k in keys)
              + f"   cpu: round ratios' median {statistics.median(ratios):.3f} (spread {min(ratios):.3f}"
                f"-{max(ratios):.3f}), {sum(q < 1 for q in ratios)} of {len(ratios)} rounds below 1")
    for s, p in sides.items():
        print(f"  {s}: {p}")
    print(f"({a.workload}: {a.rounds} interleaved rounds, {a.bakes} timed bakes each, {len(got['before'])} per side)")
    workloads.write_result(f"bench_compute_{a.workload}.json",
                           {"workload": a.workload, "smoke": a.smoke, "sides": {s: str(p) for s, p in sides.items()},
                            "runs": got, "rounds": rounds, "medians": med}, workloads.results_dir(a))
    return 0


if __name__ == "__main__":
    sys.exit(main())
