"""``--workers 2`` against the serial bake, whole commands, and the floor under ``--workers``.

    python benchmarks/bench_workers.py [--rounds N] [--frames F] [--before COMMIT] [--smoke] [--results DIR]

W5 (1024 x 1024 faces, 32 layers, 8 colliders) and W9 (the eight colliders in
their own lanes over 512 x 512 faces), at 240 frames: each round bakes each
one serially, with ``--workers 2`` by the code at ``--before`` (default: the
commit before this file) and with ``--workers 2`` by this tree, each as a whole
command in its own process (wall and CPU seconds, the CPU of its every child
process included), and checks that every ``--workers`` bake is identical to
the serial one (``usdlayer diff --rtol 0 --atol 0``). The rounds interleave.

The floor, from the command's own step timings (``-v``'s ``steps`` line):
``F = P - regions``, everything of the parallel command P that is not its
region tasks (the process's start, the client's imports and read, the cluster's
start, the merge); and its parts: the cluster (from the command's start to the
first region task), each task's import and input read, the merge. Beside them, a
bare two-worker LocalCluster (the settings of ``regions/dask.py``) started, its
workers' imports of the bake's modules, and closed, in a process of its own:
spawned workers (the library's) and forks of a warm server (the CLI's,
``commands/workers.py``).

The target, 1.4x the serial speed, leaves the floor ``S / 1.4 - regions``; the
JSON (``benchmarks/results/workers.json``) and the table give both.

``--smoke``: W9 at its smoke size (128 x 128 faces, 4 colliders, 8 frames), once, this tree on both sides.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

FLAGS = ["--preset", "mud", "--cell-size", "0.01", "--layer-spacing", "0.01", "--layer-count", "32", "--overwrite"]
WORKLOADS = ("W5", "W9")
TARGET = 1.4

#: A bare local cluster as regions/dask.py starts it: two workers, their imports of the bake's
#: modules, closed; ``fork`` as the CLI starts it (commands/workers.py). Prints its steps' seconds.
CLUSTER = """
import contextlib, logging, sys, time
def main():
    t0 = time.perf_counter()
    from dask.distributed import Client, LocalCluster
    from usd_layered_ground.regions.dask import WORKER_ENV, _warm
    forking = contextlib.nullcontext()
    if sys.argv[1] == "fork":
        from usd_layered_ground.commands.workers import forked_workers
        forking = forked_workers(WORKER_ENV)
    t1 = time.perf_counter()
    with forking:
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                               env=dict(WORKER_ENV), silence_logs=logging.ERROR)
        t2 = time.perf_counter()
        with Client(cluster) as client:
            client.run(_warm)
            t3 = time.perf_counter()
        cluster.close()
    t4 = time.perf_counter()
    print("cluster", t1 - t0, t2 - t1, t3 - t2, t4 - t3)
if __name__ == "__main__":
    main()
"""


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _env(code: Path) -> dict:
    return dict(os.environ, PYTHONPATH=str(code))


def _usdlayer(code: Path, *args: str) -> tuple[float, float, str]:
    """Run the CLI of the checkout at ``code``: its wall and CPU seconds (children included), stderr."""
    c0, t0 = _cpu(), time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "usd_layered_ground", *args], capture_output=True, text=True,
                         env=_env(code), cwd=str(code))
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    if res.returncode:
        raise SystemExit(f"usdlayer {' '.join(args[:3])} failed: {res.stderr.strip()[-600:]}")
    return wall, cpu, res.stderr


def _steps(err: str) -> dict[str, float]:
    """The ``--workers`` bake's phases: its summary line (any version), and ``-v``'s steps (this one)."""
    got: dict[str, float] = {}
    m = re.search(r"\(cluster ([\d.]+) s, regions ([\d.]+) s, merge ([\d.]+) s\)", err)
    if m:
        got.update(cluster=float(m[1]), regions=float(m[2]), merge=float(m[3]))
    line = next((ln for ln in err.splitlines() if ln.startswith("usdlayer: steps, s: ")), None)
    if line:
        for part in line.split(": ", 2)[2].split(", "):
            name, _, v = part.rpartition(" ")
            got[name] = float(v)
    return got


def _same_where_reached(before: Path, serial: Path) -> None:
    """The code before wrote every tile (contract v5): its --workers bake is this tree's serial
    one where the colliders reach, its cover aside (tests.helpers.same_where_reached)."""
    sys.path.insert(0, str(ROOT))
    from tests.helpers import same_where_reached

    lines = same_where_reached(before, serial)
    if lines:
        raise SystemExit(f"{before.name} differs from the serial bake where the colliders reach: {lines[:3]}")


def _same(a: Path, b: Path) -> None:
    res = subprocess.run([sys.executable, "-m", "usd_layered_ground", "diff", str(a), str(b), "--rtol", "0",
                          "--atol", "0"], capture_output=True, text=True, env=_env(ROOT))
    if res.returncode:
        raise SystemExit(f"{b.name} differs from the serial bake: {res.stdout.strip()[:300]} {res.stderr.strip()[-300:]}")


def _cluster(code: Path, how: str) -> dict[str, float]:
    c0, t0 = _cpu(), time.perf_counter()
    res = subprocess.run([sys.executable, "-c", CLUSTER, how], capture_output=True, text=True, env=_env(code),
                         cwd=str(code))
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    if res.returncode:
        raise SystemExit(f"the bare cluster ({how}) failed: {res.stderr.strip()[-600:]}")
    imp, start, warm, close = map(float, res.stdout.split()[-4:])
    return {"process": wall, "cpu": cpu, "imports": imp, "start": start, "warm": warm, "close": close}


def _med(rows: list[dict], key: str) -> float:
    vals = [r[key] for r in rows if key in r]
    return statistics.median(vals) if vals else float("nan")


def _region_max(rows: list[dict], what: str) -> float:
    """The median over rounds of the largest ``region K.<what>`` of a round."""
    per = [max((v for k, v in r.items() if k.startswith("region ") and k.endswith("." + what)), default=None)
           for r in rows]
    per = [p for p in per if p is not None]
    return statistics.median(per) if per else float("nan")


def main(argv: list[str] | None = None) -> int:
    import workloads

    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--before", default=None, help="the code before (default: the commit before this file)")
    ap.add_argument("--workloads", nargs="*", default=None, help=f"default {' '.join(WORKLOADS)}; with --smoke W9")
    args = workloads.parse(ap, argv)
    args.workloads = args.workloads or (["W9"] if args.smoke else list(WORKLOADS))
    n_rounds = workloads.rounds(args)
    before_commit = args.before or (None if args.smoke else workloads.before_adding("benchmarks/bench_workers.py"))
    out: dict = {"rounds": n_rounds, "frames": None, "before": before_commit, "workloads": {}}
    with tempfile.TemporaryDirectory() as d, workloads.code_before(before_commit, Path(d) / "before",
                                                                    args.smoke) as before:
        d = Path(d)
        inputs = {}
        for name in args.workloads:
            kw = workloads.workload_kw(name, args.smoke)
            if not args.smoke:
                kw["frames"] = args.frames
            out["frames"] = kw["frames"]
            inputs[name] = d / f"{name}.usdc"
            workloads.make_w1(inputs[name], **kw)
        rows = {name: {"serial": [], "before": [], "after": []} for name in args.workloads}
        bare = {"spawned": [], "forked": []}
        for _ in range(n_rounds):
            for name, inp in inputs.items():
                # Outputs go first, untimed: replacing a large file frees its blocks, which this
                # disk takes a while to do, and not every run replaces one.
                for which in ("serial", "before", "after"):
                    (d / f"{name}-{which}.usdc").unlink(missing_ok=True)
                wall, cpu, _ = _usdlayer(ROOT, "bake", str(inp), str(d / f"{name}-serial.usdc"), *FLAGS, "-qq")
                rows[name]["serial"].append({"wall": wall, "cpu": cpu})
                for which, code in (("before", before), ("after", ROOT)):
                    wall, cpu, err = _usdlayer(code, "bake", str(inp), str(d / f"{name}-{which}.usdc"), *FLAGS,
                                               "--workers", "2", "-v")
                    rows[name][which].append({"wall": wall, "cpu": cpu, **_steps(err)})
                _same(d / f"{name}-serial.usdc", d / f"{name}-after.usdc")
                _same_where_reached(d / f"{name}-before.usdc", d / f"{name}-serial.usdc")
            bare["spawned"].append(_cluster(ROOT, "spawn"))
            bare["forked"].append(_cluster(ROOT, "fork"))

    print(f"{n_rounds} round(s), {out['frames']} frames, medians; before: {before_commit or 'this tree'}")
    for name, r in rows.items():
        s_wall = _med(r["serial"], "wall")
        res = {"serial_s": s_wall, "serial_cpu_s": _med(r["serial"], "cpu"), "rounds": r}
        print(f"{name}: serial {s_wall:6.2f} s wall, {res['serial_cpu_s']:6.2f} s CPU")
        for which in ("before", "after"):
            p, regions = _med(r[which], "wall"), _med(r[which], "regions")
            floor = statistics.median(x["wall"] - x["regions"] for x in r[which])
            res[which] = {
                "wall_s": p, "cpu_s": _med(r[which], "cpu"), "speedup": s_wall / p,
                "regions_s": regions, "regions_speedup": s_wall / regions, "floor_s": floor,
                "floor_over_serial": floor / s_wall, "cluster_s": _med(r[which], "cluster"),
                "merge_s": _med(r[which], "merge"), "task_import_s": _region_max(r[which], "import"),
                "task_read_s": _region_max(r[which], "read"),
                "floor_left_for_target_s": s_wall / TARGET - regions}
            x = res[which]
            print(f"  --workers 2, {which:6} {p:6.2f} s wall ({x['speedup']:.2f}x), {x['cpu_s']:6.2f} s CPU; "
                  f"region tasks {regions:5.2f} s ({x['regions_speedup']:.2f}x); floor F = P - regions "
                  f"{floor:5.2f} s ({x['floor_over_serial']:.2f} of S): cluster {x['cluster_s']:5.2f} s, "
                  f"merge {x['merge_s']:5.2f} s, a task's import {x['task_import_s']:.3f} s and read "
                  f"{x['task_read_s']:.3f} s; {TARGET}x leaves F {x['floor_left_for_target_s']:5.2f} s")
        out["workloads"][name] = res
    for how, rs in bare.items():
        med = {k: _med(rs, k) for k in rs[0]}
        out[f"bare_cluster_{how}"] = dict(med, rounds=rs)
        print(f"  bare 2-worker cluster, {how:7}: process {med['process']:5.2f} s, CPU {med['cpu']:5.2f} s; "
              f"imports {med['imports']:.2f} s, start {med['start']:.2f} s, workers' imports "
              f"{med['warm']:.2f} s, close {med['close']:.2f} s")
    print("every --workers bake identical to the serial one")
    out["identical"] = True
    workloads.write_result("workers.json", out, workloads.results_dir(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
