"""Region bakes against the serial bake, measured side by side in interleaved rounds.

    python benchmarks/bench_regions.py [--rounds N] [--frames F] [--smoke] [--results DIR]
    python benchmarks/bench_regions.py --big [--smoke] [--results DIR]

W5 (1024 x 1024 faces, 32 layers, 8 colliders): each round bakes it serially,
as 2 regions in two processes at once followed by ``usdlayer merge``, and
with ``--workers 2`` (a local Dask cluster; its merge included), each as its
own process, and checks that every merged bake is identical to the serial
one. Prints the medians, the speed-ups and every process's peak memory
(``ru_maxrss``), and writes ``benchmarks/results/regions.json``.

``--big``: a 4096 x 4096-face, 32-layer ground with 16 colliders over 96
frames, serially and in 8 regions run one after another (as farm tasks on
eight machines would), then merged: each region's peak memory against the
serial bake's, and the merge's time against the serial bake's
(``benchmarks/results/regions-big.json``).

Both report the *writer floor* (:func:`workloads.child_floor`: the serial
bake's own specs and samples authored into an empty layer and saved, nothing
computed) beside the merge, which must write the same samples into one file.

``--smoke``: W5 at its smoke size (64 x 64 faces, 2 colliders, 8 frames), once;
with ``--big``, a 128 x 128-face ground with 4 colliders over 8 frames in 2 regions.
"""

from __future__ import annotations

import argparse
import os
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

FLAGS = ["--preset", "mud", "--cell-size", "0.01", "--layer-spacing", "0.01", "--layer-count", "32", "-qq", "--overwrite"]


#: Runs usdlayer and prints the process's peak resident memory (KiB) last on stderr.
PEAK = ("import resource, sys; from usd_layered_ground.cli import main; rc = main(sys.argv[1:]); "
        "print('peak-kib', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr); "
        "sys.exit(rc)")


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-c", PEAK, *args]


#: every child runs this checkout's code (not an installed usd_layered_ground)
os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)


def _peak(stderr: str) -> float:
    """MiB, from the last line PEAK prints."""
    return int(stderr.strip().splitlines()[-1].split()[1]) / 1024


def _same(a: Path, b: Path) -> None:
    res = subprocess.run(_cmd("diff", str(a), str(b), "--rtol", "0", "--atol", "0"), capture_output=True, text=True)
    if res.returncode:
        raise SystemExit(f"{b.name} differs from the serial bake: {res.stdout.strip()[:300]} {res.stderr.strip()[-300:]}")


def _floor(baked: Path, out: Path) -> float:
    """The writer floor of a bake (:func:`workloads.child_floor`): its every spec and sample
    authored into an empty layer and saved, from the values as read. A merge writes the same
    samples into one file, so this bounds it from below. Timed as ``merge`` is, a whole
    process from outside (start-up and reading the bake included; the floor's own replay
    is ``wall_s`` in its JSON), so the two compare symmetrically."""
    code = (f"import sys; sys.path.insert(0, {str(HERE)!r}); import workloads; "
            f"workloads.child_floor(sys.argv[1], sys.argv[2], numpy=False)")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code, str(baked), str(out)], check=True)
    wall = time.perf_counter() - t0
    out.unlink(missing_ok=True)
    return wall


def _run(*args: str) -> float:
    """Run usdlayer; its peak memory in MiB."""
    res = subprocess.run(_cmd(*args), capture_output=True, text=True)
    if res.returncode:
        raise SystemExit(f"{' '.join(args[:3])} failed: {res.stderr.strip()[-400:]}")
    return _peak(res.stderr)


def _bare_peak() -> float:
    """MiB: the peak of a process that imports the bake and does nothing."""
    code = ("import resource, usd_layered_ground.baking.baker, usd_layered_ground.regions.merge; "
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(res.stdout.strip()) / 1024


def main(argv: list[str] | None = None) -> int:
    import workloads

    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--frames", type=int, default=None, help="W5's frames (default 240)")
    ap.add_argument("--big", action="store_true", help="the 4096 x 4096, 16-collider, 8-region case")
    args = workloads.parse(ap, argv)
    if args.big:
        return big(args)
    kw = workloads.workload_kw("W5", args.smoke)
    kw["frames"] = args.frames or kw["frames"]
    n_rounds = workloads.rounds(args)

    times: dict[str, list[float]] = {"serial": [], "2 regions": [], "2 regions + merge": [], "merge": [],
                                     "writer floor": [], "--workers 2": [], "--workers 2: regions": []}
    peaks: dict[str, list[float]] = {"serial": [], "region 1": [], "region 2": [], "merge": []}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        inp = d / "W5.usdc"
        workloads.make_w1(inp, **kw)
        for _ in range(n_rounds):
            # The last round's outputs go first, untimed: replacing a large file frees its blocks,
            # which this disk (ext4, discard) takes a while to do, and the floor replaces none.
            for name in ("serial.usdc", "split.usdc", "dask.usdc"):
                (d / name).unlink(missing_ok=True)
            t0 = time.perf_counter()
            peaks["serial"].append(_run("bake", str(inp), str(d / "serial.usdc"), *FLAGS))
            times["serial"].append(time.perf_counter() - t0)

            t0 = time.perf_counter()
            procs = [subprocess.Popen(_cmd("bake", str(inp), str(d / "split.usdc"), "--region", f"{k}/2",
                                           *FLAGS), stderr=subprocess.PIPE, text=True) for k in (1, 2)]
            for k, p in enumerate(procs, 1):
                err = p.communicate()[1]
                if p.returncode:
                    raise SystemExit(f"a region failed: {err[-400:]}")
                peaks[f"region {k}"].append(_peak(err))
            t1 = time.perf_counter()
            peaks["merge"].append(_run("merge", str(d / "split.usdc"), "--overwrite", "-q"))
            t2 = time.perf_counter()
            times["2 regions"].append(t1 - t0)
            times["2 regions + merge"].append(t2 - t0)
            times["merge"].append(t2 - t1)
            times["writer floor"].append(_floor(d / "serial.usdc", d / "floor.usdc"))

            t0 = time.perf_counter()
            res = subprocess.run(_cmd("bake", str(inp), str(d / "dask.usdc"), "--workers", "2", "--regions", "2",
                                      *[f for f in FLAGS if f != "-qq"], "-q"), capture_output=True, text=True)
            if res.returncode:
                raise SystemExit(f"--workers 2 failed: {res.stderr.strip()[-400:]}")
            times["--workers 2"].append(time.perf_counter() - t0)
            line = next(ln for ln in res.stderr.splitlines() if "regions on Dask" in ln)
            times["--workers 2: regions"].append(float(line.split("regions ")[-1].split(" s")[0]))
            for other in ("split.usdc", "dask.usdc"):  # in a process of its own: this one stays small,
                _same(d / "serial.usdc", d / other)   # so the bakes it forks start small (ru_maxrss)
    med = {k: statistics.median(v) for k, v in times.items()}
    peak = {k: max(v) for k, v in peaks.items()}
    out = {"rounds": n_rounds, "frames": kw["frames"], "size": kw["size"], "seconds": times, "median_s": med,
           "peak_mib": peak,
           "speedup_2_regions_alone": med["serial"] / med["2 regions"],
           "speedup_2_regions": med["serial"] / med["2 regions + merge"],
           "speedup_workers_2": med["serial"] / med["--workers 2"],
           "speedup_workers_2_regions": med["serial"] / med["--workers 2: regions"],
           "merge_over_serial": med["merge"] / med["serial"],
           "merge_over_writer_floor": med["merge"] / med["writer floor"], "identical": True}
    for k, v in med.items():
        print(f"  {k:20} {v:7.2f} s")
    for k, v in peak.items():
        print(f"  peak, {k:14} {v:7.0f} MiB")
    print(f"  speed-up, 2 regions alone: {out['speedup_2_regions_alone']:.2f}x; "
          f"2 regions + merge: {out['speedup_2_regions']:.2f}x; --workers 2's region tasks: "
          f"{out['speedup_workers_2_regions']:.2f}x; --workers 2: "
          f"{out['speedup_workers_2']:.2f}x; merge / serial: {out['merge_over_serial']:.2f}; "
          f"merge / writer floor: {out['merge_over_writer_floor']:.2f}; "
          f"every merged bake identical to the serial one")
    workloads.write_result("regions.json", out, workloads.results_dir(args))
    return 0


def big(args: argparse.Namespace) -> int:
    """4096 x 4096 faces, 32 layers, 16 colliders, 96 frames: serial, then 8 regions one by one, merged
    (``--smoke``: 128 x 128, 4 colliders, 8 frames, 2 regions)."""
    import workloads

    n = 2 if args.smoke else 8
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        inp = d / "big.usdc"
        if args.smoke:
            workloads.make_w1(inp, size=128, frames=8, colliders=4)
        else:
            workloads.make_w1(inp, size=4096, frames=96, colliders=16)
        t0 = time.perf_counter()
        serial_peak = _run("bake", str(inp), str(d / "serial.usdc"), *FLAGS)
        serial = time.perf_counter() - t0
        region_s, region_peak = [], []
        for k in range(1, n + 1):
            t0 = time.perf_counter()
            region_peak.append(_run("bake", str(inp), str(d / "split.usdc"), "--region", f"{k}/{n}", *FLAGS))
            region_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        merge_peak = _run("merge", str(d / "split.usdc"), "--overwrite", "-q")
        merge = time.perf_counter() - t0
        _same(d / "serial.usdc", d / "split.usdc")
        floor = _floor(d / "serial.usdc", d / "floor.usdc")
    bare = _bare_peak()
    above = (max(region_peak) - bare) / max(serial_peak - bare, 1e-9)
    out = {"bare_peak_mib": bare, "worst_region_peak_above_bare_over_serial": above,
           "serial_s": serial, "serial_peak_mib": serial_peak, "region_s": region_s,
           "region_peak_mib": region_peak, "merge_s": merge, "merge_peak_mib": merge_peak,
           "worst_region_peak_over_serial": max(region_peak) / serial_peak,
           "merge_over_serial": merge / serial, "writer_floor_s": floor,
           "merge_over_writer_floor": merge / floor, "floor_over_serial": floor / serial, "identical": True}
    print(f"  serial      {serial:7.2f} s, peak {serial_peak:6.0f} MiB")
    for k, (s_, p) in enumerate(zip(region_s, region_peak), 1):
        print(f"  region {k}/{n}  {s_:7.2f} s, peak {p:6.0f} MiB ({p / serial_peak:.2f} of serial)")
    print(f"  bare process (the imports alone): peak {bare:.0f} MiB; the worst region's peak above it "
          f"{above:.2f} of the serial bake's")
    print(f"  merge       {merge:7.2f} s, peak {merge_peak:6.0f} MiB ({merge / serial:.2f} of serial time)")
    print(f"  writer floor {floor:6.2f} s ({floor / serial:.2f} of serial time; merge / floor {merge / floor:.2f})")
    print("  the merged bake is identical to the serial one")
    workloads.write_result("regions-big.json", out, workloads.results_dir(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
