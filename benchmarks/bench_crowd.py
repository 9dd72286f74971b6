"""The crowd and the production body against the walker, side by side in one run.

    python benchmarks/bench_crowd.py [--rounds N] [--w6i-frames F] [--results DIR]
    python benchmarks/bench_crowd.py --smoke    # every workload at its smoke size, once

Each round bakes, in rotating order and each in a process of its own (one
``Baker.run()``, timed by ``time.process_time`` and ``time.perf_counter``):
W6 (one walker, 512 x 512 faces), W8 (sixteen instanced walkers on 2048 x 2048
faces), W8a (W8 with every walker heading along +x as W6 does: the crowd's own
cost, its walkers' geometry aside) and, over frames 1 to F only (default 8),
W6i and W6 again. Medians over N rounds (default 3) of
CPU and wall ms per frame, and the targets: W8 per walker (ms/frame / 16)
over W6 at most 1, W6i over W6 (the same frames) at most 1.3. Writes
``benchmarks/results/bench_crowd.json``.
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
import json, sys, time, warnings
warnings.simplefilter("ignore")
sys.path.insert(0, sys.argv[1])
""" + workloads.IMPORT_BAKE + r"""
inp, out, last = sys.argv[2], sys.argv[3], int(sys.argv[4])
vals = {"preset": "mud", "cell_size": 0.01, "layer_spacing": 0.01, "layer_count": 32}
req = BakeRequest(inp, out, ParamSources(above=[("b", vals)]), stage_params=False, overwrite=True,
                  frames=(1.0, float(last)) if last else None)
c0, w0 = time.process_time(), time.perf_counter()
rep = Baker(req).run()
c1, w1 = time.process_time(), time.perf_counter()
print(json.dumps({"cpu": c1 - c0, "wall": w1 - w0, "frames": len(rep.frames),
                  "split": {k: float(v) for k, v in rep.seconds.items()}}))
"""

#: (side, workload, builder keywords over the workload's own, frames: 0 for all, or the option's)
SIDES = [("W6", "W6", {}, 0), ("W8", "W8", {}, 0), ("W8a", "W8", {"aligned": True}, 0),
         ("W6i@F", "W6i", {}, "F"), ("W6@F", "W6", {}, "F")]


def bake(inp: Path, out: Path, last: int) -> dict:
    run = subprocess.run([sys.executable, "-c", CHILD, str(ROOT), str(inp), str(out), str(last)],
                         capture_output=True, text=True)
    if run.returncode:
        raise SystemExit(f"the bake of {inp.name} failed: {run.stderr.strip()[-600:]}")
    got = json.loads(run.stdout.strip().splitlines()[-1])
    out.unlink(missing_ok=True)
    return got


def build(side: str, name: str, extra: dict, where: Path, smoke: bool) -> Path:
    inp = where / f"{side.replace('@', '_')}_in.usda"
    workloads.BUILDERS[name](inp, **workloads.workload_kw(name, smoke), **extra)
    return inp


def main(argv: list[str] | None = None) -> int:
    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--w6i-frames", type=int, default=8, help="frames 1 to F of W6i and of W6 beside it (default 8)")
    a = workloads.parse(ap, argv)
    rounds = workloads.rounds(a)
    f = min(a.w6i_frames, 2) if a.smoke else a.w6i_frames
    walkers = workloads.workload_kw("W8", a.smoke)["walkers"]
    got: dict[str, list[dict]] = {s[0]: [] for s in SIDES}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        inputs = {side: build(side, name, extra, d, a.smoke) for side, name, extra, _ in SIDES if "@" not in side
                  or side.startswith("W6i")}
        inputs["W6@F"] = inputs["W6"]
        for r in range(rounds):
            order = SIDES[r % len(SIDES):] + SIDES[:r % len(SIDES)]
            for side, _, _, last in order:
                got[side].append(bake(inputs[side], d / "out.usdc", f if last == "F" else 0))
            print(f"round {r + 1}: " + "  ".join(f"{s} {1000 * got[s][-1]['cpu'] / got[s][-1]['frames']:.1f}"
                                                 for s, *_ in SIDES) + " cpu ms/frame", flush=True)
    med = {s: {k: statistics.median(1000 * x[k] / x["frames"] for x in got[s]) for k in ("cpu", "wall")}
           for s in got}
    split = {s: {k: statistics.median(1000 * x["split"][k] / x["frames"] for x in got[s]) for k in got[s][0]["split"]}
             for s in got}
    keys = list(split["W6"])
    print()
    print(f"{'ms/frame':<8} {'cpu':>8} {'wall':>8} " + " ".join(f"{k:>9}" for k in keys))
    for s in got:
        per = walkers if s.startswith("W8") else 1
        for label, div in ((s, 1),) + (((f"{s}/{per}", per),) if per > 1 else ()):
            print(f"{label:<8} {med[s]['cpu'] / div:8.2f} {med[s]['wall'] / div:8.2f} "
                  + " ".join(f"{split[s][k] / div:9.2f}" for k in keys))
    targets = [(f"W8 / {walkers} / W6 (cpu)", med["W8"]["cpu"] / walkers / med["W6"]["cpu"], 1.0),
               (f"W8 / {walkers} / W6 (wall)", med["W8"]["wall"] / walkers / med["W6"]["wall"], 1.0),
               (f"W8a / {walkers} / W6 (cpu)", med["W8a"]["cpu"] / walkers / med["W6"]["cpu"], 1.0),
               (f"W6i / W6, frames 1-{f} (cpu)", med["W6i@F"]["cpu"] / med["W6@F"]["cpu"], 1.3)]
    print()
    for label, value, target in targets:
        print(f"  {label:<30} {value:8.2f}   target <= {target:g}   {'met' if value <= target else 'MISSED'}")
    workloads.write_result("bench_crowd.json", {
        "smoke": a.smoke, "rounds": rounds, "w6i_frames": f, "walkers": walkers, "runs": got, "medians": med,
        "split_medians": split, "targets": [{"figure": l, "value": v, "target": t} for l, v, t in targets]},
        workloads.results_dir(a))
    return 0


if __name__ == "__main__":
    sys.exit(main())
